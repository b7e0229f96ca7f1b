"""Flight commands: ``simulate``, ``demo``, ``bench sim`` and ``reproduce flight``."""

from __future__ import annotations

import math
import time
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import click

from encircle._io import Output, check_outputs, jsonable, staged_output_dir
from encircle.cli._common import (
    Finite,
    control_hz_option,
    drones_option,
    echo_warning,
    json_option,
    out_dir_option,
    print_json,
    print_report,
    progress,
    seed_option,
    write_json,
)
from encircle.limits import DEFAULT_CONTROL_HZ, MAX_SIM_DRONES

#: Keys printed by ``simulate --json`` (the issue's contract), in order.
SUMMARY_KEYS = (
    "drones_final",
    "time_to_formation_s",
    "formation_error_m",
    "spacing_error_deg",
    "min_separation_m",
    "collisions",
    "messages",
    "realtime_factor",
    "slots_distinct",
    "slot_gap_s",
    "swaps",
    "energy_used_wh",
    "interior_violations",
)

#: Files ``simulate`` and ``demo`` write into their output directory.
SIM_OUTPUT_NAMES = (
    "trajectory.csv",
    "summary.json",
    "scenario.toml",
    "paths.png",
    "min_distance.png",
    "formation.png",
    "flight.gif",
)
#: Files ``reproduce flight`` writes.
FLIGHT_FIGURE_NAMES = (
    "fig15_16.png",
    "fig17.png",
    "fig18.png",
    "fig19.png",
    "fig20.png",
    "flight.json",
)


def _fmt(v: Any, unit: str = "", digits: int = 2) -> str:
    if v is None:
        return "never"
    if isinstance(v, float):
        if not math.isfinite(v):
            return "n/a"
        return f"{v:.{digits}f}{unit}"
    return f"{v}{unit}"


def human_summary(summary: dict[str, Any]) -> list[str]:
    """Readable lines of a run summary."""
    s = summary
    lines = [
        f"drones at the end      {s['drones_final']}  (slots distinct: "
        f"{'yes' if s['slots_distinct'] else 'NO'})",
        f"time to formation      {_fmt(s['time_to_formation_s'], ' s', 1)}",
        f"formation error        RMS {_fmt(s['formation_error_m']['rms'], ' m')}, "
        f"max {_fmt(s['formation_error_m']['max'], ' m')}  (last 10 s)",
        f"angular spacing error  max {_fmt(s['spacing_error_deg']['max'], '°')}  (last 10 s)",
        f"min separation         {_fmt(s['min_separation_m'], ' m')}, collisions {s['collisions']}",
        f"messages sent          {s['messages']}",
        f"speed                  {_fmt(s['realtime_factor'], '× real time', 1)}",
    ]
    extra = s.get("extra", {})
    for r in extra.get("reformation", []):
        lines.append(
            f"re-formed after event  at {r['event_t_s']:.1f} s in {r['reformed_after_s']:.1f} s"
        )
    return lines


def summary_document(summary: dict[str, Any], warnings: list[str] | None = None) -> dict[str, Any]:
    """The ``--json`` document of a run: the :data:`SUMMARY_KEYS` of ``summary`` in
    order, then ``warnings`` when there are any (``simulate`` and ``fleet --scenario``)."""
    doc = {k: summary[k] for k in SUMMARY_KEYS}
    if warnings:
        doc["warnings"] = warnings
    return doc


def _steps(desc: str) -> Any:
    def wrap(r: range) -> Iterable[int]:
        return progress(r, total=len(r), desc=desc)

    return wrap


def run_and_write(
    scenario: Any, out: Path | None, *, gif: bool, desc: str, paper_min_m: float | None = None
) -> tuple[dict[str, Any], list[str]]:
    """Run ``scenario`` and, when ``out`` is given, write its outputs (staged)."""
    from encircle.sim.outputs import write_outputs
    from encircle.sim.scenario import controller_config
    from encircle.sim.world import World

    world = World(scenario, controller=controller_config(scenario))
    result = world.run(steps=_steps(desc))
    names: list[str] = []
    if out is not None:
        with staged_output_dir(out) as stage:
            names = write_outputs(result, scenario, stage, gif=gif, paper_min_m=paper_min_m)
    return result.summary, names


def register(main: click.Group, reproduce: click.Group) -> None:
    """Add ``simulate``, ``demo``, ``bench sim`` and ``reproduce flight``."""

    @main.command("simulate")
    @click.argument("scenario_file", type=click.Path(path_type=Path))
    @out_dir_option(None, "Output directory [default: <scenario name>-output].")
    @json_option("Print the summary as JSON.")
    @click.option("--gif", is_flag=True, help="Also write an animated GIF (slower).")
    @click.option(
        "--paper",
        is_flag=True,
        help="The paper's own configuration, as [paper] reproduction = true: eq. (3) "
        "shapes, the plain eq. (16-18) avoidance, the paper's protocols.",
    )
    def simulate(
        scenario_file: Path, out_dir: Path | None, as_json: bool, gif: bool, paper: bool
    ) -> None:
        """Fly a scenario (TOML) in the multi-drone simulator.

        Writes trajectory.csv (one row per drone per 0.1 s: time, drone, slot, NED position
        and velocity, yaw, lat/lon/alt), summary.json, paths.png, min_distance.png,
        formation.png and, with --gif, flight.gif.
        """
        from encircle.sim.scenario import load_scenario

        out = out_dir if out_dir is not None else Path(f"{scenario_file.stem}-output")
        inputs: list[tuple[str, Path | str | None]] = [("SCENARIO", scenario_file)]
        check_outputs([Output("--out", out, "dir", SIM_OUTPUT_NAMES)], inputs)
        scenario = load_scenario(scenario_file, paper=paper)
        for key in ("samples", "polygon"):
            name = getattr(scenario.shape_spec, key)
            if name is not None:
                inputs.append((f"[shape] {key}", scenario.base_dir / Path(name)))
            check_outputs([Output("--out", out, "dir", SIM_OUTPUT_NAMES)], inputs)
        if scenario.run.log_rate_hz <= 0.0:
            raise click.UsageError(
                f"{scenario_file}: [run] log_rate_hz = 0 logs nothing to write or plot; "
                "use a positive rate"
            )
        from encircle.sim.scenario import scenario_warnings

        warnings = scenario_warnings(scenario)
        for text in warnings:
            echo_warning(text)
        summary, names = run_and_write(scenario, out, gif=gif, desc=scenario_file.name)
        if as_json:
            print_json(summary_document(summary, warnings))
            return
        click.echo(f"{scenario_file.name}: {scenario.run.duration_s:g} s simulated")
        for line in human_summary(summary):
            click.echo("  " + line)
        click.echo(f"  outputs in {out}: {', '.join(names)}")

    @main.command("demo")
    @out_dir_option("demo-output")
    @json_option("Print the summary as JSON.")
    @click.option("--no-gif", is_flag=True, help="Skip the animated GIF.")
    def demo(out_dir: Path, as_json: bool, no_gif: bool) -> None:
        """The paper's 20 drones on the pear: 8 leave (4 crash), 4 join, 10 % packet loss."""
        from encircle.sim.library import demo_scenario

        check_outputs([Output("--out", out_dir, "dir", SIM_OUTPUT_NAMES)])
        started = time.perf_counter()
        scenario = demo_scenario()
        summary, names = run_and_write(scenario, out_dir, gif=not no_gif, desc="demo")
        if as_json:
            print_json(summary_document(summary))
            return
        click.echo("encircle demo: 20 drones surround a pear-shaped area (scale 20 m) around C")
        click.echo(
            "  t = 45 s: 4 drones leave (announced) and 4 crash silently; "
            "t = 70 s: 4 new drones take off and join; 10 % packet loss, light wind"
        )
        for line in human_summary(summary):
            click.echo("  " + line)
        click.echo(
            f"  outputs in {out_dir}: {', '.join(names)}  ({time.perf_counter() - started:.0f} s)"
        )

    @main.group("bench")
    def bench() -> None:
        """Speed benchmarks."""

    @bench.command("sim")
    @drones_option(MAX_SIM_DRONES, "Fleet size.", default=1000)
    @click.option(
        "--duration-s",
        type=Finite(0.1, 3600.0),
        default=10.0,
        show_default=True,
        help="Simulated time (s).",
    )
    @click.option(
        "--allocation",
        type=click.Choice(["protocol", "direct"]),
        default="protocol",
        show_default=True,
        help="protocol: the gossip-rank agents over the seeded medium; direct: slots "
        "handed out without messages (physics and control only).",
    )
    @click.option(
        "--loss",
        type=click.FloatRange(0.0, 0.95),
        default=0.2,
        show_default=True,
        help="Datagram loss probability (protocol and state datagrams).",
    )
    @click.option(
        "--state",
        type=click.Choice(["medium", "direct"]),
        default="medium",
        show_default=True,
        help="medium: state datagrams on the medium; direct: lossless neighbour state.",
    )
    @control_hz_option("The drones' control rate (Hz; [run] control_hz, as the runtime's).")
    @json_option("Print JSON.")
    def bench_sim(
        drones: int,
        duration_s: float,
        allocation: str,
        loss: float,
        state: str,
        control_hz: float,
        as_json: bool,
    ) -> None:
        """Time the whole simulation loop (dt = 0.02 s, avoidance included, one core).

        Drones take off from a 3 m grid towards a circle.  By default the protocol runs
        over the medium at 20 % loss with the state datagrams on it; --allocation direct
        hands the slots out without messages (the physics-and-control-only cost); see
        docs/flight.md.
        """
        result = bench_run(
            drones, duration_s, allocation, loss=loss, state=state, control_hz=control_hz
        )
        if as_json:
            print_json(result)
            return
        what = (
            f"protocol over the medium, {loss:.0%} loss, state {state}"
            if result["allocation"] == "protocol"
            else f"physics and control only, state {state}"
        )
        click.echo(
            f"{result['drones']} drones, {result['steps']} steps of 0.02 s ({what}, control "
            f"at {control_hz:g} Hz): "
            f"{result['realtime_factor']:.2f}× real time, slots distinct "
            f"{result['slots_distinct']}, {result['collisions']} collisions, min separation "
            f"{result['min_separation_m']:.2f} m, {result['messages']} messages"
        )

    @reproduce.command("flight")
    @out_dir_option("reproduce-flight")
    @json_option("Print the figures as JSON.")
    def reproduce_flight(out_dir: Path, as_json: bool) -> None:
        """The paper's flight figures 15-20 (formations, border following, avoidance).

        Figs. 15-16: 20 drones on the astroid, pear and shell, 8 removed; Figs. 17-19: one
        drone following the border at +0.5°/s; Fig. 20: 5 drones with a 6 m threshold.
        """
        from encircle.reproduce.flight import reproduce_all

        check_outputs([Output("--out", out_dir, "dir", FLIGHT_FIGURE_NAMES)])
        with staged_output_dir(out_dir) as stage:
            report = reproduce_all(stage, steps=_steps)
            write_json(stage / "flight.json", report)
        print_report(report, as_json, report_lines, f"figures in {out_dir}")

    @reproduce.command("endurance")
    @out_dir_option("reproduce-endurance")
    @click.option(
        "--duration-s",
        type=Finite(60.0, 4 * 3600.0),
        default=3600.0,
        show_default=True,
        help="simulated time (s), 60 s to 4 h",
    )
    @click.option(
        "--slots", type=click.IntRange(2, 200), default=20, show_default=True, help="slots"
    )
    @click.option(
        "--spares",
        type=click.IntRange(0, 200),
        default=12,
        show_default=True,
        help="charged spares at the staging area",
    )
    @seed_option(1)
    @json_option("Print the report as JSON.")
    def reproduce_endurance(
        out_dir: Path, duration_s: float, slots: int, spares: int, seed: int, as_json: bool
    ) -> None:
        """A persistent mission: 20 slots held for an hour through battery swaps.

        Gusty wind (6 m/s mean, 2 m/s gusts), 20 % loss, GPS sigma 0.5 m, 74 Wh packs,
        a relief sent up at 32 % that takes the tired drone's slot over (the tired drone
        home at the hand-over, or at its 25 % reserve), 3 min pack swaps.  Reports
        slot_gap_s, collisions, swaps, hand_overs and min_separation_m, with plots.
        """
        from encircle.reproduce.endurance import run_endurance

        check_outputs([Output("--out", out_dir, "dir", ("endurance.json", "endurance.png"))])
        with staged_output_dir(out_dir) as stage:
            report = run_endurance(
                stage,
                slots=slots,
                spares=spares,
                duration_s=duration_s,
                seed=seed,
                steps=_steps("endurance"),
            )
            report["plot"] = str(out_dir / "endurance.png")
            write_json(stage / "endurance.json", jsonable(report))
        if as_json:
            print_json(report)
            return
        click.echo(
            f"{slots} slots, {spares} spares, {report['simulated_s'] / 60:.0f} min: "
            f"slot gap {_fmt(report['slot_gap_s'], ' s', 1)}, {report['swaps']} swaps "
            f"({report['swaps_per_slot']:.1f} per slot), collisions {report['collisions']}, "
            f"min separation {_fmt(report['min_separation_m'], ' m')}, "
            f"energy {_fmt(report['energy_used_wh'], ' Wh', 0)}"
        )
        click.echo(f"plot in {out_dir / 'endurance.png'}")


def bench_run(
    drones: int,
    duration_s: float,
    allocation: str = "protocol",
    *,
    loss: float = 0.2,
    state: str = "medium",
    control_hz: float = DEFAULT_CONTROL_HZ,
) -> dict[str, Any]:
    """Run the speed benchmark; returns {"drones", "steps", "realtime_factor", ...}.

    ``allocation`` "protocol": gossip-rank over the seeded medium with ``loss``;
    "direct": slots handed out (physics and control only).  ``state``: how avoidance
    gets neighbour state (``[network] state``); ``control_hz``: the drones' control rate
    (``[run] control_hz``).
    """
    from encircle.sim.library import bench_document
    from encircle.sim.scenario import parse_scenario
    from encircle.sim.world import World

    doc = bench_document(drones, duration_s)
    doc["network"] = {"loss": loss, "state": state}
    doc["run"]["control_hz"] = control_hz
    scenario = parse_scenario(doc, origin="bench")
    world = World(scenario, allocation=allocation, record=False)
    cpu = time.process_time()
    result = world.run(steps=_steps(f"bench {drones}"))
    cpu = time.process_time() - cpu
    s = result.summary
    return {
        "drones": drones,
        "steps": world.step_index,
        "realtime_factor": s["realtime_factor"],
        "allocation": allocation,
        "what": "protocol" if allocation == "protocol" else "physics and control only",
        "loss": loss if allocation == "protocol" or state == "medium" else None,
        "state": state,
        "control_hz": control_hz,
        "slots_distinct": s["slots_distinct"],
        "min_separation_m": s["min_separation_m"],
        "collisions": s["collisions"],
        "messages": s["messages"],
        "wall_s": world.wall_s,
        # CPU time of this process: what one idle core would take (a shared machine
        # stretches the wall time, not this)
        "cpu_s": cpu,
        "realtime_factor_cpu": world.time / cpu if cpu > 0 else math.inf,
    }


def report_lines(report: dict[str, Any]) -> list[str]:
    """Human-readable lines of ``reproduce flight``."""
    lines = ["Figs. 15-16: 20 drones on the shape, then 8 removed and 12 re-space"]
    for row in report["figures_15_16"]:
        lines.append(
            f"  {row['shape']:8s} 20 drones: formation RMS {_fmt(row['before']['rms_m'], ' m')}, "
            f"spacing {_fmt(row['before']['spacing_deg'], '°')}; "
            f"12 drones: RMS {_fmt(row['after']['rms_m'], ' m')}, "
            f"spacing {_fmt(row['after']['spacing_deg'], '°')}, "
            f"re-spaced in {_fmt(row['after']['reformed_after_s'], ' s', 1)}; "
            f"collisions {row['collisions']}"
        )
    lines.append(
        "Figs. 17-19: one drone follows the border at +0.5°/s "
        "(paper: deviation < 10 %, retrieval < 2 %)"
    )
    for row in report["figures_17_19"]:
        lines.append(
            f"  {row['figure']:7s} {row['shape']:8s} deviation from the approximated shape: "
            f"mean {_fmt(row['deviation_mean_pct'], ' %')}, max "
            f"{_fmt(row['deviation_max_pct'], ' %')}; retrieval "
            f"{_fmt(row['retrieval_max_pct'], ' %')}"
        )
    f20 = report["figure_20"]
    lines.append(
        f"Fig. 20: 5 drones, threshold {f20['threshold_m']:g} m: minimum distance "
        f"{_fmt(f20['min_separation_m'], ' m')} (paper {f20['paper_min_m']:g} m), "
        f"collisions {f20['collisions']}"
    )
    from encircle.reproduce.flight import comparison_lines

    lines.extend(comparison_lines(report))
    return lines

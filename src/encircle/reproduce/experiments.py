"""The paper's real-drone experiments (§5.4, Figs. 22-23) flown by real processes.

Each experiment is a scenario (the file format of ``encircle simulate``) run with
:func:`encircle.runtime.fleet_scenario.run_scenario`: one simulated MAVLink copter
(``encircle vehicle-sim``) and one ``encircle agent`` per drone, signed UDP multicast on
loopback, the copters' true positions sampled at 5 Hz.

* Fig. 22: one drone follows a pear tilted 10° (about north), scale 50 m, advancing its
  bearing at 2°/s for a full turn (180 s) once it has reached its slot.  We report the
  path deviation |p − M(θ_p)| / d(θ_p) (θ_p the drone's planar bearing), as in Figs.
  17-19, and how far it turned.  About 225 s.
* Fig. 23: two drones shuttle between A and B, 10 m north and south of C, where a pole
  of radius 1.5 m stands: the two slots of a circle are swapped by pose events (the
  circle tilted by 180° about east maps the north point onto the south point, and back),
  three swaps 20 s apart.  We report the minimum distance between the drones and from
  each drone to the pole's surface (horizontal), and the deviation from the straight
  segment AB.  About 95 s.

The paper publishes no number for either experiment, only what the figures show
(Fig. 22: the drone "successfully followed the shape while pointing in the direction of
the reference point"; Fig. 23: the drones avoid the obstacle and each other, one waiting
while the other passes); those statements are printed beside our figures.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from encircle.runtime.fleet_scenario import ScenarioRun, run_scenario
from encircle.shapes import Shape
from encircle.sim.metrics import path_deviation
from encircle.sim.scenario import Scenario, parse_scenario

FloatArray = NDArray[np.float64]

#: Fig. 22: the following starts this long after take-off (s); the turn lasts 360 / rate.
FIG22_FOLLOW_AT_S = 30.0
FIG22_RATE_DEG_S = 2.0
FIG22_SCALE_M = 50.0
FIG22_TILT_DEG = 10.0
#: Fig. 23: A and B are this far from C (m); the pole's radius (m); swap times (s).
FIG23_HALF_M = 10.0
FIG23_POLE_M = 1.5
FIG23_SWAPS_S = (30.0, 50.0, 70.0)
FIG23_DURATION_S = 92.0

PAPER_FIG22 = "the drone successfully followed the shape (no number published)"
PAPER_FIG23 = (
    "the drones avoided the obstacle and each other; one waited while the other "
    "passed (no number published)"
)

_REFERENCE = {"lat": 47.3977, "lon": 8.5456, "alt_m": 500.0}


def fig22_document(*, turn_deg: float = 360.0) -> dict[str, Any]:
    """The scenario of Fig. 22 (one drone, tilted pear 50 m, following at 2°/s)."""
    duration = FIG22_FOLLOW_AT_S + turn_deg / FIG22_RATE_DEG_S + 15.0
    return {
        "shape": {
            "kind": "pear",
            "harmonics": 250,
            "scale_m": FIG22_SCALE_M,
            "tilt": {"axis": [1.0, 0.0, 0.0], "angle_deg": FIG22_TILT_DEG},
        },
        "reference": dict(_REFERENCE),
        "fleet": {"drones": 1, "takeoff": "line", "spacing_m": 3.0, "ground_below_m": 25.0},
        "events": [
            {"t_s": FIG22_FOLLOW_AT_S, "follow": {"drone": 0, "rate_deg_s": FIG22_RATE_DEG_S}}
        ],
        "run": {"duration_s": duration, "seed": 22},
    }


def fig23_document() -> dict[str, Any]:
    """The scenario of Fig. 23 (two drones swapping A and B around a pole at C)."""
    events: list[dict[str, Any]] = [
        {"t_s": 0.0, "obstacle": {"position_m": [0.0, 0.0, 0.0], "radius_m": FIG23_POLE_M}}
    ]
    for k, t in enumerate(FIG23_SWAPS_S):
        angle = 180.0 if k % 2 == 0 else 0.0
        events.append({"t_s": t, "pose": {"tilt": {"axis": [0.0, 1.0, 0.0], "angle_deg": angle}}})
    return {
        "shape": {"kind": "circle", "harmonics": 4, "scale_m": FIG23_HALF_M},
        "reference": dict(_REFERENCE),
        "fleet": {
            "drones": 2,
            "takeoff": "explicit",
            "positions_m": [[FIG23_HALF_M + 4.0, 4.0], [-FIG23_HALF_M - 4.0, 4.0]],
            "ground_below_m": 10.0,
        },
        "events": events,
        "run": {"duration_s": FIG23_DURATION_S, "seed": 23},
    }


def _track(run: ScenarioRun, drone: int, t_from: float) -> tuple[FloatArray, FloatArray]:
    """(times (M,), true positions (M, 3)) of ``drone`` while in the fleet, from t_from."""
    t, p = [], []
    for s in run.samples:
        if s.time_s < t_from:
            continue
        hit = np.flatnonzero(s.drones == drone)
        if len(hit):
            t.append(s.time_s)
            p.append(s.positions_ned[hit[0]])
    return np.asarray(t, dtype=np.float64), np.asarray(p, dtype=np.float64).reshape(-1, 3)


def fig22_figures(run: ScenarioRun, scenario: Scenario) -> dict[str, Any]:
    """Path deviation and turn of the following drone (from follow start + 10 s)."""
    shape = run.shape if run.shape is not None else scenario.shape
    t, p = _track(run, 0, FIG22_FOLLOW_AT_S + 10.0)
    if len(p) == 0:
        return {"samples": 0}
    assert isinstance(shape, Shape)  # Fig. 22 flies the polar pear
    dev = path_deviation(p, shape)
    theta = np.unwrap(np.arctan2(p[:, 1], p[:, 0]))
    dist = dev * shape.distance(np.arctan2(p[:, 1], p[:, 0]))
    return {
        "samples": len(p),
        "from_s": float(t[0]),
        "to_s": float(t[-1]),
        "deviation_mean_pct": float(np.mean(dev) * 100.0),
        "deviation_max_pct": float(np.max(dev) * 100.0),
        "deviation_rms_m": float(np.sqrt(np.mean(dist**2))),
        "turn_deg": float(np.degrees(np.ptp(theta))),
        "rate_measured_deg_s": float(np.degrees(np.polyfit(t, theta, 1)[0]))
        if len(t) > 2
        else None,
    }


def fig23_figures(run: ScenarioRun) -> dict[str, Any]:
    """Minimum distances (drones, pole) and deviation from the segment AB."""
    pole = FIG23_POLE_M
    t_first = FIG23_SWAPS_S[0]
    pair: list[tuple[float, float]] = []
    to_pole = []
    off_ab = []
    for s in run.samples:
        if len(s.drones) == 2:
            pair.append((s.time_s, float(np.linalg.norm(s.positions_ned[0] - s.positions_ned[1]))))
        airborne = s.positions_ned[:, 2] < 10.0 - 1.0  # more than 1 m above the ground
        h = np.hypot(s.positions_ned[airborne, 0], s.positions_ned[airborne, 1])
        to_pole.extend((h - pole).tolist())
        if s.time_s >= t_first:  # shuttling (before: the way from the take-off points)
            off_ab.extend(np.abs(s.positions_ned[airborne, 1]).tolist())
    return {
        "min_drone_distance_m": min((d for t, d in pair if t >= t_first), default=None),
        "min_drone_distance_all_m": min((d for _, d in pair), default=None),
        "min_pole_clearance_m": float(min(to_pole)) if to_pole else None,
        "max_off_ab_m": float(max(off_ab)) if off_ab else None,
        "collisions": run.summary["collisions"],
        "swaps_s": list(FIG23_SWAPS_S),
    }


def _save(fig: Any, path: Path) -> None:
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    from encircle._io import atomic_output_path

    FigureCanvasAgg(fig)
    with atomic_output_path(path) as tmp:
        fig.savefig(tmp, dpi=120, format="png")


def plot_fig22(run: ScenarioRun, scenario: Scenario, figures: dict[str, Any], path: Path) -> None:
    """Top view of the drone's path over the tilted pear, and its deviation over time."""
    from matplotlib.figure import Figure

    from encircle.viz.flight import draw_shape

    shape = run.shape if run.shape is not None else scenario.shape
    assert isinstance(shape, Shape)  # Fig. 22 flies the polar pear
    fig = Figure(figsize=(11, 5), layout="constrained")
    ax, ax2 = fig.subplots(1, 2, gridspec_kw={"width_ratios": [1.2, 1]})
    draw_shape(ax, shape)
    t, p = _track(run, 0, 0.0)
    ax.plot(p[:, 1], p[:, 0], ".", ms=2, color="k", label="drone (true position, 5 Hz)")
    ax.set_aspect("equal")
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    ax.legend(loc="lower right", fontsize=8)
    fig.suptitle("Fig. 22: one drone follows a pear tilted 10°, 50 m, at 2°/s (real processes)")
    sel = t >= FIG22_FOLLOW_AT_S + 10.0
    if np.any(sel):
        dev = path_deviation(p[sel], shape) * 100.0
        ax2.plot(t[sel], dev, color="tab:blue")
    ax2.set_xlabel("time since launch (s)")
    ax2.set_ylabel("path deviation |p − M(θ)| / d(θ) (%)")
    mean = figures.get("deviation_mean_pct")
    ax2.set_title(
        f"mean {mean:.2f} %, turn {figures.get('turn_deg', 0.0):.0f}°"
        if mean is not None
        else "no samples"
    )
    ax2.grid(True, alpha=0.3)
    _save(fig, path)


def plot_fig23(run: ScenarioRun, figures: dict[str, Any], path: Path) -> None:
    """Top view of both paths, A, B and the pole; distances over time."""
    from matplotlib.figure import Figure
    from matplotlib.patches import Circle

    fig = Figure(figsize=(11, 5.5), layout="constrained")
    ax, ax2 = fig.subplots(1, 2, gridspec_kw={"width_ratios": [1, 1.4]})
    for d, colour in ((0, "gold"), (1, "tab:red")):
        _, p = _track(run, d, 0.0)
        ax.plot(p[:, 1], p[:, 0], ".", ms=2, color=colour, label=f"drone {d}")
    ax.add_patch(Circle((0.0, 0.0), FIG23_POLE_M, color="0.3", alpha=0.6, label="pole C"))
    for name, north in (("A", FIG23_HALF_M), ("B", -FIG23_HALF_M)):
        ax.plot([0.0], [north], "k+", ms=12)
        ax.annotate(name, (0.6, north))
    ax.set_aspect("equal")
    ax.set_xlim(-9.0, 9.0)
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    ax.legend(loc="lower right", fontsize=8)
    fig.suptitle("Fig. 23: two drones shuttle between A and B around a pole at C (real processes)")
    t = [s.time_s for s in run.samples if len(s.drones) == 2]
    dd = [
        float(np.linalg.norm(s.positions_ned[0] - s.positions_ned[1]))
        for s in run.samples
        if len(s.drones) == 2
    ]
    ax2.plot(t, dd, color="tab:purple", label="drone-drone distance")
    for d, colour in ((0, "gold"), (1, "tab:red")):
        tt, p = _track(run, d, 0.0)
        ax2.plot(
            tt,
            np.hypot(p[:, 0], p[:, 1]) - FIG23_POLE_M,
            color=colour,
            lw=1,
            label=f"drone {d} to pole",
        )
    for ts in FIG23_SWAPS_S:
        ax2.axvline(ts, color="0.6", ls=":")
    ax2.set_xlabel("time since launch (s)")
    ax2.set_ylabel("distance (m)")
    md = figures.get("min_drone_distance_m")
    mp = figures.get("min_pole_clearance_m")
    ax2.set_title(f"min drone distance {_f(md)} m, min pole clearance {_f(mp)} m")
    ax2.legend(fontsize=8)
    ax2.grid(True, alpha=0.3)
    _save(fig, path)


def _f(v: float | None) -> str:
    return "n/a" if v is None or not math.isfinite(v) else f"{v:.2f}"


def reproduce_experiments(
    out: Path,
    *,
    progress: Callable[[str, float, float], None] | None = None,
    turn_deg: float = 360.0,
    port: int | None = None,
) -> dict[str, Any]:
    """Fly Figs. 22 and 23 on real processes; write fig22.png, fig23.png; return the report.

    ``progress(name, t, duration)`` is called about once a second; ``turn_deg`` shortens
    Fig. 22's turn (tests); ``port``: the multicast port (default the runtime's).
    """
    from encircle.runtime.transport import DEFAULT_PORT

    report: dict[str, Any] = {}
    for name, doc in (
        ("figure_22", fig22_document(turn_deg=turn_deg)),
        ("figure_23", fig23_document()),
    ):
        scenario = parse_scenario(doc, origin=name)
        duration = scenario.run.duration_s

        def tick(t: float, name: str = name, duration: float = duration) -> None:
            if progress is not None:
                progress(name, t, duration)

        run = run_scenario(scenario, port=port or DEFAULT_PORT, progress=tick)
        if name == "figure_22":
            figures = fig22_figures(run, scenario)
            plot_fig22(run, scenario, figures, out / "fig22.png")
            report[name] = {**figures, "paper": PAPER_FIG22, "duration_s": duration}
        else:
            figures = fig23_figures(run)
            plot_fig23(run, figures, out / "fig23.png")
            report[name] = {**figures, "paper": PAPER_FIG23, "duration_s": duration}
        report[name]["summary"] = {k: v for k, v in run.summary.items() if k != "extra"}
    report["files"] = ["fig22.png", "fig23.png", "experiments.json"]
    return report


def report_lines(report: dict[str, Any]) -> list[str]:
    """Human-readable lines of ``reproduce experiments``."""
    f22, f23 = report["figure_22"], report["figure_23"]
    return [
        "Fig. 22: one drone follows a pear tilted 10°, 50 m, at 2°/s (real processes)",
        f"  path deviation mean {_f(f22.get('deviation_mean_pct'))} %, max "
        f"{_f(f22.get('deviation_max_pct'))} %, RMS {_f(f22.get('deviation_rms_m'))} m; "
        f"turned {_f(f22.get('turn_deg'))}° at {_f(f22.get('rate_measured_deg_s'))}°/s",
        f"  paper: {f22['paper']}",
        "Fig. 23: two drones shuttle between A and B around a pole at C (real processes)",
        f"  min distance between the drones {_f(f23.get('min_drone_distance_m'))} m "
        f"(after the first swap), to the pole {_f(f23.get('min_pole_clearance_m'))} m; "
        f"max off AB {_f(f23.get('max_off_ab_m'))} m; collisions {f23.get('collisions')}",
        f"  paper: {f23['paper']}",
    ]

"""``encircle allocate`` and ``encircle reproduce allocation``."""

from __future__ import annotations

import os
from collections.abc import Callable, Iterable
from pathlib import Path

import click

from encircle._io import Output, check_outputs
from encircle.cli._common import (
    F,
    Finite,
    bounded_int,
    check_protocol,
    drones_option,
    json_option,
    out_dir_option,
    parse_protocol_options,
    print_json,
    progress,
    protocol_option_option,
    scheduler_option,
    seed_option,
)
from encircle.errors import ScenarioError
from encircle.limits import (
    MAX_ALLOCATION_DRONES,
    MAX_FLEET_EVENTS,
    MAX_PARTITION_S,
    MAX_RUNS,
)


def _runs_option(default: int, help_text: str) -> Callable[[F], F]:
    """``--runs N``: how many seeded runs, in ``[1, MAX_RUNS]``."""
    return click.option(
        "--runs", type=bounded_int(1, MAX_RUNS), default=default, show_default=True, help=help_text
    )


def _events_option(name: str, help_text: str) -> Callable[[F], F]:
    """``--joins/--leaves/--crashes N``: a count of fleet events, in
    ``[0, MAX_FLEET_EVENTS]``, none by default."""
    return click.option(
        name, type=bounded_int(0, MAX_FLEET_EVENTS), default=0, show_default=True, help=help_text
    )


def _workers() -> int:
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


@click.command("allocate")
@click.option("--protocol", default=None, help="Protocol name (default: the best one).")
@protocol_option_option()
@drones_option(MAX_ALLOCATION_DRONES, "Initial fleet size N.")
@_runs_option(1, "Seeded runs.")
@click.option(
    "--loss",
    type=Finite(0.0, 1.0, max_open=True),
    default=0.0,
    show_default=True,
    help="Loss probability.",
)
@click.option(
    "--dup", type=Finite(0.0, 1.0), default=0.0, show_default=True, help="Duplication prob."
)
@click.option("--reorder", is_flag=True, help="Reorder deliveries.")
@_events_option("--joins", "Drones joining later.")
@_events_option("--leaves", "Announced leaves.")
@_events_option("--crashes", "Silent crashes.")
@click.option(
    "--partition-s",
    type=Finite(0.0, MAX_PARTITION_S),
    default=0.0,
    show_default=True,
    help="Split (s).",
)
@seed_option(0, "First seed.")
@click.option("--list", "list_", is_flag=True, help="List the protocols and exit.")
@json_option()
def allocate_cmd(
    protocol: str | None,
    protocol_options: tuple[str, ...],
    drones: int | None,
    runs: int,
    loss: float,
    dup: float,
    reorder: bool,
    joins: int,
    leaves: int,
    crashes: int,
    partition_s: float,
    seed: int,
    list_: bool,
    as_json: bool,
) -> None:
    """Simulate the decentralized slot allocation over a seeded lossy network.

    Each run boots N anonymous drones, lets them agree on slots 0..N-1, then applies the
    joins, leaves, silent crashes and a partition at random times after the first
    consensus.  A run succeeds when it ends in a bijection all live drones agree on.
    """
    from encircle.protocol import DEFAULT_PROTOCOL, PROTOCOLS

    if list_:
        rows = [
            {
                "name": info.name,
                "default": info.name == DEFAULT_PROTOCOL,
                "needs_fleet_size": info.needs_fleet_size,
                "dynamic": info.dynamic,
                "handles_faults": info.handles_faults,
                "summary": info.summary,
            }
            for info in PROTOCOLS.values()
        ]
        if as_json:
            print_json({"default": DEFAULT_PROTOCOL, "protocols": rows})
        else:
            for r in rows:
                mark = "*" if r["default"] else " "
                click.echo(f"{mark} {r['name']:<14} {r['summary']}")
            click.echo("(* = default)")
        return
    from encircle.sim.allocation import AllocationScenario, run_many, summarize

    name = protocol if protocol is not None else DEFAULT_PROTOCOL
    check_protocol(name)
    if drones is None:
        raise click.UsageError("--drones is required")
    options = parse_protocol_options(name, protocol_options)
    scenario = AllocationScenario(
        protocol=name,
        drones=drones,
        loss=loss,
        dup=dup,
        reorder=reorder,
        joins=joins,
        leaves=leaves,
        crashes=crashes,
        partition_s=partition_s,
        agent_options=options,
    )
    try:
        scenario.validate()
    except ScenarioError as exc:
        raise click.UsageError(str(exc)) from None

    def bar(it: Iterable[object], total: int) -> Iterable[object]:
        return progress(it, total=total, desc=f"{name} N={drones}")

    seeds = range(seed, seed + runs)
    results = run_many(scenario, seeds, workers=min(_workers(), runs), progress=bar)  # type: ignore[arg-type]
    doc = summarize(scenario, results)
    if as_json:
        print_json(doc)
        return
    b = doc["broadcasts_per_drone"]
    t = doc["time_to_consensus_s"]
    click.echo(
        f"{name}: N={drones}, {runs} run(s), success {doc['success_rate'] * 100:.1f} % "
        f"({doc['failures']} failed)"
    )
    if b["mean"] is not None:
        click.echo(
            f"  broadcasts per drone to first consensus: mean {b['mean']:.3f}, "
            f"p50 {b['p50']:.3f}, p95 {b['p95']:.3f}, max {b['max']:.3f}"
        )
        click.echo(
            f"  bytes per drone to first consensus: mean {doc['bytes_per_drone']['mean']:.1f}"
        )
        click.echo(f"  time to first consensus: mean {t['mean']:.3f} s, p95 {t['p95']:.3f} s")


@click.command("allocation")
@out_dir_option("reproduce-allocation")
@_runs_option(100, "Runs per point.")
@click.option("--quick", is_flag=True, help="Fewer points and runs (a smoke test).")
@scheduler_option()
@json_option("Print the results as JSON.")
def reproduce_allocation_cmd(
    out_dir: Path, runs: int, quick: bool, scheduler: str | None, as_json: bool
) -> None:
    """Regenerate the paper's Figures 3-6 (allocation messages) beside its values."""
    from encircle.reproduce.allocation import reproduce_allocation

    check_outputs([Output("--out", out_dir, "dir", ("allocation.json",))])
    doc = reproduce_allocation(
        out_dir,
        runs=runs,
        quick=quick,
        workers=1 if quick else _workers(),
        scheduler=scheduler,
        progress=progress,
    )
    if as_json:
        print_json(doc)
        return
    click.echo(f"wrote {len(doc['files'])} files to {out_dir} in {doc['elapsed_s']:.1f} s")
    for line in doc["summary"]:
        click.echo(f"  {line}")


def register(main: click.Group, reproduce: click.Group) -> None:
    """Add ``allocate`` to main and ``allocation`` to reproduce."""
    main.add_command(allocate_cmd)
    reproduce.add_command(reproduce_allocation_cmd)

"""Regenerate the paper's allocation Figures 3-6 with every protocol as its own curve.

* Figure 3 - broadcasts per drone to consensus without loss vs N (paper: ≈ 2.5);
  ``paper-dynamic`` (formed one join at a time, O(N³) deliveries) up to N = 30.
* Figure 4 - the same at 10-50 % loss (paper: always reaches consensus; extra messages
  grow linearly, "factor close to 4.5" at 50 %, read here as ≈ 2.5 + 4.5 per drone).
* Figure 5 - total (non-heartbeat) broadcasts of a run with 0 / 5 / 10 changes (half
  joins, half leaves) vs N.
* Figure 6 - increase of that total with the number of joins, and of leaves, at N = 10.

Every point is ``runs`` seeded runs (default 100); seeds are a stable hash of the point
and the run index, so the output is deterministic and independent of the worker count.
"""

from __future__ import annotations

import json
import time
import zlib
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any, TypeVar

import numpy as np

from encircle._io import atomic_write_text, staged_output_dir
from encircle.sim.allocation import RunResult, Scenario, run_allocation

T = TypeVar("T")
Progress = Callable[..., Iterator[Any]]

STATIC_PROTOCOLS = ("paper-static", "gossip-rank")
DYNAMIC_PROTOCOLS = ("paper-dynamic", "gossip-rank")


def _points(quick: bool) -> dict[str, Any]:
    if quick:
        return {
            "fig3_n": [2, 5, 10],
            "fig3_dynamic_max_n": 10,
            "fig4_n": [2, 10],
            "fig4_loss": [0.1, 0.5],
            "fig5_n": [5, 10],
            "fig5_changes": [0, 5, 10],
            "fig6_n": 10,
            "fig6_changes": [0, 4, 10],
        }
    return {
        "fig3_n": [2, 5, 10, 20, 30, 50, 75, 100],
        "fig3_dynamic_max_n": 30,
        "fig4_n": [2, 5, 10, 25, 50, 100],
        "fig4_loss": [0.1, 0.2, 0.3, 0.4, 0.5],
        "fig5_n": [5, 10, 20, 30],
        "fig5_changes": [0, 5, 10],
        "fig6_n": 10,
        "fig6_changes": [0, 2, 4, 6, 8, 10],
    }


def _seed(tag: str, run: int) -> int:
    return (zlib.crc32(tag.encode()) << 12) + run


def _task(args: tuple[str, Scenario, int]) -> tuple[str, RunResult]:
    key, scenario, seed = args
    return key, run_allocation(scenario, seed)


def _tasks(runs: int, quick: bool) -> list[tuple[str, Scenario, int]]:
    p = _points(quick)
    tasks: list[tuple[str, Scenario, int]] = []

    def add(key: str, sc: Scenario) -> None:
        tasks.extend((key, sc, _seed(key, r)) for r in range(runs))

    for proto in STATIC_PROTOCOLS:
        for n in p["fig3_n"]:
            add(f"fig3|{proto}|{n}|0.0", Scenario(proto, n))
        for loss in p["fig4_loss"]:
            for n in p["fig4_n"]:
                add(f"fig4|{proto}|{n}|{loss}", Scenario(proto, n, loss=loss))
    for n in p["fig3_n"]:
        if n <= p["fig3_dynamic_max_n"]:
            add(f"fig3|paper-dynamic|{n}|0.0", Scenario("paper-dynamic", n))
    for proto in DYNAMIC_PROTOCOLS:
        for c in p["fig5_changes"]:
            for n in p["fig5_n"]:
                sc = Scenario(proto, n, joins=(c + 1) // 2, leaves=c // 2)
                add(f"fig5|{proto}|{n}|{c}", sc)
        n6 = p["fig6_n"]
        for c in p["fig6_changes"]:
            add(f"fig6|{proto}|joins|{c}", Scenario(proto, n6, joins=c))
            if c:
                add(f"fig6|{proto}|leaves|{c}", Scenario(proto, n6, leaves=min(c, n6 - 1)))
    # Long tasks first keeps both cores busy to the end.
    tasks.sort(key=lambda t: -(t[1].drones ** 2) * (1 + t[1].joins + t[1].leaves))
    return tasks


def _point(results: list[RunResult], metric: str) -> dict[str, Any]:
    if metric == "per_drone":
        vals = [
            r.broadcasts_to_consensus / r.initial_drones
            for r in results
            if r.first_consensus_s is not None
        ]
    else:
        vals = [
            float(sum(v for k, v in r.by_kind_total.items() if k != "BeatMessage")) for r in results
        ]
    a = np.asarray(vals, dtype=float)
    return {
        "mean": float(a.mean()) if a.size else None,
        "std": float(a.std()) if a.size else None,
        "runs": len(results),
        "success_rate": sum(r.success for r in results) / len(results) if results else 0.0,
    }


def reproduce_allocation(
    out_dir: str | Path,
    *,
    runs: int = 100,
    quick: bool = False,
    workers: int = 1,
    progress: Progress | None = None,
) -> dict[str, Any]:
    """Run every point, write the PNGs and ``allocation.json`` into ``out_dir``."""
    from encircle.reproduce.paper import paper_results
    from encircle.viz.allocation import plot_figure3, plot_figure4, plot_figure5, plot_figure6

    start = time.perf_counter()
    tasks = _tasks(runs, quick)
    grouped: dict[str, list[RunResult]] = {}
    it: Iterable[tuple[str, RunResult]]
    if workers > 1:
        pool = ProcessPoolExecutor(max_workers=workers)
        it = pool.map(_task, tasks, chunksize=max(1, min(16, len(tasks) // (16 * workers))))
    else:
        pool = None
        it = map(_task, tasks)
    try:
        if progress is not None:
            it = progress(it, total=len(tasks), desc="reproduce allocation")
        for key, res in it:
            grouped.setdefault(key, []).append(res)
    finally:
        if pool is not None:
            pool.shutdown()
    for v in grouped.values():
        v.sort(key=lambda r: r.seed)

    p = _points(quick)
    figs: dict[str, Any] = {"figure_3": {}, "figure_4": {}, "figure_5": {}, "figure_6": {}}
    for proto in STATIC_PROTOCOLS:
        figs["figure_3"][proto] = {
            str(n): _point(grouped[f"fig3|{proto}|{n}|0.0"], "per_drone") for n in p["fig3_n"]
        }
        figs["figure_4"][proto] = {
            str(loss): {
                str(n): _point(grouped[f"fig4|{proto}|{n}|{loss}"], "per_drone")
                for n in p["fig4_n"]
            }
            for loss in p["fig4_loss"]
        }
    figs["figure_3"]["paper-dynamic"] = {
        str(n): _point(grouped[f"fig3|paper-dynamic|{n}|0.0"], "per_drone")
        for n in p["fig3_n"]
        if n <= p["fig3_dynamic_max_n"]
    }
    for proto in DYNAMIC_PROTOCOLS:
        figs["figure_5"][proto] = {
            str(c): {str(n): _point(grouped[f"fig5|{proto}|{n}|{c}"], "total") for n in p["fig5_n"]}
            for c in p["fig5_changes"]
        }
        base = _point(grouped[f"fig6|{proto}|joins|0"], "total")["mean"] or 0.0
        f6: dict[str, dict[str, Any]] = {"joins": {}, "leaves": {}}
        for c in p["fig6_changes"]:
            for kind in ("joins", "leaves"):
                key = f"fig6|{proto}|{kind}|{c}" if c else f"fig6|{proto}|joins|0"
                pt = _point(grouped[key], "total")
                pt["increase"] = (pt["mean"] or 0.0) - base
                f6[kind][str(c)] = pt
        figs["figure_6"][proto] = f6

    paper = paper_results()["allocation"]
    doc: dict[str, Any] = {
        "runs_per_point": runs,
        "quick": quick,
        "points": p,
        "paper": paper,
        "metric_notes": {
            "figure_3_4": "broadcasts (all kinds) until the first consensus / initial N",
            "figure_5_6": "all broadcasts of the run except gossip-rank heartbeats (BEAT)",
        },
        "figures": figs,
    }
    summary = []
    for proto in STATIC_PROTOCOLS:
        f3 = figs["figure_3"][proto]
        last = str(p["fig3_n"][-1])
        summary.append(
            f"figure 3, {proto}: {f3[last]['mean']:.2f} broadcasts/drone at N={last} (paper ≈ 2.5)"
        )
        f4 = figs["figure_4"][proto][str(p["fig4_loss"][-1])]
        last4 = str(p["fig4_n"][-1])
        summary.append(
            f"figure 4, {proto}: {f4[last4]['mean']:.2f} broadcasts/drone at "
            f"{p['fig4_loss'][-1] * 100:.0f} % loss, N={last4}"
        )
    doc["summary"] = summary
    files: list[str] = []
    with staged_output_dir(out_dir) as stage:
        for name, fn in (
            ("figure3_static_no_loss.png", plot_figure3),
            ("figure4_static_loss.png", plot_figure4),
            ("figure5_dynamic_changes.png", plot_figure5),
            ("figure6_joins_leaves.png", plot_figure6),
        ):
            fn(doc, stage / name)
            files.append(name)
        doc["elapsed_s"] = time.perf_counter() - start
        doc["files"] = [*files, "allocation.json"]
        atomic_write_text(stage / "allocation.json", json.dumps(doc, indent=2))
    return doc

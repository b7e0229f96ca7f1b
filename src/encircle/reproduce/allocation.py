"""Regenerate the paper's allocation Figures 3-6 with every protocol as its own curve.

* Figure 3 - broadcasts per drone to consensus without loss vs N (paper: ≈ 2.5);
  ``paper-dynamic`` (formed one join at a time, O(N³) deliveries) up to N = 30; and the
  static protocols again under the *threaded* timing model of the paper's
  multi-threaded simulation (:func:`encircle.sim.allocation.run_threaded`), counted both
  to the first consensus and until every drone's loop has ended (all settled).
* Figure 4 - the same at 10-50 % loss (paper: always reaches consensus; extra messages
  grow linearly, "factor close to 4.5" at 50 %, read here as ≈ 2.5 + 4.5 per drone).
* Figure 5 - total (non-heartbeat) broadcasts of a run with 0 / 5 / 10 changes (half
  joins, half leaves) vs N.
* Figure 6 - increase of that total with the number of joins, and of leaves, at N = 10.

Every point is ``runs`` seeded runs (default 100); seeds are a stable hash of the point
and the run index, so the output is deterministic and independent of the worker count.
The runs are tasks of the sweep engine (:func:`encircle.sweep.run_tasks`): a Dask
``LocalCluster`` with ``workers`` processes, an existing cluster with ``scheduler``, or
this process alone with ``workers = 1``.
"""

from __future__ import annotations

import json
import time
import zlib
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path
from typing import Any, TypeVar

import numpy as np

from encircle._io import atomic_write_text, staged_output_dir
from encircle.sim.allocation import AllocationScenario, allocation_document
from encircle.sweep import Task, run_tasks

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


#: Metrics of the sweep engine's allocation rows used by the figures.
METRICS = (
    "success",
    "broadcasts_per_drone",
    "broadcasts_to_settled_per_drone",
    "non_heartbeat_total",
)
Row = dict[str, Any]


def _tasks(runs: int, quick: bool) -> list[tuple[str, AllocationScenario, int]]:
    p = _points(quick)
    tasks: list[tuple[str, AllocationScenario, int]] = []

    def add(key: str, sc: AllocationScenario) -> None:
        tasks.extend((key, sc, _seed(key, r)) for r in range(runs))

    for proto in STATIC_PROTOCOLS:
        for n in p["fig3_n"]:
            add(f"fig3|{proto}|{n}|0.0", AllocationScenario(proto, n))
        for loss in p["fig4_loss"]:
            for n in p["fig4_n"]:
                add(f"fig4|{proto}|{n}|{loss}", AllocationScenario(proto, n, loss=loss))
    for n in p["fig3_n"]:
        if n <= p["fig3_dynamic_max_n"]:
            add(f"fig3|paper-dynamic|{n}|0.0", AllocationScenario("paper-dynamic", n))
    for proto in STATIC_PROTOCOLS:
        for n in p["fig3_n"]:
            add(f"fig3t|{proto}|{n}|0.0", AllocationScenario(proto, n, timing="threaded"))
    for proto in DYNAMIC_PROTOCOLS:
        for c in p["fig5_changes"]:
            for n in p["fig5_n"]:
                sc = AllocationScenario(proto, n, joins=(c + 1) // 2, leaves=c // 2)
                add(f"fig5|{proto}|{n}|{c}", sc)
        n6 = p["fig6_n"]
        for c in p["fig6_changes"]:
            add(f"fig6|{proto}|joins|{c}", AllocationScenario(proto, n6, joins=c))
            if c:
                add(
                    f"fig6|{proto}|leaves|{c}", AllocationScenario(proto, n6, leaves=min(c, n6 - 1))
                )
    # Long tasks first keeps both cores busy to the end.
    tasks.sort(key=lambda t: -(t[1].drones ** 2) * (1 + t[1].joins + t[1].leaves))
    return tasks


def _point(results: list[Row], metric: str) -> dict[str, Any]:
    if results and any(r["status"] != "ok" for r in results):
        bad = next(r for r in results if r["status"] != "ok")
        raise RuntimeError(f"allocation run {bad['point']} seed {bad['seed']}: {bad['error']}")
    if metric == "per_drone":
        vals = [r["broadcasts_per_drone"] for r in results if r["broadcasts_per_drone"] is not None]
    elif metric == "to_settled":
        vals = [
            r["broadcasts_to_settled_per_drone"]
            for r in results
            if r["broadcasts_to_settled_per_drone"] is not None
        ]
    else:
        vals = [float(r["non_heartbeat_total"]) for r in results]
    a = np.asarray(vals, dtype=float)
    return {
        "mean": float(a.mean()) if a.size else None,
        "std": float(a.std()) if a.size else None,
        "runs": len(results),
        "success_rate": sum(bool(r["success"]) for r in results) / len(results) if results else 0.0,
    }


def reproduce_allocation(
    out_dir: str | Path,
    *,
    runs: int = 100,
    quick: bool = False,
    workers: int = 1,
    scheduler: str | None = None,
    progress: Progress | None = None,
) -> dict[str, Any]:
    """Run every point, write the PNGs and ``allocation.json`` into ``out_dir``.

    ``workers`` > 1: a Dask ``LocalCluster`` of that many processes; ``scheduler``: an
    existing Dask cluster; otherwise the runs go one by one in this process.
    """
    from encircle.reproduce.paper import paper_results
    from encircle.viz.allocation import plot_figure3, plot_figure4, plot_figure5, plot_figure6

    start = time.perf_counter()
    tasks = [
        Task.make(
            "allocation",
            allocation_document(sc, seed),
            {"point": key, "seed": seed},
            METRICS,
            index=k,
        )
        for k, (key, sc, seed) in enumerate(_tasks(runs, quick))
    ]

    def bar(it: Iterable[Any], total: int, desc: str) -> Iterator[Any]:
        assert progress is not None
        return progress(it, total=total, desc=desc)

    engine = "dask" if workers > 1 or scheduler is not None else "local"
    done = run_tasks(
        tasks,
        None,
        engine=engine,
        scheduler=scheduler,
        workers=workers if scheduler is None else None,
        progress=bar if progress is not None else None,
        desc="reproduce allocation",
    )
    grouped: dict[str, list[Row]] = {}
    for row in done.rows:
        grouped.setdefault(str(row["point"]), []).append(row)
    for v in grouped.values():
        v.sort(key=lambda r: int(r["seed"]))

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
    timing: dict[str, Any] = {}
    timing["figure_3_threaded"] = {
        proto: {str(n): _point(grouped[f"fig3t|{proto}|{n}|0.0"], "per_drone") for n in p["fig3_n"]}
        for proto in STATIC_PROTOCOLS
    }
    timing["figure_3_to_settled"] = {
        model: {
            str(n): _point(grouped[f"{tag}|paper-static|{n}|0.0"], "to_settled")
            for n in p["fig3_n"]
        }
        for model, tag in (("network", "fig3"), ("threaded", "fig3t"))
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
        "engine": done.engine,
        "metric_notes": {
            "figure_3_4": "broadcasts (all kinds) until the first consensus / initial N",
            "figure_3_threaded": "the same under the threaded timing model (one thread per "
            "drone, round robin, 1 ms slices, shared mailboxes)",
            "figure_3_to_settled": "paper-static: broadcasts until every drone has agreed and "
            "ended its loop (settled) / N, network and threaded timing",
            "figure_5_6": "all broadcasts of the run except gossip-rank heartbeats (BEAT)",
        },
        "figures": figs,
        "timing_models": timing,
    }
    summary = []
    for proto in STATIC_PROTOCOLS:
        f3 = figs["figure_3"][proto]
        last = str(p["fig3_n"][-1])
        summary.append(
            f"figure 3, {proto}: {f3[last]['mean']:.2f} broadcasts/drone at N={last} (paper ≈ 2.5)"
        )
        f3t = timing["figure_3_threaded"][proto]
        summary.append(
            f"figure 3, {proto}, threaded timing: "
            + ", ".join(f"{f3t[str(n)]['mean']:.2f}" for n in p["fig3_n"])
            + f" broadcasts/drone at N = {', '.join(str(n) for n in p['fig3_n'])}"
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

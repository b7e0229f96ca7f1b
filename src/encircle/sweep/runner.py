"""What one sweep task does: run the simulation of its document, return one table row.

:func:`run_flight` is the single place where the sweep calls the flight simulator (the
same entry points as ``encircle simulate``); :func:`run_allocation_task` the single place
where it calls the allocation simulator.  :func:`run_task` never raises: a failing run
becomes a row with ``status = "failed"`` and its error, so that one bad run does not stop
a sweep.
"""

from __future__ import annotations

import math
import os
import socket
import time
import traceback
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from encircle.sweep.spec import Task

#: Columns every row has besides the parameters and the metrics.
STATUS_COLUMNS = ("key", "cell", "index", "status", "error")
#: Columns that describe where and how fast a run went (not compared between engines).
RUN_INFO_COLUMNS = ("wall_s", "worker")


def flatten(obj: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """``{"a": {"b": 1}}`` -> ``{"a.b": 1}`` (lists are kept as values)."""
    out: dict[str, Any] = {}
    for k, v in obj.items():
        name = f"{prefix}{k}"
        if isinstance(v, Mapping):
            out.update(flatten(v, name + "."))
        else:
            out[name] = v
    return out


def run_flight(document: Mapping[str, Any], base_dir: str = ".") -> dict[str, Any]:
    """Fly one flight scenario document; returns its summary flattened (``a.b`` keys).

    Uses :func:`encircle.sim.scenario.parse_scenario` and :class:`encircle.sim.world.World`
    exactly as ``encircle simulate`` does (with the controller of
    :func:`encircle.sim.scenario.controller_config`), without recording the trajectory.
    """
    from encircle.sim.scenario import controller_config, parse_scenario
    from encircle.sim.world import World

    scenario = parse_scenario(dict(document), origin="sweep", base_dir=Path(base_dir))
    world = World(scenario, controller=controller_config(scenario), record=False)
    result = world.run()
    summary = dict(result.summary)
    extra = summary.pop("extra", {})
    flat = flatten(summary)
    reform = extra.get("reformation", [])
    flat["reformed_after_s"] = reform[0]["reformed_after_s"] if reform else None
    flat["min_separation_time_s"] = extra.get("min_separation_time_s")
    return flat


def run_allocation_task(document: Mapping[str, Any]) -> dict[str, Any]:
    """Play one allocation scenario document; returns its metrics."""
    from encircle.sim.allocation import allocation_scenario, run_allocation

    scenario, seed = allocation_scenario(document)
    r = run_allocation(scenario, seed)
    n = max(1, r.initial_drones)
    reached = r.first_consensus_s is not None
    return {
        "success": r.success,
        "reason": r.reason,
        "first_consensus_s": r.first_consensus_s,
        "broadcasts_to_consensus": r.broadcasts_to_consensus,
        "broadcasts_per_drone": r.broadcasts_to_consensus / n if reached else None,
        "broadcasts_to_settled": r.broadcasts_to_settled,
        "broadcasts_to_settled_per_drone": (
            r.broadcasts_to_settled / n if r.broadcasts_to_settled is not None else None
        ),
        "bytes_to_consensus": r.bytes_to_consensus,
        "broadcasts_total": r.broadcasts_total,
        "bytes_total": r.bytes_total,
        "non_heartbeat_total": sum(v for k, v in r.by_kind_total.items() if k != "BeatMessage"),
        "final_drones": r.final_drones,
        "end_s": r.end_s,
        "movement_checks": r.movement_checks,
        "movement_violations": r.movement_violations,
    }


def _worker_name() -> str:
    try:
        from distributed import get_worker

        return str(get_worker().name)
    except (ImportError, ValueError):
        return f"{socket.gethostname()}:{os.getpid()}"


def _clean(v: Any) -> Any:
    if hasattr(v, "item") and not isinstance(v, (list, tuple, dict)):
        v = v.item()
    if isinstance(v, float) and math.isnan(v):
        return None
    return v


#: Error prefix of a run the engine could not run at all (a worker failed, not the
#: simulation); such runs are run again when a sweep resumes.
ENGINE_ERROR = "engine: "


def failed_row(task: Task, exc: BaseException | None, worker: str = "") -> dict[str, Any]:
    """The row of ``task`` when a worker could not run it at all (e.g. a worker without
    encircle); its error starts with :data:`ENGINE_ERROR`."""
    row: dict[str, Any] = {
        "key": task.key,
        "cell": task.cell,
        "index": task.index,
        "status": "failed",
        "error": f"{ENGINE_ERROR}{type(exc).__name__}: {' '.join(str(exc).split())}",
    }
    row.update({k: _clean(v) for k, v in task.params.items()})
    row.update(dict.fromkeys(task.metrics))
    row["wall_s"] = 0.0
    row["worker"] = worker
    return row


def run_task(task: Task) -> dict[str, Any]:
    """Run ``task`` and return its row: status columns, parameters, metrics, run info."""
    start = time.perf_counter()
    row: dict[str, Any] = {
        "key": task.key,
        "cell": task.cell,
        "index": task.index,
        "status": "ok",
        "error": "",
    }
    row.update({k: _clean(v) for k, v in task.params.items()})
    try:
        if task.kind == "flight":
            values = run_flight(task.document, task.base_dir)
        elif task.kind == "allocation":
            values = run_allocation_task(task.document)
        else:
            raise ValueError(f"unknown task kind {task.kind!r}")
        missing = [m for m in task.metrics if m not in values]
        if missing:
            known = ", ".join(sorted(values))
            raise KeyError(f"unknown metric {missing[0]!r} (known: {known})")
        for m in task.metrics:
            row[m] = _clean(values[m])
    except Exception as exc:
        row["status"] = "failed"
        last = traceback.extract_tb(exc.__traceback__)[-1:] if exc.__traceback__ else []
        where = f" ({Path(last[0].filename).name}:{last[0].lineno})" if last else ""
        row["error"] = f"{type(exc).__name__}: {' '.join(str(exc).split())}{where}"
        for m in task.metrics:
            row[m] = None
    row["wall_s"] = time.perf_counter() - start
    row["worker"] = _worker_name()
    return row

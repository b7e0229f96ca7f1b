"""Parameter sweeps: many seeded runs of one base scenario, as tasks on Dask distributed.

* :mod:`encircle.sweep.spec` - the TOML spec, dotted keys, grid and random draws, seeds;
* :mod:`encircle.sweep.runner` - what one task runs (flight or allocation), one row each;
* :mod:`encircle.sweep.engine` - Dask ``LocalCluster`` / existing scheduler / in process,
  resumable through the run table;
* :mod:`encircle.sweep.table` - Parquet + CSV table and the journal;
* :mod:`encircle.sweep.summary` - per-cell mean, CI and min/max; plots with bands.

``encircle sweep SPEC.toml`` is :func:`sweep`; ``docs/sweep.md`` describes the spec.
"""

from __future__ import annotations

import copy
import time
from pathlib import Path
from typing import Any

from encircle.errors import ScenarioError
from encircle.sweep.engine import Progress, SweepError, SweepRun, cores, run_tasks
from encircle.sweep.spec import SweepSpec, Task, derive_seed, load_spec, parse_spec, set_dotted
from encircle.sweep.summary import plot_metrics, summarize_cells, write_summary

__all__ = [
    "SweepError",
    "SweepRun",
    "SweepSpec",
    "Task",
    "cores",
    "derive_seed",
    "load_spec",
    "parse_spec",
    "run_tasks",
    "set_dotted",
    "sweep",
    "validate_cells",
]


def validate_cells(spec: SweepSpec) -> None:
    """Check every cell's document before anything runs (raises ScenarioError naming the
    cell): a typo in a dotted key then fails at once instead of in every run."""
    seen: set[str] = set()
    for cell in spec.cells():
        doc = copy.deepcopy(dict(spec.base))
        for key, value in cell.items():
            set_dotted(doc, key, value, spec.name)
        label = ", ".join(f"{k} = {v!r}" for k, v in cell.items()) or "the base scenario"
        text = repr(sorted(cell.items()))
        if text in seen:
            continue
        seen.add(text)
        try:
            if spec.kind == "flight":
                from encircle.sim.scenario import parse_scenario

                parse_scenario(doc, origin=f"{spec.name} ({label})", base_dir=spec.base_dir)
            else:
                from encircle.sim.allocation import allocation_scenario

                allocation_scenario(doc, origin=f"{spec.name} ({label})")
        except ScenarioError:
            raise
        except (ValueError, TypeError) as exc:
            raise ScenarioError(f"{spec.name} ({label}): {exc}") from None


def sweep(
    spec: SweepSpec,
    out: str | Path,
    *,
    engine: str = "dask",
    scheduler: str | None = None,
    workers: int | None = None,
    progress: Progress | None = None,
    retry_failed: bool = False,
    plots: bool = True,
) -> dict[str, Any]:
    """Run ``spec`` into ``out``: table (Parquet + CSV), summary, plots; returns a report
    with ``runs``, ``ran``, ``skipped``, ``failed``, ``table``, ``csv``, ``summary``,
    ``plots``, ``engine`` and ``wall_s``."""
    start = time.perf_counter()
    validate_cells(spec)
    tasks = spec.tasks()
    out_path = Path(out)
    result = run_tasks(
        tasks,
        out_path,
        engine=engine,
        scheduler=scheduler,
        workers=workers,
        progress=progress,
        retry_failed=retry_failed,
        desc=spec.name,
    )
    cells = summarize_cells(result.rows, spec.varied, spec.metrics)
    summary_json, summary_csv = write_summary(out_path, cells, spec.metrics)
    names = (
        plot_metrics(out_path, cells, spec.varied, spec.metrics, name=spec.name) if plots else []
    )
    errors = sorted({str(r["error"]) for r in result.rows if r.get("status") != "ok"})
    return {
        "runs": len(result.rows),
        "ran": result.ran,
        "skipped": result.skipped,
        "failed": result.failed,
        "cells": len(cells),
        "table": str(result.table),
        "csv": str(result.csv),
        "summary": str(summary_json),
        "summary_csv": str(summary_csv),
        "plots": [str(out_path / n) for n in names],
        "errors": errors[:10],
        "engine": result.engine,
        "workers": result.workers,
        "wall_s": time.perf_counter() - start,
    }

"""The sweep engine: every run is a task on Dask distributed.

By default :func:`run_tasks` starts a ``distributed.LocalCluster`` with one worker process
per core (one thread each: the simulators are single-threaded numpy); ``scheduler`` runs
the same tasks on an existing cluster (``dask scheduler`` / ``dask worker``, or any
deployment that gives a scheduler address).  ``engine="local"`` runs them in this process,
one after the other (for tiny sweeps and tests).  Whatever the engine, each task's seed
is in its document (derived from the spec, see :mod:`encircle.sweep.spec`) and the rows
are returned in task order, so the table does not depend on the engine or the number of
workers (apart from the ``wall_s`` and ``worker`` columns).
"""

from __future__ import annotations

import logging
import os
import time
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

from encircle.errors import EncircleError
from encircle.sweep.runner import (
    ENGINE_ERROR,
    RUN_INFO_COLUMNS,
    STATUS_COLUMNS,
    failed_row,
    run_task,
)
from encircle.sweep.spec import Task
from encircle.sweep.table import JOURNAL, Journal, columns_of, existing_rows, write_tables

Progress = Callable[[Iterable[Any], int, str], Iterator[Any]]
T = TypeVar("T")
R = TypeVar("R")
ENGINES = ("dask", "local")


class SweepError(EncircleError):
    """The sweep cannot run (no scheduler at the address, a bad engine option)."""


@dataclass
class SweepRun:
    """Outcome of :func:`run_tasks`: rows in task order and what happened."""

    rows: list[dict[str, Any]]
    ran: int
    skipped: int
    failed: int
    wall_s: float
    engine: str
    workers: int
    table: Path | None = None
    csv: Path | None = None
    columns: list[str] = field(default_factory=list)


def cores() -> int:
    """Cores this process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


def _relabel(stored: dict[str, Any], task: Task) -> dict[str, Any]:
    """A stored row of the same run (same key) labelled with this task's parameters."""
    row = {k: v for k, v in stored.items() if k not in task.params}
    row.update({"cell": task.cell, "index": task.index, **dict(task.params)})
    for m in task.metrics:
        row.setdefault(m, None)
    return row


def _order_columns(tasks: Sequence[Task], rows: Sequence[dict[str, Any]]) -> list[str]:
    params: list[str] = []
    for t in tasks[:1]:
        params = list(t.params)
    metrics = list(tasks[0].metrics) if tasks else []
    first = [*STATUS_COLUMNS, *params, *metrics]
    cols = columns_of(rows, first)
    tail = [c for c in RUN_INFO_COLUMNS if c in cols]
    return [c for c in cols if c not in tail] + tail


class _Executor:
    """Yields rows of ``todo`` as they finish (any order)."""

    def __init__(self, engine: str, scheduler: str | None, workers: int | None) -> None:
        if engine not in ENGINES:
            raise SweepError(f"unknown engine {engine!r} (use one of {', '.join(ENGINES)})")
        self.engine = engine
        self.scheduler = scheduler
        self.workers = workers
        self.client: Any = None
        self.cluster: Any = None
        self.nworkers = 1

    def __enter__(self) -> _Executor:
        if self.engine == "local":
            return self
        from distributed import Client, LocalCluster

        if self.scheduler is not None:
            try:
                self.client = Client(self.scheduler, timeout="10s")
            except (OSError, TimeoutError) as exc:
                raise SweepError(
                    f"cannot reach the Dask scheduler {self.scheduler}: {exc}"
                ) from None
            if self.workers is not None:
                try:
                    self.client.wait_for_workers(self.workers, timeout=60)
                except TimeoutError:
                    self.client.close()
                    raise SweepError(
                        f"fewer than {self.workers} workers connected to {self.scheduler} "
                        "within 60 s"
                    ) from None
            self.nworkers = max(1, len(self.client.scheduler_info().get("workers", {})))
        else:
            n = self.workers if self.workers is not None else cores()
            self.cluster = LocalCluster(
                n_workers=n,
                threads_per_worker=1,
                processes=True,
                dashboard_address="127.0.0.1:0",  # never the fixed port 8787
                silence_logs=logging.ERROR,
            )
            self.client = Client(self.cluster)
            self.nworkers = n
        return self

    def __exit__(self, *exc: object) -> None:
        if self.client is not None:
            self.client.close()
        if self.cluster is not None:
            self.cluster.close()

    def describe(self) -> str:
        if self.engine == "local":
            return "local (in process)"
        if self.scheduler is not None:
            return f"dask scheduler {self.scheduler} ({self.nworkers} workers)"
        return f"dask LocalCluster ({self.nworkers} worker processes)"

    def imap(self, fn: Callable[[T], R], items: Sequence[T]) -> Iterator[tuple[int, R]]:
        """``(k, fn(items[k]))`` as the calls finish (any order)."""
        if self.engine == "local":
            for k, item in enumerate(items):
                yield k, fn(item)
            return
        from distributed import as_completed

        futures = self.client.map(fn, list(items), pure=False)
        index = {f.key: k for k, f in enumerate(futures)}
        try:
            for fut in as_completed(futures):
                yield index[fut.key], fut.result()
        finally:
            self.client.cancel(futures)

    def rows(self, todo: Sequence[Task]) -> Iterator[dict[str, Any]]:
        if self.engine == "local":
            for task in todo:
                yield run_task(task)
            return
        from distributed import as_completed

        futures = self.client.map(
            run_task, list(todo), key=[f"encircle-run-{t.key}" for t in todo], pure=False
        )
        by_key = {f.key: t for f, t in zip(futures, todo, strict=True)}
        try:
            for fut in as_completed(futures):
                if fut.status == "error":  # the worker could not run the task at all
                    yield failed_row(by_key[fut.key], fut.exception())
                elif fut.status != "finished":  # cancelled: interrupted, or no cluster
                    raise SweepError(
                        "the sweep was interrupted (its tasks were cancelled); rerun it "
                        "with the same --out to resume"
                    )
                else:
                    yield fut.result()
        finally:
            self.client.cancel(futures)


def map_ordered(
    fn: Callable[[T], R],
    items: Sequence[T],
    *,
    engine: str = "dask",
    scheduler: str | None = None,
    workers: int | None = None,
    progress: Progress | None = None,
    desc: str = "",
) -> list[R]:
    """``[fn(x) for x in items]`` as tasks of the engine, in item order.

    For multi-run commands whose results are not table rows (``encircle allocate``):
    ``fn`` must be importable by the workers and must not depend on process state.
    """
    out: dict[int, R] = {}
    with _Executor(engine if items else "local", scheduler, workers) as ex:
        it: Iterable[tuple[int, R]] = ex.imap(fn, items)
        if progress is not None:
            it = progress(it, len(items), desc)
        for k, value in it:
            out[k] = value
    return [out[k] for k in range(len(items))]


def run_tasks(
    tasks: Sequence[Task],
    out: str | Path | None = None,
    *,
    engine: str = "dask",
    scheduler: str | None = None,
    workers: int | None = None,
    progress: Progress | None = None,
    retry_failed: bool = False,
    desc: str = "sweep",
    save_every_s: float = 10.0,
) -> SweepRun:
    """Run ``tasks``; with ``out``, resume from and write the run table there.

    Runs already in ``out`` (same key) are skipped (failed ones too, unless
    ``retry_failed``); every finished row goes to the journal at once, and the tables are
    rewritten every ``save_every_s`` and at the end - also when the sweep is interrupted.
    """
    start = time.perf_counter()
    out_path = Path(out) if out is not None else None
    stored = existing_rows(out_path) if out_path is not None else {}
    done: dict[str, dict[str, Any]] = {}
    for t in tasks:
        row = stored.get(t.key)
        if row is None:
            continue
        engine_error = str(row.get("error", "")).startswith(ENGINE_ERROR)
        if row.get("status") == "ok" or not (retry_failed or engine_error):
            done[t.key] = row
    todo: list[Task] = []
    queued: set[str] = set()
    for t in tasks:
        if t.key not in done and t.key not in queued:
            queued.add(t.key)
            todo.append(t)
    skipped = sum(1 for t in tasks if t.key in done)
    ran = 0

    def assemble() -> list[dict[str, Any]]:
        return [_relabel(done[t.key], t) for t in tasks if t.key in done]

    def save() -> None:
        if out_path is not None:
            rows = assemble()
            write_tables(out_path, rows, _order_columns(tasks, rows))

    # nothing to run: no cluster to start; the executor connects before anything is written
    executor = _Executor(engine if todo else "local", scheduler, workers)
    with executor:
        journal = Journal(out_path / JOURNAL) if out_path is not None else None
        try:
            it: Iterable[dict[str, Any]] = executor.rows(todo) if todo else iter(())
            if progress is not None:
                it = progress(it, len(todo), desc)
            last_save = time.perf_counter()
            for row in it:
                done[str(row["key"])] = row
                ran += 1
                if journal is not None:
                    journal.append(row)
                if time.perf_counter() - last_save > save_every_s:
                    save()
                    last_save = time.perf_counter()
        finally:
            if journal is not None:
                journal.close()
            save()
    rows = assemble()
    result = SweepRun(
        rows=rows,
        ran=ran,
        skipped=skipped,
        failed=sum(1 for r in rows if r.get("status") != "ok"),
        wall_s=time.perf_counter() - start,
        engine=executor.describe(),
        workers=executor.nworkers,
        columns=_order_columns(tasks, rows),
    )
    if out_path is not None:
        result.table, result.csv = out_path / "table.parquet", out_path / "table.csv"
    return result

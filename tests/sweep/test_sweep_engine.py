"""The sweep engine: Dask LocalCluster vs in process, resuming, failed runs, the table."""

from __future__ import annotations

import copy
import json
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from encircle.sweep import Task, parse_spec, run_tasks, sweep
from encircle.sweep.runner import RUN_INFO_COLUMNS
from encircle.sweep.table import JOURNAL, read_journal

BASE = {
    "shape": {"kind": "circle", "harmonics": 8, "scale_m": 10.0},
    "fleet": {"drones": 3, "spacing_m": 3.0, "ground_below_m": 5.0},
    "run": {"duration_s": 2.0, "dt_s": 0.05, "log_rate_hz": 0.0},
}
METRICS = ["collisions", "min_separation_m", "messages", "formation_error_m.rms"]


def tiny_spec(seeds: int = 2) -> dict[str, object]:
    return {
        "kind": "flight",
        "base": copy.deepcopy(BASE),
        "seeds": seeds,
        "metrics": METRICS,
        "vary": {"fleet.drones": [2, 3], "network.loss": [0.0, 0.3]},
    }


def comparable(rows: list[dict[str, object]]) -> list[dict[str, object]]:
    return [{k: v for k, v in r.items() if k not in RUN_INFO_COLUMNS} for r in rows]


@pytest.mark.slow
def test_local_cluster_gives_the_in_process_table(tmp_path: Path) -> None:
    spec = parse_spec(tiny_spec())
    a = sweep(spec, tmp_path / "dask", engine="dask", workers=2, plots=False)
    b = sweep(spec, tmp_path / "local", engine="local", plots=False)
    assert a["runs"] == b["runs"] == 8 and a["failed"] == b["failed"] == 0
    assert "LocalCluster (2 worker processes)" in a["engine"]
    ta = pq.read_table(a["table"]).to_pylist()
    tb = pq.read_table(b["table"]).to_pylist()
    assert comparable(ta) == comparable(tb)
    assert [r["index"] for r in ta] == list(range(8))
    assert len({r["worker"] for r in ta}) >= 1
    csv_a = Path(a["csv"]).read_text(encoding="utf-8").splitlines()
    assert csv_a[0].startswith("key,cell,index,status,error,fleet.drones,network.loss,seed")
    assert len(csv_a) == 9


def test_resume_runs_only_the_missing_runs(tmp_path: Path) -> None:
    spec = parse_spec(tiny_spec())
    tasks = spec.tasks()
    first = run_tasks(tasks[:3], tmp_path, engine="local")
    assert (first.ran, first.skipped) == (3, 0)
    # a stopped sweep: the journal has a torn last line
    with open(tmp_path / JOURNAL, "a", encoding="utf-8") as fh:
        fh.write('{"key": "abc", "sta')
    assert len(read_journal(tmp_path / JOURNAL)) == 3
    second = run_tasks(tasks, tmp_path, engine="local")
    assert (second.ran, second.skipped) == (5, 3)
    third = run_tasks(tasks, tmp_path, engine="local")
    assert (third.ran, third.skipped) == (0, 8)
    fresh = run_tasks(tasks, tmp_path / "fresh", engine="local")
    assert comparable(third.rows) == comparable(fresh.rows)
    # the Parquet table alone is enough to resume (journal lost)
    (tmp_path / JOURNAL).unlink()
    assert run_tasks(tasks, tmp_path, engine="local").ran == 0


def test_a_failed_run_is_recorded_and_does_not_stop_the_sweep(tmp_path: Path) -> None:
    good = parse_spec(tiny_spec(seeds=1)).tasks()[:2]
    bad_doc = copy.deepcopy(BASE)
    bad_doc["fleet"]["drones"] = 0  # type: ignore[index]
    bad = Task.make("flight", bad_doc, {"fleet.drones": 0, "seed": 1}, METRICS, index=2)
    res = run_tasks([*good, bad], tmp_path, engine="local")
    assert res.failed == 1 and res.ran == 3
    row = res.rows[2]
    assert row["status"] == "failed"
    assert "ScenarioError" in str(row["error"]) and "drones" in str(row["error"])
    assert row["collisions"] is None
    assert [r["status"] for r in res.rows[:2]] == ["ok", "ok"]
    # failed runs are kept when resuming, and run again on request
    assert run_tasks([*good, bad], tmp_path, engine="local").ran == 0
    assert run_tasks([*good, bad], tmp_path, engine="local", retry_failed=True).ran == 1


def test_summary_and_plots(tmp_path: Path) -> None:
    spec = parse_spec(tiny_spec(seeds=3))
    report = sweep(spec, tmp_path, engine="local")
    cells = json.loads(Path(report["summary"]).read_text(encoding="utf-8"))
    assert len(cells) == 4
    c = cells[0]
    assert c["runs"] == 3 and c["failed"] == 0
    sep = c["min_separation_m"]
    assert sep["n"] == 3 and sep["min"] <= sep["mean"] <= sep["max"]
    assert sep["ci95"] >= 0
    table = pq.read_table(report["table"]).to_pylist()
    mine = [r["min_separation_m"] for r in table if r["cell"] == c["cell"]]
    assert sep["mean"] == pytest.approx(sum(mine) / 3)
    # a formation error that is still infinite after 2 s counts as non-finite
    assert c["formation_error_m.rms"]["nonfinite"] + c["formation_error_m.rms"]["n"] == 3
    names = {Path(p).name for p in report["plots"]}
    assert {"plot_min_separation_m.png", "plot_messages.png"} <= names
    for p in report["plots"]:
        assert Path(p).read_bytes()[:4] == b"\x89PNG"


def test_allocation_sweep_in_process(tmp_path: Path) -> None:
    spec = parse_spec(
        {
            "kind": "allocation",
            "base": {"allocation": {"protocol": "paper-static", "drones": 4}},
            "seeds": 2,
            "metrics": ["success", "broadcasts_per_drone"],
            "vary": {
                "allocation.drones": [3, 5],
                "allocation.timing": ["network", "threaded"],
            },
        }
    )
    report = sweep(spec, tmp_path, engine="local", plots=False)
    assert report["runs"] == 8 and report["failed"] == 0
    rows = pq.read_table(report["table"]).to_pylist()
    assert all(r["success"] for r in rows)
    assert all(r["broadcasts_per_drone"] > 0 for r in rows)


@pytest.mark.slow
def test_run_many_on_the_engine_keeps_the_seed_order() -> None:
    from encircle.sim.allocation import LOCAL_BELOW, AllocationScenario, run_many

    sc = AllocationScenario("paper-static", 4)
    seeds = list(range(LOCAL_BELOW))
    on_cluster = run_many(sc, seeds, workers=2)
    in_process = run_many(sc, seeds, workers=1)
    assert on_cluster == in_process
    assert [r.seed for r in on_cluster] == seeds


def test_failed_row_of_a_task_that_never_ran() -> None:
    from encircle.sweep.runner import failed_row

    task = parse_spec(tiny_spec(seeds=1)).tasks()[0]
    row = failed_row(task, ModuleNotFoundError("No module named 'encircle'"), "w9")
    assert row["status"] == "failed" and row["key"] == task.key
    assert row["error"] == "engine: ModuleNotFoundError: No module named 'encircle'"
    assert all(row[m] is None for m in METRICS) and row["worker"] == "w9"
    assert row["fleet.drones"] == task.params["fleet.drones"]


def test_engine_failures_are_run_again_when_resuming(tmp_path: Path) -> None:
    from encircle.sweep.runner import failed_row
    from encircle.sweep.table import Journal

    tasks = parse_spec(tiny_spec(seeds=1)).tasks()[:2]
    journal = Journal(tmp_path / JOURNAL)
    journal.append(failed_row(tasks[0], ConnectionError("worker lost")))
    journal.close()
    res = run_tasks(tasks, tmp_path, engine="local")
    assert (res.ran, res.skipped, res.failed) == (2, 0, 0)

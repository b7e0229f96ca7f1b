"""``encircle sweep --scheduler``: a real scheduler and two workers started on loopback."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from encircle.sweep.runner import RUN_INFO_COLUMNS

SPEC = """
kind = "flight"
seeds = 2
metrics = ["collisions", "min_separation_m", "messages"]
[base.shape]
kind = "circle"
harmonics = 8
scale_m = 10.0
[base.fleet]
drones = 3
spacing_m = 3.0
ground_below_m = 5.0
[base.run]
duration_s = 2.0
dt_s = 0.05
log_rate_hz = 0.0
[vary]
"fleet.drones" = [2, 3]
"network.loss" = [0.0, 0.3]
"""

DASK = [sys.executable, "-m", "distributed.cli.dask_scheduler"]
WORKER = [sys.executable, "-m", "distributed.cli.dask_worker"]


def _env() -> dict[str, str]:
    env = dict(os.environ)
    src = str(Path(__file__).resolve().parents[2] / "src")
    env["PYTHONPATH"] = os.pathsep.join([src, *filter(None, [env.get("PYTHONPATH")])])
    return env


@pytest.fixture
def cluster(tmp_path: Path) -> Iterator[str]:
    """A scheduler on 127.0.0.1 (free port) and two single-thread worker processes."""
    info = tmp_path / "scheduler.json"
    procs: list[subprocess.Popen[bytes]] = []
    log = open(tmp_path / "cluster.log", "wb")  # noqa: SIM115 - closed below
    try:
        procs.append(
            subprocess.Popen(
                [
                    *DASK,
                    "--host",
                    "127.0.0.1",
                    "--port",
                    "0",
                    "--no-dashboard",
                    "--scheduler-file",
                    str(info),
                ],
                env=_env(),
                stdout=log,
                stderr=log,
            )
        )
        deadline = time.monotonic() + 30
        while not info.exists() or not info.read_text(encoding="utf-8").strip():
            assert time.monotonic() < deadline, "the scheduler did not start"
            time.sleep(0.1)
        address = json.loads(info.read_text(encoding="utf-8"))["address"]
        assert address.startswith("tcp://127.0.0.1:")
        for k in range(2):
            procs.append(
                subprocess.Popen(
                    [
                        *WORKER,
                        address,
                        "--nthreads",
                        "1",
                        "--nworkers",
                        "1",
                        "--host",
                        "127.0.0.1",
                        "--no-dashboard",
                        "--no-nanny",
                        "--name",
                        f"w{k}",
                    ],
                    env=_env(),
                    stdout=log,
                    stderr=log,
                )
            )
        yield address
    finally:
        for p in reversed(procs):  # the workers first, then the scheduler
            p.terminate()
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
        log.close()


def _sweep(args: list[str], timeout: float) -> dict[str, object]:
    proc = subprocess.run(
        [
            sys.executable,
            "-c",
            "import sys; from encircle.cli import main; sys.exit(main())",
            "sweep",
            *args,
            "--json",
            "--no-plots",
        ],
        env=_env(),
        capture_output=True,
        timeout=timeout,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr.decode()
    doc: dict[str, object] = json.loads(proc.stdout)
    return doc


@pytest.mark.network
@pytest.mark.slow
@pytest.mark.timeout(150)
def test_scheduler_and_two_workers_give_the_local_table(cluster: str, tmp_path: Path) -> None:
    spec = tmp_path / "spec.toml"
    spec.write_text(SPEC, encoding="utf-8")
    remote = _sweep(
        [str(spec), "--scheduler", cluster, "--workers", "2", "--out", str(tmp_path / "remote")], 90
    )
    local = _sweep([str(spec), "--local", "--out", str(tmp_path / "local")], 60)
    assert remote["runs"] == local["runs"] == 8
    assert remote["failed"] == 0
    assert "2 workers" in str(remote["engine"])
    assert {"runs", "failed", "table", "csv"} <= set(remote)
    a = pq.read_table(str(remote["table"])).to_pylist()
    b = pq.read_table(str(local["table"])).to_pylist()
    strip = [{k: v for k, v in r.items() if k not in RUN_INFO_COLUMNS} for r in a]
    assert strip == [{k: v for k, v in r.items() if k not in RUN_INFO_COLUMNS} for r in b]
    assert {r["worker"] for r in a} <= {"w0", "w1"}

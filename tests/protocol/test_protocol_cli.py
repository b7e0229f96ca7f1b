"""End-to-end tests of ``encircle allocate`` and ``encircle reproduce allocation``."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from encircle.cli import main

KEYS = {
    "protocol",
    "drones",
    "runs",
    "success_rate",
    "broadcasts_per_drone",
    "bytes_per_drone",
    "time_to_consensus_s",
}


def test_allocate_json(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["allocate", "--drones", "8", "--runs", "3", "--loss", "0.2", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert set(doc) >= KEYS
    assert doc["protocol"] == "gossip-rank" and doc["drones"] == 8 and doc["runs"] == 3
    assert doc["success_rate"] == 1.0
    assert set(doc["broadcasts_per_drone"]) == {"mean", "p50", "p95", "max"}
    assert doc["broadcasts_per_drone"]["mean"] >= 1.0  # every claim is sent at least once
    assert set(doc["time_to_consensus_s"]) == {"mean", "p95"}
    assert doc["bytes_per_drone"]["mean"] > 0


def test_allocate_with_faults_and_protocol(capsys: pytest.CaptureFixture[str]) -> None:
    argv = ["allocate", "--protocol", "gossip-rank", "--drones", "7", "--runs", "2"]
    argv += ["--dup", "0.1", "--reorder", "--joins", "1", "--leaves", "1", "--crashes", "1"]
    argv += ["--partition-s", "2", "--seed", "5", "--json"]
    assert main(argv) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["success_rate"] == 1.0 and doc["failures"] == 0


def test_allocate_human_output(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["allocate", "--protocol", "paper-static", "--drones", "5", "--runs", "2"]) == 0
    out = capsys.readouterr().out
    assert "paper-static" in out and "success 100.0 %" in out


def test_failures_are_counted(capsys: pytest.CaptureFixture[str]) -> None:
    # paper-dynamic cannot detect a silent crash: every run fails, none is dropped
    argv = ["allocate", "--protocol", "paper-dynamic", "--drones", "4", "--runs", "2"]
    assert main([*argv, "--crashes", "1", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["runs"] == 2 and doc["failures"] == 2 and doc["success_rate"] == 0.0


def test_protocol_options_reach_the_agents(capsys: pytest.CaptureFixture[str]) -> None:
    """``--protocol-option`` as on ``encircle agent``: the claims spread over a 4 s boot
    window instead of the default's, and the options are in the document."""
    assert main(["allocate", "--drones", "10", "--json"]) == 0
    plain = json.loads(capsys.readouterr().out)
    argv = ["allocate", "--drones", "10", "--json", "--protocol-option", "boot_window_s=4"]
    assert main(argv) == 0
    slow = json.loads(capsys.readouterr().out)
    assert slow["scenario"]["agent_options"] == [["boot_window_s", 4.0]]
    assert plain["scenario"]["agent_options"] == []
    assert slow["time_to_consensus_s"]["mean"] > 2 * plain["time_to_consensus_s"]["mean"]


def test_list(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["allocate", "--list", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    names = {p["name"] for p in doc["protocols"]}
    assert {"paper-static", "paper-dynamic", "gossip-rank"} <= names
    assert [p["name"] for p in doc["protocols"] if p["default"]] == [doc["default"]]
    assert main(["allocate", "--list"]) == 0
    assert "* gossip-rank" in capsys.readouterr().out


@pytest.mark.parametrize(
    "argv",
    [
        ["allocate", "--drones", "0"],
        ["allocate", "--drones", "5", "--loss", "-0.1"],
        ["allocate", "--drones", "5", "--loss", "1.5"],
        ["allocate", "--drones", "5", "--protocol", "nope"],
        ["allocate", "--drones", "5", "--runs", "0"],
        ["allocate", "--drones", "2", "--leaves", "2"],
        ["allocate"],
        ["allocate", "--drones", "5", "--protocol-option", "nope=1"],
        ["allocate", "--drones", "5", "--protocol-option", "beat_s=0.001"],
        ["allocate", "--drones", "5", "--protocol-option", "beat_s"],
        ["allocate", "--drones", "5", "--protocol", "paper-static", "--protocol-option", "x=1"],
    ],
)
def test_bad_input_exits_2_with_one_line(
    argv: list[str], capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("encircle: error: ") and err.count("\n") == 1


def test_reproduce_quick(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "rep"
    assert (
        main(["reproduce", "allocation", "--quick", "--runs", "2", "--out", str(out), "--json"])
        == 0
    )
    doc = json.loads(capsys.readouterr().out)
    for name in doc["files"]:
        assert (out / name).stat().st_size > 1000
    saved = json.loads((out / "allocation.json").read_text())
    assert set(saved["figures"]) == {"figure_3", "figure_4", "figure_5", "figure_6"}
    f3 = saved["figures"]["figure_3"]
    assert set(f3) == {"paper-static", "gossip-rank", "paper-dynamic"}
    assert f3["gossip-rank"]["10"]["mean"] == pytest.approx(1.0)
    assert saved["figures"]["figure_4"]["paper-static"]["0.5"]["10"]["success_rate"] == 1.0


def test_subprocess_bad_protocol() -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "encircle", "allocate", "--drones", "3", "--protocol", "zzz"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 2
    assert proc.stderr.count("\n") == 1 and "zzz" in proc.stderr and "Traceback" not in proc.stderr


def test_full_reproduction_plan() -> None:
    from encircle.reproduce.allocation import _tasks

    tasks = _tasks(100, quick=False)
    keys = {k for k, _, _ in tasks}
    assert all(sum(1 for k, _, _ in tasks if k == key) == 100 for key in keys)
    fig3 = {sc.drones for k, sc, _ in tasks if k.startswith("fig3|")}
    assert min(fig3) == 2 and max(fig3) >= 100
    losses = {sc.loss for k, sc, _ in tasks if k.startswith("fig4|")}
    assert losses == {0.1, 0.2, 0.3, 0.4, 0.5}
    changes = {sc.joins + sc.leaves for k, sc, _ in tasks if k.startswith("fig5|")}
    assert changes == {0, 5, 10}
    assert len({seed for _, _, seed in tasks}) == len(tasks)  # one seed per run

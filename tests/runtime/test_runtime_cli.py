"""The runtime commands in-process: keygen, vehicle-sim, agent argument errors."""

from __future__ import annotations

import json
import os
import stat
from pathlib import Path

import pytest

from encircle.cli import main
from encircle.geo import Reference
from encircle.mission import Mission, save_mission
from encircle.runtime.security import read_key_file
from encircle.shapes import Pose, builtin


def test_keygen(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    key = tmp_path / "k" / "fleet.key"
    assert main(["keygen", "-o", str(key), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["bits"] == 256
    assert stat.S_IMODE(os.stat(key).st_mode) == 0o600
    first = read_key_file(key)
    assert main(["keygen", "-o", str(key)]) == 2  # no silent overwrite
    assert "exists" in capsys.readouterr().err
    assert main(["keygen", "-o", str(key), "--force"]) == 0
    assert read_key_file(key) != first
    assert [p.name for p in key.parent.iterdir()] == ["fleet.key"]  # no temp files left


@pytest.mark.network
def test_vehicle_sim_runs_and_reports(tmp_path: Path) -> None:
    status = tmp_path / "sim.json"
    code = main(
        [
            "vehicle-sim",
            "--autopilot",
            "px4",
            "--target",
            "127.0.0.1:9",
            "--duration-s",
            "0.3",
            "--status-file",
            str(status),
            "--home",
            "47.0,8.0,400",
        ]
    )
    assert code == 0
    doc = json.loads(status.read_text())
    assert doc["autopilot"] == "px4" and not doc["armed"] and not doc["in_air"]
    assert abs(doc["true_lat_deg"] - 47.0) < 1e-6 and abs(doc["true_alt_m"] - 400.0) < 1e-3


def test_vehicle_sim_bad_home(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["vehicle-sim", "--home", "95,8,400", "--duration-s", "0.1"]) == 2
    assert main(["vehicle-sim", "--target", "nohostport", "--duration-s", "0.1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and all(line.startswith("encircle: error: ") for line in err)


def test_agent_argument_errors(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    mission = tmp_path / "m.toml"
    save_mission(
        Mission(Reference(47.0, 8.0, 500.0), builtin("circle", pose=Pose(scale=5.0))), mission
    )
    key = tmp_path / "fleet.key"
    assert main(["keygen", "-o", str(key)]) == 0
    capsys.readouterr()
    base = ["agent", "--mission", str(mission), "--mavlink", "udpin:127.0.0.1:0"]
    bad_mission = tmp_path / "bad.toml"
    bad_mission.write_text("format = 'nope'\n")
    cases = [
        ["agent", "--mission", str(bad_mission), "--mavlink", "udpin:x:1", "--key-file", str(key)],
        [*base, "--key-file", str(tmp_path / "missing.key")],
        [*base, "--key-file", str(key), "--group", "10.0.0.1:5000"],
        [*base, "--key-file", str(key), "--control-hz", "5"],
        [*base, "--key-file", str(key), "--state-hz", "2"],
        [*base, "--key-file", str(key), "--swap-pct", "20", "--reserve-pct", "25"],
        [*base, "--key-file", str(key), "--relief", "--protocol", "paper-dynamic"],
    ]
    for args in cases:
        assert main(args) == 2, args
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == len(cases)
    assert all(line.startswith("encircle: error: ") for line in err)
    assert "bad.toml" in err[0] and "missing.key" in err[1] and "multicast" in err[2]
    assert "--swap-pct" in err[5] and "not above --reserve-pct" in err[5]
    assert "--relief" in err[6] and "gossip-rank" in err[6]
    os.chmod(key, 0o644)
    assert main([*base, "--key-file", str(key)]) == 2
    assert "chmod 600" in capsys.readouterr().err


def test_keygen_from_passphrase(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import hashlib
    import io

    key = tmp_path / "mavlink.key"
    monkeypatch.setattr("sys.stdin", io.StringIO("correct horse\n"))
    assert main(["keygen", "-o", str(key), "--passphrase-stdin"]) == 0
    assert read_key_file(key) == hashlib.sha256(b"correct horse").digest()
    monkeypatch.setattr("sys.stdin", io.StringIO(""))
    assert main(["keygen", "-o", str(key), "--force", "--passphrase-stdin"]) == 2

"""``encircle station`` from the command line, the fleet view, and replays of simulate."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from encircle.cli import main
from encircle.geo import Reference, ned_to_geodetic
from encircle.mission import Mission, save_mission
from encircle.protocol.messages import (
    Failsafe,
    FlightPhase,
    LeaveMessage,
    PoseMessage,
    StateMessage,
    encode,
)
from encircle.runtime.fleet import free_udp_port
from encircle.runtime.security import write_key_file
from encircle.shapes import Pose, builtin
from encircle.station.replay import ReplayError, load_replay
from encircle.station.view import FleetView

REF = Reference(47.3977, 8.5456, 500.0)


def _mission() -> Mission:
    return Mission(REF, builtin("circle", harmonics=8, pose=Pose(scale=8.0)), {"kind": "builtin"})


@pytest.fixture()
def files(tmp_path: Path) -> tuple[Path, Path]:
    m = tmp_path / "m.toml"
    save_mission(_mission(), m)
    k = tmp_path / "k.key"
    write_key_file(k)
    return m, k


@pytest.mark.parametrize(
    ("args", "words"),
    [
        ([], "needs --mission and --key-file"),
        (["--http", "nowhere"], "--http must be HOST:PORT"),
        (["--http", "127.0.0.1:99999"], "not in 0..65535"),
        (["--group", "10.0.0.1:5"], "not an IPv4 multicast address"),
        (["--duration-s", "-1"], "--duration-s"),
        (["--tile-url", "javascript:alert(1)"], "--tile-url"),
    ],
)
def test_bad_input_exits_2_with_one_line(
    args: list[str], words: str, files: tuple[Path, Path], capsys: pytest.CaptureFixture[str]
) -> None:
    m, k = files
    base = [] if not args else ["--mission", str(m), "--key-file", str(k)]
    assert main(["station", *base, *args]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and words in err[0], err


def test_missing_replay_dir(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["station", "--replay", str(tmp_path)]) == 2
    assert "no trajectory.csv" in capsys.readouterr().err


@pytest.mark.network
def test_json_line_with_url_and_token(files: tuple[Path, Path], tmp_path: Path) -> None:
    m, k = files
    proc = subprocess.run(
        [sys.executable, "-m", "encircle", "station", "--mission", str(m), "--key-file",
         str(k), "--group", f"239.255.42.99:{free_udp_port()}", "--interface", "127.0.0.1",
         "--ttl", "0", "--http", "127.0.0.1:0", "--json", "--duration-s", "1",
         "--record", str(tmp_path / "rec")],
        capture_output=True, text=True, timeout=60, check=False,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.strip().splitlines()
    assert len(lines) == 1
    doc = json.loads(lines[0])
    assert set(doc) == {"url", "token"} and len(doc["token"]) >= 32
    assert doc["url"].startswith("http://127.0.0.1:") and doc["url"].endswith(doc["token"])
    # the (empty) recording is written and replayable
    assert (tmp_path / "rec" / "missions.json").is_file()
    with pytest.raises(ReplayError, match="no samples"):
        load_replay(tmp_path / "rec")


def test_replay_of_a_simulate_output(tmp_path: Path) -> None:
    scenario = tmp_path / "s.toml"
    scenario.write_text(
        '[shape]\nkind = "circle"\nharmonics = 8\nscale_m = 10.0\n'
        "[fleet]\ndrones = 3\nspacing_m = 3.0\nground_below_m = 5.0\n"
        "[run]\nduration_s = 12.0\nseed = 1\n"
        "[[events]]\nt_s = 6.0\npose = {rotation_deg = 90.0, scale_m = 12.0}\n"
    )
    out = tmp_path / "out"
    assert main(["simulate", str(scenario), "--out", str(out)]) == 0
    replay = load_replay(out)
    assert replay.duration_s == pytest.approx(12.0, abs=0.2)
    start, end = replay.snapshot(0.0), replay.snapshot(1e9)
    assert start["mode"] == "replay" and len(start["drones"]) == 3
    assert end["replay"]["t_s"] == replay.duration_s
    assert end["pose"]["scale_m"] == 12.0 and start["pose"]["scale_m"] == 10.0
    moved = [
        math.dist((a["lat"], a["lon"]), (b["lat"], b["lon"])) * 111_000
        for a, b in zip(start["drones"], end["drones"], strict=True)
    ]
    assert min(moved) > 1.0
    assert len(end["drones"][0]["trail"]) > 3


def test_view_positions_epochs_and_alarms() -> None:
    view = FleetView(_mission())
    a, b = b"A" * 8, b"B" * 8
    state = StateMessage((8.0, 0.0, 0.0), (0.0, 2.0, 0.0), 0, 2, 0, FlightPhase.FORMING)
    view.receive(a, encode(state), 0.0, 1_700_000_000.0)
    off = StateMessage((0.0, -6.0, 0.0), (0.0, 0.0, 0.0), 1, 2, 0, FlightPhase.HOLDING,
                       Failsafe.ALL_NEIGHBOURS_LOST, 40, math.radians(270.0))  # fmt: skip
    view.receive(b, encode(off), 0.0, 1_700_000_000.0)
    s = view.snapshot(0.5, 1_700_000_000.5, {"rejected": 0})
    by_slot = {d["slot"]: d for d in s["drones"]}
    lat, _, _ = ned_to_geodetic(np.array([8.0, 0.0, 0.0]), REF)
    assert by_slot[0]["lat"] == pytest.approx(float(lat)) and by_slot[0]["error_m"] < 1e-6
    assert by_slot[0]["course_deg"] == pytest.approx(90.0) and by_slot[0]["yaw_deg"] is None
    assert by_slot[0]["phase"] == "forming" and by_slot[1]["yaw_deg"] == pytest.approx(270.0)
    # slot 1 is at bearing 270 deg, 6 m from C: its target is at 180 deg, 8 m
    assert by_slot[1]["error_m"] == pytest.approx(math.hypot(8.0, 6.0), rel=1e-6)
    assert by_slot[1]["health"] == "failsafe" and by_slot[1]["battery_pct"] == 40
    assert s["fleet"]["size"] == 2 and s["drones"][0]["last_heard"].endswith("Z")
    assert [x["kind"] for x in s["alarms"]] == ["failsafe"]

    # a drone re-broadcasting a pose of a higher epoch: the view learns it and uses that
    # epoch's reference for the drone's positions
    moved = REF.offset(30.0, 0.0)
    pose = PoseMessage(4, 8.0, 0.0, (1.0, 0.0, 0.0), 0.0, moved.lat_deg, moved.lon_deg, 500.0)
    view.receive(a, encode(pose), 1.0, 1_700_000_001.0)
    view.receive(a, encode(state), 1.0, 1_700_000_001.0)
    s = view.snapshot(1.1, 1_700_000_001.1, {"rejected": 3})
    d0 = next(d for d in s["drones"] if d["slot"] == 0)
    assert s["epoch"] == 4 and d0["epoch"] == 4 and view.max_epoch_seen() == 4
    # 8 m north of the new C (the station's C follows the epoch), 38 m north of the old one
    assert d0["ned_m"][0] == pytest.approx(8.0, abs=1e-3)
    assert d0["lat"] == pytest.approx(REF.offset(38.0, 0.0).lat_deg, abs=1e-8)
    assert s["fleet"]["adopted"] == 1
    # a drone core fills the epoch and keeps the frame of epoch 0: 38 m north of the old C
    core = StateMessage((38.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0, 2, 4, FlightPhase.FORMING)
    view.receive(b"D" * 8, encode(core), 1.0, 1_700_000_001.0)
    d = next(d for d in view.snapshot(1.1, 1_700_000_001.1, {})["drones"] if d["id"] == "44" * 8)
    assert d["lat"] == pytest.approx(REF.offset(38.0, 0.0).lat_deg, abs=1e-8)
    assert d["epoch"] == 4 and d["error_m"] < 1e-3  # on its slot-0 target of epoch 4
    del view.drones[b"D" * 8]

    # LEAVE, silence, rising rejections
    view.receive(b, encode(LeaveMessage(1, 0, 9)), 2.0, 1_700_000_002.0)
    s = view.snapshot(6.0, 1_700_000_006.0, {"rejected": 5})
    kinds = sorted(x["kind"] for x in s["alarms"])
    assert kinds == ["drone_departed", "drone_lost", "rejected_rising"], kinds
    assert s["fleet"]["size"] == 0 and s["fleet"]["rejected"] == 5
    # a whole mission update from another operator: learnt once complete and checked
    from encircle.protocol.commands import mission_chunks

    other = Mission(moved, builtin("pear", harmonics=40, pose=Pose(scale=9.0)), {"name": "p"})
    chunks = mission_chunks(other, epoch=6)
    for c in chunks[:-1]:
        view.receive(b"C" * 8, encode(c), 6.5, 1_700_000_006.5)
    assert view.epoch == 4
    view.receive(b"C" * 8, encode(chunks[-1]), 6.5, 1_700_000_006.5)
    assert view.epoch == 6 and view.mission.source == {"name": "p"}
    assert b"C" * 8 not in view.drones  # an operator, not a drone
    # another operator's command: the station's next epoch goes above it
    from encircle.protocol.messages import CommandKind, CommandMessage

    view.receive(b"C" * 8, encode(CommandMessage(11, CommandKind.HOLD, 1.0)), 7.0, 1.0)
    assert view.max_epoch_seen() == 11 and b"C" * 8 not in view.drones
    # garbage payloads are counted, not fatal
    view.receive(a, b"\x00\x01", 7.0, 1_700_000_007.0)
    assert view.decode_errors == 1

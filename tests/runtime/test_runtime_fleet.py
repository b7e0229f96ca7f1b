"""End-to-end fleets: real processes, signed multicast on loopback, simulated copters.

Every run is bounded (observe() has a deadline, Fleet.stop() terminates then kills every
process group), and uses its own multicast port so parallel test workers do not meet.
"""

from __future__ import annotations

import json
import os
import random
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from encircle.cli import main
from encircle.geo import Reference
from encircle.mission import Mission, save_mission
from encircle.runtime.fleet import Fleet, FleetConfig, free_udp_port
from encircle.runtime.inject import attack_datagrams
from encircle.shapes import Pose, builtin

pytestmark = [pytest.mark.network, pytest.mark.slow]

KEYS = {"drones", "reached", "formation_error_m", "min_separation_m", "datagrams"}


@pytest.fixture()
def mission_path(tmp_path: Path) -> str:
    path = tmp_path / "mission.toml"
    shape = builtin("circle", pose=Pose(scale=7.0))
    save_mission(Mission(Reference(47.3977, 8.5456, 500.0), shape, {"kind": "builtin"}), path)
    return str(path)


def _no_children_left(fleet: Fleet) -> None:
    for d in fleet.drones:
        for p in (d.sim, d.agent):
            assert p is None or p.poll() is not None


def test_fleet_faults_kill9_and_late_join(mission_path: str, tmp_path: Path) -> None:
    cfg = FleetConfig(
        mission_path=mission_path,
        drones=4,
        port=free_udp_port(),
        workdir=str(tmp_path / "w"),
        flight_height_m=6.0,
    )
    fleet = Fleet(cfg)
    try:
        fleet.start()
        fleet.observe(60.0, until_formed=True)
        fleet.observe(3.0)  # formed per the broadcasts; settle before measuring truth
        assert fleet.formation_time_s is not None, "the 4 drones never formed"
        before = fleet.result()
        assert before["drones"] == 4 and before["allocation_ok"] and before["reached"] == 4

        # hostile datagrams during the run: every one rejected, the formation unaffected
        attacks = attack_datagrams(list(fleet.captured), random.Random(1), per_kind=10)
        sent = sum(fleet.inject(batch) for batch in attacks.values())
        fleet.observe(3.0)
        after = fleet.result()
        expected = 4 * sent - len(attacks["replayed"])  # own replays are echoes, not rejects
        assert after["datagrams"]["rejected"] - before["datagrams"]["rejected"] == expected
        assert after["reached"] == 4 and after["allocation_ok"]
        assert after["formation_error_m"]["rms"] < 1.0

        # kill -9 of one agent (a silent failure): the other three re-space
        fleet.kill_agent(0)
        fleet.formation_time_s = None
        fleet.observe(45.0, until_formed=True)
        fleet.observe(3.0)
        three = fleet.result()
        assert three["drones"] == 3 and three["allocation_ok"], three
        assert three["reached"] == 3 and three["formation_error_m"]["rms"] < 1.0

        # a drone started late joins: four again
        fleet.add_drone()
        fleet.formation_time_s = None
        fleet.observe(60.0, until_formed=True)
        fleet.observe(3.0)  # formed per the broadcasts; settle before measuring truth
        four = fleet.result()
        assert four["drones"] == 4 and four["allocation_ok"], four
        assert four["reached"] == 4 and four["formation_error_m"]["rms"] < 1.0
    finally:
        fleet.stop()
    _no_children_left(fleet)
    fleet.cleanup()


def test_fleet_cli_json(mission_path: str, capsys: pytest.CaptureFixture[str]) -> None:
    code = main(
        [
            "fleet",
            "--mission",
            mission_path,
            "--drones",
            "3",
            "--duration-s",
            "60",
            "--until-formed",
            "--group",
            f"239.255.42.99:{free_udp_port()}",
            "--json",
            "--flight-height-m",
            "6",
            "--autopilot",
            "px4",  # the agent's PX4 path (the fault test flies ArduPilot copters)
        ]
    )
    out = capsys.readouterr().out
    assert code == 0
    doc = json.loads(out)
    assert set(doc) >= KEYS
    assert doc["drones"] == 3 and doc["reached"] == 3
    assert doc["formation_error_m"]["rms"] < 1.0 and doc["min_separation_m"] > 1.0
    assert doc["datagrams"]["sent"] > 0 and doc["datagrams"]["rejected"] == 0


def test_fleet_cli_bad_input(mission_path: str, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["fleet", "--mission", mission_path, "--drones", "0"]) == 2
    assert main(["fleet", "--mission", mission_path, "--drones", "2", "--group", "10.1.1.1:5"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and all(e.startswith("encircle: error: ") for e in err)


@pytest.mark.skipif(
    not hasattr(os, "geteuid") or os.geteuid() != 0 or shutil.which("unshare") is None,
    reason="needs root and unshare to create a network namespace",
)
def test_fleet_in_own_network_namespace(mission_path: str) -> None:
    """The whole fleet inside a fresh network namespace (its own loopback)."""
    script = (
        "ip link set lo up && "
        f"{sys.executable} -m encircle fleet --mission {mission_path} --drones 3 "
        "--duration-s 60 --until-formed --flight-height-m 6 --json"
    )
    proc = subprocess.run(
        ["unshare", "--net", "sh", "-c", script],
        capture_output=True,
        text=True,
        timeout=150,
        check=False,
    )
    if (
        proc.returncode != 0
        and "unshare" in proc.stderr
        and "Operation not permitted" in proc.stderr
    ):
        pytest.skip("network namespaces not permitted here")
    assert proc.returncode == 0, proc.stderr[-2000:]
    doc = json.loads(proc.stdout)
    assert doc["drones"] == 3 and doc["reached"] == 3
    assert doc["formation_error_m"]["rms"] < 1.0

"""One scenario file, two hosts: ``encircle fleet --scenario`` on real processes.

Every run is bounded: the scenario's duration, then :meth:`Fleet.stop` (SIGTERM, then
SIGKILL of every process group); each test uses its own multicast port.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from encircle.cli import main
from encircle.cli.flight import SUMMARY_KEYS
from encircle.runtime.fleet import free_udp_port
from encircle.runtime.fleet_scenario import run_scenario
from encircle.sim.scenario import load_scenario
from encircle.sim.world import World

pytestmark = [pytest.mark.network, pytest.mark.slow]

EXAMPLES = Path(__file__).resolve().parents[2] / "examples" / "scenarios"


def _verdict(summary: dict[str, object]) -> dict[str, object]:
    """The acceptance verdict of the issue, from a summary of either host."""
    rms = summary["formation_error_m"]["rms"]  # type: ignore[index]
    return {
        "no_collision": summary["collisions"] == 0,
        "separated": float(summary["min_separation_m"]) >= 1.5,  # type: ignore[arg-type]
        "formed": rms < 0.5,
        "distinct": summary["slots_distinct"] is True,
    }


@pytest.mark.timeout(120)
def test_fleet_scenario_cli_json(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = EXAMPLES / "fleet-small.toml"
    work = tmp_path / "w"
    code = main(
        [
            "fleet",
            "--scenario",
            str(path),
            "--json",
            "--workdir",
            str(work),
            "--group",
            f"239.255.42.99:{free_udp_port()}",
        ]
    )
    out = capsys.readouterr().out
    assert code == 0, out
    doc = json.loads(out)
    assert list(doc) == list(SUMMARY_KEYS)  # the keys and order of `simulate --json`
    assert doc["drones_final"] == 3 and doc["slots_distinct"] is True
    assert doc["collisions"] == 0 and doc["time_to_formation_s"] is not None
    # the last 10 s are on the widened circle around the moved C (targets of epoch 1)
    assert doc["formation_error_m"]["rms"] < 0.5, doc
    assert doc["spacing_error_deg"]["max"] < 5.0, doc
    assert doc["messages"] > 0
    assert (work / "mission.toml").is_file() and (work / "samples.csv").is_file()
    for i in range(3):  # one copter and one agent per drone, each with its log
        assert (work / f"sim-{i}.log").exists() and (work / f"agent-{i}.jsonl").exists()


@pytest.mark.timeout(170)
def test_rotation_leave_crash_join_on_real_processes(tmp_path: Path) -> None:
    """The issue's real-process scenario, scaled: 6 drones, 90 s, 180° rotation at 30 s,
    an announced leave, a silent crash (agent and copter SIGKILLed) and a join."""
    scenario = load_scenario(EXAMPLES / "fleet-rotation-6.toml")
    run = run_scenario(scenario, workdir=str(tmp_path / "w"), port=free_udp_port())
    s = run.summary
    assert [what.split()[0] for _, what in run.events] == ["pose", "leave", "crash", "join"]
    assert s["drones_final"] == 5, s
    real = _verdict(s)
    assert all(real.values()), s
    sim = World(scenario, record=False).run().summary
    assert _verdict(sim) == real, sim
    assert sim["drones_final"] == s["drones_final"]


@pytest.mark.timeout(200)
def test_battery_swap_on_real_processes(tmp_path: Path) -> None:
    """Small packs: drone 0 reaches its reserve, leaves and lands; the spare takes its
    slot and the formation re-forms (the same file in the simulator: the same swap)."""
    scenario = load_scenario(EXAMPLES / "fleet-battery-swap.toml")
    run = run_scenario(scenario, workdir=str(tmp_path / "w"), port=free_udp_port())
    s = run.summary
    assert s["swaps"] == 1 and s["drones_final"] == 3, (s, run.events)
    assert any("spare" in what for _, what in run.events)
    assert all(_verdict(s).values()), s
    sim = World(scenario, record=False).run().summary
    assert sim["swaps"] == 1 and sim["drones_final"] == 3 and all(_verdict(sim).values())


def _events(path: Path) -> list[str]:
    return [json.loads(line)["event"] for line in path.read_text().splitlines() if line.strip()]


@pytest.mark.timeout(150)
def test_battery_hand_over_on_real_processes(tmp_path: Path) -> None:
    """Small packs and a swap charge: drone 0 reaches 45 %, a spare takes off as its
    relief (``--relief``), waits 7 m above drone 0's slot; drone 0 hands over (its LEAVE,
    it returns and lands) and the relief takes the slot: no other drone changes slot."""
    scenario = load_scenario(EXAMPLES / "fleet-battery-handover.toml")
    work = tmp_path / "w"
    run = run_scenario(scenario, workdir=str(work), port=free_udp_port())
    s = run.summary
    what = [w for _, w in run.events]
    assert s["swaps"] == 1 and s["extra"]["hand_overs"] == 1, (s, what)
    assert any(w.startswith("spare 3 takes off as a relief (0 at") for w in what), what
    assert "drone 0 leaves (relieved)" in what and any(w.startswith("relief 3 in") for w in what)
    tired, relief = _events(work / "agent-0.jsonl"), _events(work / "agent-3.jsonl")
    assert "hand_over" in tired and "leave" in tired and "battery_reserve" not in tired
    assert "relief_target" in relief and "take_over" in relief and "relief_joins" not in relief
    # every drone held one slot in the views of the full fleet: the relief drone 0's
    slots: dict[int, set[int]] = {}
    for smp in run.samples:
        for d, slot, size in zip(smp.drones, smp.slots, smp.sizes, strict=True):
            if size == 3 and slot >= 0:
                slots.setdefault(int(d), set()).add(int(slot))
    assert all(len(v) == 1 for v in slots.values()), slots
    assert slots[3] == slots[0] and {1, 2, 3} <= set(slots), slots
    assert s["drones_final"] == 3 and all(_verdict(s).values()), s
    sim = World(scenario, record=False)
    summary = sim.run().summary
    assert sim.hand_overs == 1 and summary["swaps"] == 1 and all(_verdict(summary).values())

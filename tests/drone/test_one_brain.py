"""One drone brain: the simulator's drone and the runtime's drone are the same code.

* differential: the inputs the simulator's formation step saw for one drone, fed to a
  runtime agent (its real datagram path, its core's N = 1 formation step, a recording
  vehicle), give the same setpoint to 1e-9 - with lossless state, and with the state on
  the lossy medium (the default), where the agent is fed the states the simulated drone
  had heard at the times it heard them and avoidance acts on them dead-reckoned;
* replay: a simulator run's inputs to one drone core (datagrams, timers, vehicle events),
  fed to a fresh core with the same seed, reproduce its decisions and its bytes;
* the law is composed in one place (``formation_step``) and slot targets in one place
  (``slot_targets``): a source scan shows no other caller composes them.
"""

from __future__ import annotations

import re
import tomllib
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from encircle.control import PIDState, PositionLoopState
from encircle.control.smoothing import HoltState
from encircle.drone import Broadcast, DroneCore, Phase
from encircle.drone.core import ReliefStatus
from encircle.protocol import StateMessage, encode
from encircle.runtime.agent import AgentConfig, DroneProcess
from encircle.runtime.security import Opened
from encircle.runtime.transport import MulticastConfig
from encircle.sim.replay import replay_tap
from encircle.sim.scenario import parse_scenario
from encircle.sim.world import World
from encircle.vehicle.base import VehicleState
from encircle.vehicle.mavlink import MavlinkConfig

SRC = Path(__file__).resolve().parents[2] / "src" / "encircle"
EXAMPLES = Path(__file__).resolve().parents[2] / "examples" / "scenarios"


def _doc(**over: Any) -> dict[str, Any]:
    d: dict[str, Any] = {
        "shape": {"kind": "pear", "harmonics": 12, "scale_m": 14.0},
        "fleet": {"drones": 7, "takeoff": "grid", "spacing_m": 3.0, "ground_below_m": 10.0},
        "network": {"loss": 0.1},
        "run": {"duration_s": 30.0, "dt_s": 0.02, "seed": 5},
    }
    d.update(over)
    return d


class RecordingVehicle:
    """Stands in for the MAVLink backend: records the setpoints the agent sends."""

    def __init__(self) -> None:
        self.setpoints: list[tuple[np.ndarray, float]] = []
        self.setpoints_sent = 0

    def send_velocity(self, velocity_ned: np.ndarray, yaw_rad: float) -> None:
        self.setpoints.append((np.array(velocity_ned, dtype=float), float(yaw_rad)))
        self.setpoints_sent += 1

    def hold(self) -> None:  # pragma: no cover - not reached in formation
        raise AssertionError("no hold expected")


def _row(loop: PositionLoopState, r: int) -> PositionLoopState:
    def hs(h: HoltState) -> HoltState:
        return HoltState(
            h.level[r : r + 1].copy(), h.trend[r : r + 1].copy(), h.elapsed[r : r + 1].copy()
        )

    pid = PIDState(
        loop.pid.integral[r : r + 1].copy(),
        loop.pid.previous_error[r : r + 1].copy(),
        loop.pid.started,
    )
    return PositionLoopState(hs(loop.distance), hs(loop.bearing), pid)


def _agent_as(
    world: World, rec: dict[str, Any], row: int, tmp_path: Path
) -> tuple[DroneProcess, RecordingVehicle]:
    """A runtime agent in the simulated drone's place at the tapped step: the same
    allocation, own telemetry through the core's vehicle input, the same loop state; no
    neighbours yet."""
    scen = world.scenario
    d = rec["ids"].tolist()[row]
    sim_core = world.cores[d]
    mission = tmp_path / "m.toml"
    from encircle.mission import Mission, save_mission

    save_mission(Mission(scen.reference, scen.shape), mission)
    cfg = AgentConfig(
        mission_path=str(mission),
        mavlink=MavlinkConfig("udpin:127.0.0.1:1"),
        group=MulticastConfig.loopback(port=1),
        key=b"k" * 32,
        min_height_m=None,  # type: ignore[arg-type]
        controller=world.config,
    )
    agent = DroneProcess(cfg)
    vehicle = RecordingVehicle()
    agent.vehicle = vehicle  # type: ignore[assignment]
    agent._flying = True
    core = agent.core
    now = float(rec["time"])
    # the same allocation the simulated drone had
    core.agent = sim_core.agent
    core.phase = Phase.FORMING
    core.home_ned = sim_core.home_ned
    # own telemetry through the core's vehicle input
    p, v = rec["positions"], rec["velocities"]
    core.on_vehicle(
        VehicleState(now, p[row].copy(), v[row].copy(), np.zeros(3), True, True, True), now
    )
    core._fresh = bool(rec["fresh"][row])
    core._loop = _row(rec["loop"], row)
    return agent, vehicle


def _assert_same_setpoint(
    agent: DroneProcess,
    vehicle: RecordingVehicle,
    world: World,
    rec: dict[str, Any],
    row: int,
    now: float,
) -> None:
    """One control step of the agent at ``now`` (s) sends the simulated drone's recorded
    setpoint (velocity and yaw, to 1e-9)."""
    agent._control_step(now, float(rec["dt_s"]))
    assert len(vehicle.setpoints) == 1
    vel, yaw = vehicle.setpoints[0]
    np.testing.assert_allclose(vel, rec["velocity_ned"][row], rtol=0, atol=1e-9)
    assert abs(yaw - float(rec["yaw_rad"][row])) < 1e-9


@pytest.mark.parametrize("row", [0, 3, 6])
def test_simulator_and_agent_give_the_same_setpoint(tmp_path: Path, row: int) -> None:
    scen = parse_scenario(_doc(network={"loss": 0.1, "state": "direct"}), origin="test")
    world = World(scen, tap=[row])
    world.run(until_s=24.0)
    rec = world.last_control
    ids = rec["ids"].tolist()
    assert world.cores[ids[row]].phase is Phase.FORMING  # flying to its slot, neighbours too
    agent, vehicle = _agent_as(world, rec, row, tmp_path)
    now = float(rec["time"])
    p, v = rec["positions"], rec["velocities"]
    # neighbours through the runtime's datagram path (real bytes, one nonce each)
    for j, other in enumerate(ids):
        if j == row:
            continue
        oc = world.cores[other]
        msg = StateMessage(tuple(p[j]), tuple(v[j]), oc.slot, oc.fleet_size)
        agent._on_datagram(Opened(other.to_bytes(8, "big"), encode(msg), now, 1), now)
    _assert_same_setpoint(agent, vehicle, world, rec, row, now)


@pytest.mark.parametrize(
    ("row", "until_s", "capped"), [(2, 4.0, True), (4, 4.5, False), (3, 6.0, True)]
)
def test_simulator_and_agent_avoid_what_was_heard_the_same_way(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, row: int, until_s: float, capped: bool
) -> None:
    """State on the lossy medium (the default): the states the simulated drone had heard,
    fed to a runtime agent *at the times they were heard*, give the same setpoint while
    avoidance acts on them (a heard neighbour within D̄, leaving the 3 m take-off grid):
    both dead-reckon the same stale states the same way.  In two of the cases the
    approach cap cuts the drone's attraction at that control step (``capped``)."""
    import encircle.control.formation as formation

    cut: list[np.ndarray] = []
    real_cap = formation.approach_cap

    def recording_cap(v: np.ndarray, *args: Any, **kw: Any) -> np.ndarray:
        out = real_cap(v, *args, **kw)
        cut[:] = [np.any(np.abs(out - v) > 1e-9, axis=1)]
        return out

    monkeypatch.setattr(formation, "approach_cap", recording_cap)
    scen = parse_scenario(_doc(network={"loss": 0.3}), origin="test")
    assert scen.network.state == "medium"
    world = World(scen, tap=[row])
    world.run(until_s=until_s)
    assert bool(cut[0][row]) is capped  # the last control step's cap (the simulator's)
    rec = world.last_control
    assert world.cores[rec["ids"].tolist()[row]].phase is Phase.FORMING
    pairs = rec["heard_pairs"]
    mine = np.flatnonzero((pairs[:, 0] == row) & np.isfinite(rec["heard_times"]))
    now = float(rec["time"])
    ages = now - rec["heard_times"][mine]
    gap = np.linalg.norm(rec["heard_positions"][mine] - rec["positions"][row], axis=1)
    assert gap.min() < world.config.avoidance.threshold_m  # avoidance acts
    assert ages.max() > 0.05  # some of what it avoids is stale (dead-reckoned)
    agent, vehicle = _agent_as(world, rec, row, tmp_path)
    for k in mine.tolist():
        slot, size = int(rec["heard_slots"][k]), int(rec["heard_sizes"][k])
        msg = StateMessage(
            tuple(rec["heard_raw_positions"][k]),
            tuple(rec["heard_velocities"][k]),
            slot if slot >= 0 else None,
            size if size > 0 else None,
        )
        t = float(rec["heard_times"][k])
        agent._on_datagram(Opened(k.to_bytes(8, "big"), encode(msg), t, 1), t)
    _assert_same_setpoint(agent, vehicle, world, rec, row, now)


def _replay(
    world: World, log: list[tuple[str, float, Any]]
) -> tuple[DroneCore, list[bytes], list[tuple[int | None, int | None]]]:
    """A fresh core fed a tapped drone's inputs (``World.taps``) in order: the core, the
    datagrams it sent and its (slot, fleet size) after each input."""
    out_bytes: list[bytes] = []
    slots: list[tuple[int | None, int | None]] = []
    fresh: DroneCore | None = None
    for _, actions, fresh in replay_tap(world.mission, world.core_config, log):
        out_bytes += [a.payload for a in actions if isinstance(a, Broadcast)]
        slots.append((fresh.slot, fresh.fleet_size))
    assert fresh is not None
    return fresh, out_bytes, slots


def test_replay_reproduces_a_cores_decisions() -> None:
    scen = parse_scenario(
        _doc(
            events=[
                {"t_s": 12.0, "leave": 2, "drones": [2, 4]},
                {"t_s": 16.0, "join": 1},
            ]
        ),
        origin="test",
    )
    tapped = 1
    world = World(scen, tap=[tapped])
    world.run()
    log = world.taps[tapped]
    kinds = {k for k, _, _ in log}
    assert {"boot", "start", "datagram", "tick", "vehicle"} <= kinds
    original = world.cores[tapped]

    fresh, out_bytes, slots = _replay(world, log)
    assert (fresh.slot, fresh.fleet_size) == (original.slot, original.fleet_size)
    assert fresh.phase is original.phase and fresh.epoch == original.epoch
    assert fresh.messages_out == original.messages_out > 0
    assert len(out_bytes) == original.messages_out
    # the allocation changed during the run (leaves, a join) and the replay followed it
    assert len(set(slots)) > 2


def test_replay_of_a_relief_reproduces_its_hand_over() -> None:
    """A spare flown as a relief (battery hand-over): its core's inputs, including the
    host's relief call and the states handed to it, replayed into a fresh core give
    the same take-over, slot and messages."""
    doc = tomllib.loads((EXAMPLES / "fleet-battery-handover.toml").read_text())
    world = World(parse_scenario(doc, origin="test"), tap=[3])  # 3: the spare
    world.run()
    assert world.hand_overs == 1
    log = world.taps[3]
    assert {"relieve", "state"} <= {k for k, _, _ in log}
    original = world.cores[3]
    fresh, out_bytes, _ = _replay(world, log)
    assert original.relief is not None and fresh.relief is not None
    assert fresh.relief.status is original.relief.status is ReliefStatus.TOOK_OVER
    assert (fresh.slot, fresh.fleet_size) == (original.slot, original.fleet_size)
    assert fresh.phase is original.phase
    assert len(out_bytes) == fresh.messages_out == original.messages_out > 0


def _code_files() -> list[Path]:
    # package __init__ files only re-export (their docstrings show usage)
    return [p for p in SRC.rglob("*.py") if p.name != "__init__.py"]


def test_the_law_is_composed_in_one_place() -> None:
    callers = {
        p.relative_to(SRC).as_posix()
        for p in _code_files()
        if re.search(r"\bposition_step\(", p.read_text())
        and "def position_step" not in p.read_text()
    }
    assert callers == {"control/formation.py"}
    repulsion = {
        p.relative_to(SRC).as_posix()
        for p in _code_files()
        if re.search(r"\brepulsion_velocity\(", p.read_text())
        and "def repulsion_velocity" not in p.read_text()
    }
    assert repulsion == {"control/formation.py"}


def test_slot_targets_are_computed_in_one_place() -> None:
    offenders = {
        p.relative_to(SRC).as_posix()
        for p in _code_files()
        if re.search(r"2\.0 \* (math|np)\.pi \* .*slot", p.read_text())
        or re.search(r"points_ned\(slot_bearings\(", p.read_text())
        or re.search(r"TWO_PI \* k", p.read_text())
    }
    assert offenders <= {"shapes/targets.py"}, offenders

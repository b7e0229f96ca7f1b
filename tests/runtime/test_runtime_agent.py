"""One drone agent in-process against a simulated copter: the two failsafes.

The agent runs on this test's asyncio loop, the copter in a thread; timeouts are
shortened so that each scenario takes a few seconds and every wait is bounded.
"""

from __future__ import annotations

import asyncio
import json
import threading
from pathlib import Path

import numpy as np
import pytest
from runtime_rig import KEY, AgentRig

from encircle.protocol import StateMessage, encode
from encircle.runtime.agent import DroneProcess
from encircle.runtime.security import Authenticator
from encircle.runtime.transport import MulticastConfig, MulticastTransport
from encircle.vehicle.mavsim import SimCopter

pytestmark = [pytest.mark.network, pytest.mark.slow]


def _setup(
    agent_rig: AgentRig, tmp_path: Path, **overrides: float
) -> tuple[DroneProcess, SimCopter, MulticastConfig]:
    """The failsafe scenarios' agent: short link, neighbour and hold timeouts."""
    return agent_rig(
        link_timeout_s=0.8,
        neighbour_timeout_s=0.6,
        isolation_hold_s=1.0,
        link_hold_s=0.8,
        exit_timeout_s=2.0,
        status_path=str(tmp_path / "status.json"),
        seed=3,
        **overrides,
    )


def _events(tmp_path: Path) -> list[str]:
    lines = (tmp_path / "log.jsonl").read_text().splitlines()
    return [json.loads(line)["event"] for line in lines]


def test_all_neighbours_lost_hold_then_land(tmp_path: Path, agent_rig: AgentRig) -> None:
    agent, sim, group = _setup(agent_rig, tmp_path)
    stop = threading.Event()
    thread = threading.Thread(target=sim.run, kwargs={"duration_s": 60.0, "stop": stop.is_set})
    thread.start()

    async def scenario() -> int:
        peer = MulticastTransport(group, Authenticator(KEY), None)
        await peer.start()

        async def talk() -> None:
            # a neighbour that speaks until the drone is airborne (however long its
            # start-up takes on a loaded machine), then 1 s more, then goes silent
            for _k in range(400):
                peer.send(encode(StateMessage((0.0, 20.0, -3.0), (0.0, 0.0, 0.0), None, None)))
                await asyncio.sleep(0.1)
                if agent._flying:
                    break
            for _ in range(10):
                peer.send(encode(StateMessage((0.0, 20.0, -3.0), (0.0, 0.0, 0.0), None, None)))
                await asyncio.sleep(0.1)

        talker = asyncio.create_task(talk())
        code = await asyncio.wait_for(agent.run(), timeout=40.0)
        await talker
        peer.close()
        return code

    try:
        code = asyncio.run(scenario())
    finally:
        stop.set()
        thread.join(timeout=5)
        sim.close()
    assert code == 1  # a failsafe ended the flight: non-zero
    assert agent.stop_reason == "all_neighbours_lost"
    events = _events(tmp_path)
    assert events.index("airborne") < events.index("isolated_hold") < events.index("leave")
    assert "receive" in events  # settled alone: the group was read once per control step
    assert "exit_mode" in events and sim.mode == "LAND"
    status = json.loads((tmp_path / "status.json").read_text())
    assert status["phase"] == "stopped" and status["state_broadcasts"] > 10


def test_autopilot_link_lost_leaves_fleet(tmp_path: Path, agent_rig: AgentRig) -> None:
    agent, sim, _ = _setup(agent_rig, tmp_path)
    stop = threading.Event()
    thread = threading.Thread(target=sim.run, kwargs={"duration_s": 60.0, "stop": stop.is_set})
    thread.start()

    async def scenario() -> int:
        async def cut_link() -> None:
            for _ in range(400):  # until airborne (bounded: 20 s)
                if agent._flying:
                    break
                await asyncio.sleep(0.05)
            await asyncio.sleep(0.5)
            stop.set()  # the autopilot goes silent

        cutter = asyncio.create_task(cut_link())
        code = await asyncio.wait_for(agent.run(), timeout=40.0)
        await cutter
        return code

    try:
        code = asyncio.run(scenario())
    finally:
        stop.set()
        thread.join(timeout=5)
        sim.close()
    assert agent.stop_reason == "autopilot_link_lost"
    assert code == 1  # LAND could not be confirmed: the link is gone
    events = _events(tmp_path)
    assert events.index("autopilot_link_lost") < events.index("leave")
    assert "exit_mode_failed" in events


def test_pose_message_highest_epoch_wins(tmp_path: Path, agent_rig: AgentRig) -> None:
    from encircle.protocol import PoseMessage
    from encircle.runtime.security import Opened

    agent, sim, _ = _setup(agent_rig, tmp_path)
    sim.close()
    core = agent.core
    core.home_ned = np.array([0.0, 0.0, 20.0])  # far below the shape: no height clamp

    def target_x() -> float:
        from encircle.drone import DirectAgent

        core.agent = DirectAgent(0, 4)
        t = core.target_ned(0.0)
        assert t is not None
        return float(t[0])

    assert abs(target_x() - 6.0) < 1e-9

    def pose(epoch: int, scale: float, lat: float = 47.3977) -> bytes:
        msg = PoseMessage(epoch, scale, 0.0, (1.0, 0.0, 0.0), 0.0, lat, 8.5456, 500.0)
        return encode(msg)

    def deliver(payload: bytes) -> None:
        agent._on_datagram(Opened(b"N" * 8, payload, 0.0, 1), 0.0)

    try:
        deliver(pose(2, 12.0))  # the absolute pose: 12 m per signature unit
        assert core.epoch == 2 and abs(target_x() - 12.0) < 1e-9
        deliver(pose(1, 5.0))  # older epoch: ignored
        assert core.epoch == 2 and core.shape.pose.scale == 12.0
        deliver(pose(3, 1.0, lat=95.0))  # invalid reference: ignored and counted
        assert core.epoch == 2 and core.rejected == 1
    finally:
        agent.log.close()


def test_a_climb_cut_short_is_finished_not_held(tmp_path: Path, agent_rig: AgentRig) -> None:
    """The autopilot's take-off returned short of the take-off height the core judges
    the climb by (a GUIDED velocity setpoint ends an ArduPilot take-off where it is): the
    agent climbs on, straight up, instead of hovering there for good."""
    from types import SimpleNamespace

    from encircle.drone.phase import Phase
    from encircle.runtime.agent import CLIMB_FINISH_MS
    from encircle.vehicle.base import VelocitySetpoint

    agent, sim, _ = _setup(agent_rig, tmp_path)
    real = agent.vehicle
    sent: list[object] = []

    class Recorder:
        def state(self) -> SimpleNamespace:
            return SimpleNamespace(attitude_rad=np.array([0.0, 0.0, 0.3]))

        def send(self, command: object) -> None:
            sent.append(command)

        def hold(self) -> None:
            sent.append("hold")

    agent.vehicle = Recorder()  # type: ignore[assignment]
    core = agent.core
    core.home_ned = np.array([0.0, 0.0, 3.0])
    core.phase, core.climbed, agent._flying = Phase.TAKEOFF, False, True
    try:
        # home 3 m below C, take-off height 2 m: the climb's top is at down = 1 m
        for z, expect in ((2.5, -CLIMB_FINISH_MS), (1.7, -0.7), (1.05, -0.05)):
            core.position_ned = np.array([0.0, 0.0, z])
            agent._control_step(0.0, 0.1)
            cmd = sent[-1]
            assert isinstance(cmd, VelocitySetpoint)
            assert cmd.velocity_ned[:2].tolist() == [0.0, 0.0]
            assert cmd.velocity_ned[2] == pytest.approx(expect)
            assert cmd.yaw_rad == pytest.approx(0.3)
    finally:
        real.close()
        sim.close()
        agent.log.close()


def test_a_drone_process_never_loads_numba() -> None:
    """The compiled loops are the simulator's (its state channel and BEAT board): the
    modules a drone process runs (agent, drone core, formation step, MAVLink) and the
    command line load no numba."""
    import subprocess
    import sys

    code = (
        "import sys, encircle.cli, encircle.runtime.agent, encircle.runtime.fleet, "
        "encircle.drone.core, encircle.control.formation, encircle.vehicle.mavlink, "
        "encircle.protocol.gossip_rank; print('numba' in sys.modules)"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=60, check=True
    )
    assert out.stdout.strip() == "False"

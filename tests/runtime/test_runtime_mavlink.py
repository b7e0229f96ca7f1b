"""The MAVLink backend against the simulated MAVLink copter (loopback UDP, bounded)."""

from __future__ import annotations

import asyncio
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager

import numpy as np
import pytest

from encircle.runtime.fleet import free_udp_port
from encircle.vehicle.base import AttitudeSetpoint, Mode, Vehicle, VelocitySetpoint
from encircle.vehicle.mavlink import (
    TYPE_MASK_VELOCITY_YAW,
    Autopilot,
    MavlinkConfig,
    MavlinkVehicle,
    decode_mode,
    px4_custom_mode,
)
from encircle.vehicle.mavsim import SimCopter, SimCopterConfig
from encircle.vehicle.sequences import SequenceError, arm, enter_mode, take_off, wait_state

pytestmark = [pytest.mark.network, pytest.mark.slow]

KEY = bytes(range(32))


@contextmanager
def copter_and_backend(
    autopilot: Autopilot, sim_key: bytes | None = None, backend_key: bytes | None = None
) -> Iterator[tuple[SimCopter, MavlinkVehicle]]:
    port = free_udp_port()
    sim = SimCopter(
        SimCopterConfig(
            autopilot=autopilot,
            target=("127.0.0.1", port),
            gps_fix_delay_s=0.3,
            signing_key=sim_key,
            disarm_delay_s=30.0,
        )
    )
    stop = threading.Event()
    thread = threading.Thread(target=sim.run, kwargs={"duration_s": 60.0, "stop": stop.is_set})
    thread.start()
    vehicle = MavlinkVehicle(
        MavlinkConfig(f"udpin:127.0.0.1:{port}", signing_key=backend_key, link_timeout_s=0.5)
    )
    try:
        vehicle.connect()
        yield sim, vehicle
    finally:
        stop.set()
        thread.join(timeout=5)
        vehicle.close()
        sim.close()


def wait(v: MavlinkVehicle, predicate: Callable[[], bool], timeout_s: float, what: str) -> None:
    asyncio.run(wait_state(v, lambda _s: predicate(), timeout_s, what))


def ready(v: MavlinkVehicle) -> None:
    """Heartbeat, telemetry streams, a position fix (bounded)."""
    wait(v, lambda: v.telemetry.system_id is not None, 5, "the autopilot's HEARTBEAT")
    v.request_streams()
    wait(v, v.position_fix_ok, 10, "a position fix")


def guided_flight(v: MavlinkVehicle, height_m: float) -> None:
    """The runtime's sequences: READY, arm, take off; PX4: OFFBOARD after 1.2 s of setpoints."""

    async def run() -> None:
        await enter_mode(v, Mode.READY)
        await arm(v, timeout_s=15)
        await take_off(v, height_m, timeout_s=20)
        if v.mode_name(Mode.GUIDED) != v.mode_name(Mode.READY):
            for _ in range(24):
                v.hold()
                await asyncio.sleep(0.05)
            await enter_mode(v, Mode.GUIDED)

    asyncio.run(run())


def fly(vehicle: MavlinkVehicle, velocity: np.ndarray, yaw: float, seconds: float) -> None:
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        vehicle.send_velocity(velocity, yaw)
        t_next = time.monotonic() + 0.1
        while time.monotonic() < t_next:
            vehicle.poll()
            time.sleep(0.01)


def _full_flight(sim: SimCopter, v: MavlinkVehicle, expected: Autopilot) -> None:
    ready(v)
    assert v.telemetry.autopilot is expected
    assert v.telemetry.gps_fix_type >= 3 and v.telemetry.home_received
    guided_flight(v, 2.0)
    assert v.telemetry.armed
    assert v.telemetry.mode == ("OFFBOARD" if expected is Autopilot.PX4 else "GUIDED")
    start = sim.position_ned
    fly(v, np.array([1.5, 0.0, 0.0]), 0.6, 2.0)
    moved = sim.position_ned - start
    assert moved[0] > 1.0 and abs(moved[1]) < 0.5  # north, as commanded
    assert abs(float(v.telemetry.attitude_rad[2]) - 0.6) < 0.2  # yaw setpoint followed
    assert sim.setpoints_received >= 15
    assert np.all(np.isfinite(v.telemetry.local_ned)) and v.telemetry.relative_alt_m > 1.0
    asyncio.run(enter_mode(v, Mode.LAND))
    wait(v, lambda: not v.telemetry.armed, 15, "landed and disarmed")
    assert not sim.in_air


def test_ardupilot_guided_flight_unsigned() -> None:
    with copter_and_backend(Autopilot.ARDUPILOT) as (sim, v):
        _full_flight(sim, v, Autopilot.ARDUPILOT)
        assert sim.rejected_messages == 0


def test_vehicle_interface_over_mavlink() -> None:
    """The same Vehicle interface as the simulated model: arm, takeoff, send, state, land."""
    with copter_and_backend(Autopilot.ARDUPILOT) as (sim, v):
        assert isinstance(v, Vehicle)
        ready(v)
        asyncio.run(enter_mode(v, Mode.READY))
        asyncio.run(arm(v, timeout_s=10))
        v.takeoff(1.5)
        wait(v, lambda: v.state().height_m > 1.2, 15, "climb")
        for _ in range(10):
            v.send(VelocitySetpoint(np.array([0.0, 1.0, 0.0]), 0.0))
            time.sleep(0.1)
            v.poll()
        st = v.state()
        assert st.armed and st.in_air and st.fresh_fix
        # relative to home (no reference given): east of it, above it, like the true state
        assert np.allclose(st.position_ned, sim.position_ned, atol=1.0)
        assert st.position_ned[1] > 0.3 and st.position_ned[2] < -1.0
        # the GNSS fix's own height (GPS_RAW_INT) beside the estimate's (the baro's)
        assert abs(st.gnss_down_m - st.position_ned[2]) < 2.0
        with pytest.raises(NotImplementedError):
            v.send(AttitudeSetpoint(0.0, 0.0, 0.0, 9.8))
        v.land()
        wait(v, lambda: not v.telemetry.armed, 15, "landed")


def test_px4_offboard_flight_signed() -> None:
    with copter_and_backend(Autopilot.PX4, sim_key=KEY, backend_key=KEY) as (sim, v):
        _full_flight(sim, v, Autopilot.PX4)
        c = v.signing_counters
        assert c["goodsig"] > 20 and c["badsig"] == 0
        assert sim.rejected_messages == 0


def test_unsigned_commands_rejected_by_signing_copter() -> None:
    with copter_and_backend(Autopilot.ARDUPILOT, sim_key=KEY, backend_key=None) as (sim, v):
        wait(v, lambda: v.telemetry.system_id is not None, 5, "HEARTBEAT")  # signed: readable
        v.arm()  # ...but our unsigned ARM is dropped: no ACK, not armed
        with pytest.raises(SequenceError, match="timed out"):
            wait(v, lambda: v.telemetry.armed or 400 in v.acks, 0.8, "an ACK")
        assert sim.rejected_messages >= 1 and not sim.armed


def test_wrong_key_rejects_everything() -> None:
    with copter_and_backend(Autopilot.ARDUPILOT, sim_key=KEY, backend_key=bytes(32)) as (_, v):
        with pytest.raises(SequenceError, match="HEARTBEAT"):
            wait(v, lambda: v.telemetry.system_id is not None, 1.0, "HEARTBEAT")
        assert v.signing_counters["badsig"] > 0


def test_px4_refuses_offboard_without_setpoint_stream_and_link_loss() -> None:
    with copter_and_backend(Autopilot.PX4) as (sim, v):
        ready(v)
        with pytest.raises(SequenceError, match="refused mode OFFBOARD"):
            asyncio.run(enter_mode(v, Mode.GUIDED))
        assert sim.mode == "POSCTL" and v.link_alive()
    # the copter is gone: the link times out
    time.sleep(0.6)
    v.poll()
    assert not v.link_alive()


def test_type_mask_and_mode_codes() -> None:
    assert TYPE_MASK_VELOCITY_YAW == 2503
    assert decode_mode(Autopilot.PX4, px4_custom_mode(6, 0)) == "OFFBOARD"
    assert decode_mode(Autopilot.PX4, px4_custom_mode(4, 6)) == "AUTO.LAND"
    assert decode_mode(Autopilot.ARDUPILOT, 4) == "GUIDED"
    assert decode_mode(Autopilot.ARDUPILOT, 99).startswith("UNKNOWN")

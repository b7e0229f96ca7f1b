"""The MAVLink backend against the simulated MAVLink copter (loopback UDP, bounded)."""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager

import numpy as np
import pytest

from encircle.runtime.fleet import free_udp_port
from encircle.vehicle.base import AttitudeSetpoint, Vehicle, VelocitySetpoint
from encircle.vehicle.mavlink import (
    TYPE_MASK_VELOCITY_YAW,
    Autopilot,
    MavlinkConfig,
    MavlinkError,
    MavlinkVehicle,
    decode_mode,
    px4_custom_mode,
)
from encircle.vehicle.mavsim import SimCopter, SimCopterConfig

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


def fly(vehicle: MavlinkVehicle, velocity: np.ndarray, yaw: float, seconds: float) -> None:
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        vehicle.send_velocity(velocity, yaw)
        t_next = time.monotonic() + 0.1
        while time.monotonic() < t_next:
            vehicle.poll()
            time.sleep(0.01)


def _full_flight(sim: SimCopter, v: MavlinkVehicle, expected: Autopilot) -> None:
    v.wait_heartbeat(5)
    assert v.telemetry.autopilot is expected
    v.request_streams()
    v.wait_position_fix(10)
    assert v.telemetry.gps_fix_type >= 3 and v.telemetry.home_received
    v.start_guided_flight(2.0, timeout_s=20)
    assert v.telemetry.armed
    assert v.telemetry.mode == ("OFFBOARD" if expected is Autopilot.PX4 else "GUIDED")
    start = sim.position_ned
    fly(v, np.array([1.5, 0.0, 0.0]), 0.6, 2.0)
    moved = sim.position_ned - start
    assert moved[0] > 1.0 and abs(moved[1]) < 0.5  # north, as commanded
    assert abs(float(v.telemetry.attitude_rad[2]) - 0.6) < 0.2  # yaw setpoint followed
    assert sim.setpoints_received >= 15
    assert np.all(np.isfinite(v.telemetry.local_ned)) and v.telemetry.relative_alt_m > 1.0
    v.land(wait=True)
    v.wait_for(lambda: not v.telemetry.armed, 15, "landed and disarmed")
    assert not sim.in_air


def test_ardupilot_guided_flight_unsigned() -> None:
    with copter_and_backend(Autopilot.ARDUPILOT) as (sim, v):
        _full_flight(sim, v, Autopilot.ARDUPILOT)
        assert sim.rejected_messages == 0


def test_vehicle_interface_over_mavlink() -> None:
    """The same Vehicle interface as the simulated model: arm, takeoff, send, state, land."""
    with copter_and_backend(Autopilot.ARDUPILOT) as (sim, v):
        assert isinstance(v, Vehicle)
        v.wait_heartbeat(5)
        v.request_streams()
        v.wait_position_fix(10)
        v.arm()
        v.takeoff(1.5)
        v.wait_for(lambda: v.telemetry.relative_alt_m > 1.2, 15, "climb")
        for _ in range(10):
            v.send(VelocitySetpoint(np.array([0.0, 1.0, 0.0]), 0.0))
            time.sleep(0.1)
            v.poll()
        st = v.state()
        assert st.armed and st.in_air and st.fresh_fix
        # relative to home (no reference given): east of it, above it, like the true state
        assert np.allclose(st.position_ned, sim.position_ned, atol=1.0)
        assert st.position_ned[1] > 0.3 and st.position_ned[2] < -1.0
        with pytest.raises(NotImplementedError):
            v.send(AttitudeSetpoint(0.0, 0.0, 0.0, 9.8))
        v.land()
        v.wait_for(lambda: not v.telemetry.armed, 15, "landed")


def test_px4_offboard_flight_signed() -> None:
    with copter_and_backend(Autopilot.PX4, sim_key=KEY, backend_key=KEY) as (sim, v):
        _full_flight(sim, v, Autopilot.PX4)
        c = v.signing_counters
        assert c["goodsig"] > 20 and c["badsig"] == 0
        assert sim.rejected_messages == 0


def test_unsigned_commands_rejected_by_signing_copter() -> None:
    with copter_and_backend(Autopilot.ARDUPILOT, sim_key=KEY, backend_key=None) as (sim, v):
        v.wait_heartbeat(5)  # its signed telemetry is readable...
        with pytest.raises(MavlinkError, match="COMMAND_ACK"):
            v.command(400, 1, timeout_s=0.6)  # ...but our unsigned ARM is dropped
        assert sim.rejected_messages >= 1 and not sim.armed


def test_wrong_key_rejects_everything() -> None:
    with copter_and_backend(Autopilot.ARDUPILOT, sim_key=KEY, backend_key=bytes(32)) as (_, v):
        with pytest.raises(MavlinkError, match="HEARTBEAT"):
            v.wait_heartbeat(1.0)
        assert v.signing_counters["badsig"] > 0


def test_px4_refuses_offboard_without_setpoint_stream_and_link_loss() -> None:
    with copter_and_backend(Autopilot.PX4) as (sim, v):
        v.wait_heartbeat(5)
        v.request_streams()
        v.wait_position_fix(10)
        with pytest.raises(MavlinkError, match="refused mode OFFBOARD"):
            v.set_mode("OFFBOARD")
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

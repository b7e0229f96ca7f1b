"""The sans-IO simulated autopilot: bytes and a fake clock in, bytes out (no sockets)."""

from __future__ import annotations

import os
from collections.abc import Iterable
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import ardupilotmega as mav2

from encircle.vehicle.autopilot import SimAutopilot, SimCopterConfig, SimCopterError
from encircle.vehicle.mavlink import ARDUCOPTER_MODES
from encircle.vehicle.model import GpsConfig, QuadrotorParams, WindConfig

DT = 0.02


class _Sink:
    def write(self, buf: bytes) -> None:  # the ground station's encoder needs a file
        pass


class Ground:
    """A ground station on the other end: encodes commands, decodes the replies."""

    def __init__(self, ap: SimAutopilot) -> None:
        self.ap = ap
        self.enc = mav2.MAVLink(_Sink(), srcSystem=245, srcComponent=191)
        self.dec = mav2.MAVLink(_Sink())
        self.dec.robust_parsing = True
        self.t = 0.0
        self.seen: list[Any] = []

    def decode(self, packets: Iterable[bytes]) -> list[Any]:
        out: list[Any] = []
        for p in packets:
            out.extend(self.dec.parse_buffer(p) or [])
        self.seen.extend(out)
        return out

    def send(self, msg: Any) -> list[Any]:
        return self.decode(self.ap.receive(msg.pack(self.enc), self.t))

    def command(self, command: int, *params: float) -> int:
        p = [*params, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0][:7]
        replies = self.send(self.enc.command_long_encode(1, 1, command, 0, *p))
        acks = [m for m in replies if m.get_type() == "COMMAND_ACK" and m.command == command]
        assert len(acks) == 1
        return int(acks[0].result)

    def run(self, seconds: float, velocity: tuple[float, float, float] | None = None) -> None:
        end = self.t + seconds
        k = 0
        while self.t < end - 1e-9:
            self.t += DT
            if velocity is not None and k % 5 == 0:  # 10 Hz setpoints
                self.send(
                    self.enc.set_position_target_local_ned_encode(
                        0,
                        1,
                        1,
                        mav2.MAV_FRAME_LOCAL_NED,
                        0b0000_1001_1100_0111,
                        0,
                        0,
                        0,
                        *velocity,
                        0,
                        0,
                        0,
                        0.0,
                        0,
                    )
                )
            self.decode(self.ap.step(self.t))
            k += 1

    def last(self, mtype: str) -> Any:
        return next(m for m in reversed(self.seen) if m.get_type() == mtype)


def _airborne(cfg: SimCopterConfig, params: QuadrotorParams | None = None) -> Ground:
    g = Ground(SimAutopilot(cfg, params=params, now=0.0))
    g.run(1.0)
    assert (
        g.command(mav2.MAV_CMD_DO_SET_MODE, 1, ARDUCOPTER_MODES["GUIDED"])
        == mav2.MAV_RESULT_ACCEPTED
    )
    assert g.command(mav2.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mav2.MAV_RESULT_ACCEPTED
    assert g.command(mav2.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 5.0) == mav2.MAV_RESULT_ACCEPTED
    g.run(6.0)
    assert g.ap.in_air and g.ap.position_ned[2] < -4.0
    return g


def test_battery_reported_drained_and_low_battery_lands() -> None:
    cfg = SimCopterConfig(gps_fix_delay_s=0.5, battery_wh=2.0, battery_failsafe_pct=20.0, seed=1)
    g = _airborne(cfg)
    sys0, bat0 = g.last("SYS_STATUS"), g.last("BATTERY_STATUS")
    # 7 s on (6 s of climb and hover at about 190 W) of a 2 Wh pack: about 17 % used
    assert 78 <= sys0.battery_remaining <= 88 and 16.0 < sys0.voltage_battery / 1000 < 16.8
    assert abs(bat0.battery_remaining - sys0.battery_remaining) <= 1  # sent at 1 Hz and 2 Hz
    assert bat0.charge_state == mav2.MAV_BATTERY_CHARGE_STATE_OK
    cells = [v for v in bat0.voltages if v != 65535]
    assert len(cells) == 4 and abs(sum(cells) - sys0.voltage_battery) < 80  # up to 0.5 s apart
    assert bat0.current_battery > 1000  # > 10 A, in cA
    g.run(10.0, velocity=(2.0, 0.0, 0.0))
    sys1 = g.last("SYS_STATUS")
    assert sys1.battery_remaining < sys0.battery_remaining - 15
    assert sys1.voltage_battery < sys0.voltage_battery
    # asked now (REQUEST_MESSAGE): time left = energy left over the low-passed power
    assert g.command(mav2.MAV_CMD_REQUEST_MESSAGE, 147) == mav2.MAV_RESULT_ACCEPTED
    bat1 = g.last("BATTERY_STATUS")
    b = g.ap.battery
    assert bat1.time_remaining == round(float(b.energy_wh[0]) * 3600.0 / float(b.power_w[0]))
    assert 10 < bat1.time_remaining < 40
    assert bat1.current_battery == round(g.ap.battery_power_w() / g.ap.battery_voltage_v * 100)
    assert g.last("BATTERY_STATUS").energy_consumed > bat0.energy_consumed
    assert g.ap.battery_failsafes == 0 and g.ap.mode == "GUIDED"
    g.run(40.0, velocity=(0.0, 0.0, 0.0))  # the pack reaches 5 %: LAND, touchdown, disarm
    assert g.ap.battery_failsafes == 1 and g.ap.mode == "LAND"
    assert not g.ap.armed and not g.ap.in_air
    assert g.ap.battery_pct <= 20 and not g.ap.battery.depleted[0]
    low = g.last("BATTERY_STATUS")
    assert low.charge_state == mav2.MAV_BATTERY_CHARGE_STATE_CRITICAL
    assert (
        not g.last("SYS_STATUS").onboard_control_sensors_health & mav2.MAV_SYS_STATUS_SENSOR_BATTERY
    )
    # a critical pack cannot be armed again (without force)
    assert g.command(mav2.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mav2.MAV_RESULT_DENIED
    assert g.ap.status()["battery_remaining_pct"] == g.ap.battery_pct


def test_an_empty_pack_stops_the_motors_in_the_air() -> None:
    g = _airborne(SimCopterConfig(gps_fix_delay_s=0.5, battery_wh=0.4, battery_failsafe_pct=0.0))
    g.run(10.0, velocity=(0.0, 0.0, 0.0))
    assert g.ap.battery.depleted[0] and not g.ap.armed
    assert g.ap.position_ned[2] == 0.0  # it fell to the ground
    assert g.command(mav2.MAV_CMD_COMPONENT_ARM_DISARM, 1, 21196) == mav2.MAV_RESULT_FAILED


def test_gps_dropouts_stop_position_messages_and_report_no_fix() -> None:
    params = QuadrotorParams(gps=GpsConfig(dropout_rate_hz=0.3, dropout_duration_s=2.0))
    g = Ground(SimAutopilot(SimCopterConfig(gps_fix_delay_s=0.5, seed=4), params=params))
    g.send(
        g.enc.command_long_encode(
            1, 1, mav2.MAV_CMD_SET_MESSAGE_INTERVAL, 0, 24, 1e5, 0, 0, 0, 0, 0
        )
    )
    g.send(
        g.enc.command_long_encode(
            1, 1, mav2.MAV_CMD_SET_MESSAGE_INTERVAL, 0, 33, 1e5, 0, 0, 0, 0, 0
        )
    )
    fix_while_out, pos_while_out, out_steps, in_steps, denied = 0, 0, 0, 0, 0
    while g.t < 30.0:
        g.t += DT
        msgs = g.decode(g.ap.step(g.t))
        if g.t < 0.6:
            continue
        ok = g.ap.has_fix
        out_steps += not ok
        in_steps += ok
        for m in msgs:
            if m.get_type() == "GPS_RAW_INT":
                assert m.fix_type == (3 if ok else 1)
                fix_while_out += not ok and m.fix_type >= 3
            if m.get_type() == "GLOBAL_POSITION_INT" and not ok:
                pos_while_out += 1
        if not ok and denied == 0:
            guided = ARDUCOPTER_MODES["GUIDED"]
            denied += g.command(mav2.MAV_CMD_DO_SET_MODE, 1, guided) == mav2.MAV_RESULT_DENIED
    assert out_steps > 100 and in_steps > 300  # dropouts happened, and ended
    assert fix_while_out == 0 and pos_while_out == 0 and denied == 1
    assert g.ap.status()["gps_fix_age_s"] >= 0.0


def test_same_seed_same_inputs_same_bytes() -> None:
    params = QuadrotorParams(wind=WindConfig((5.0, 2.0, 0.0), 1.0, 2.0))

    def flight() -> list[bytes]:
        ap = SimAutopilot(SimCopterConfig(gps_fix_delay_s=0.5, seed=9), params=params, now=100.0)
        g = Ground(ap)
        g.t = 100.0
        out: list[bytes] = []
        g.run(1.0)
        g.command(mav2.MAV_CMD_DO_SET_MODE, 1, ARDUCOPTER_MODES["GUIDED"])
        g.command(mav2.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        g.command(mav2.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 3.0)
        for _ in range(200):
            g.t += DT
            out.extend(ap.step(g.t))
        return out

    a, b = flight(), flight()
    assert len(a) > 50 and a == b


def test_next_deadline_and_config_checks() -> None:
    ap = SimAutopilot(SimCopterConfig(), now=5.0)
    assert ap.next_deadline == 5.0
    assert ap.step(5.0)  # heartbeat and the streams due at boot
    assert 5.0 < ap.next_deadline <= 5.0 + 1.0 / 50.0 + 1e-9
    assert ap.step(5.001) == []  # nothing due yet
    with pytest.raises(SimCopterError, match="battery_wh"):
        SimCopterConfig(battery_wh=0.0)
    with pytest.raises(SimCopterError, match="battery_soc"):
        SimCopterConfig(battery_soc=1.5)
    with pytest.raises(SimCopterError, match="battery_failsafe_pct"):
        SimCopterConfig(battery_failsafe_pct=-1.0)
    half = SimAutopilot(SimCopterConfig(battery_wh=10.0, battery_soc=0.5))
    assert half.battery_pct == 50 and np.isclose(half.battery_voltage_v, 4 * 3.85)


@settings(max_examples=60, deadline=None)
@given(junk=st.lists(st.binary(min_size=0, max_size=300), min_size=1, max_size=5))
def test_garbage_never_raises_and_never_commands(junk: list[bytes]) -> None:
    ap = SimAutopilot(SimCopterConfig(gps_fix_delay_s=0.0))
    ap.step(0.5)
    for i, data in enumerate(junk):
        ap.receive(data, 0.5 + 0.01 * i)
    ap.step(1.0)
    assert not ap.armed and ap.mode == "STABILIZE" and ap.setpoints_received == 0


def test_ardupilot_streams_a_null_position_before_its_first_fix() -> None:
    """As ArduCopter (SITL) does: GLOBAL_POSITION_INT at lat = lon = 0 until the EKF has
    an origin; the MAVLink backend takes it for no position, not a fix at 0°N 0°E (which
    the drone core would call implausible: a failsafe on the ground at every boot)."""
    from encircle.vehicle.mavlink import MavlinkConfig, MavlinkVehicle

    g = Ground(SimAutopilot(SimCopterConfig(gps_fix_delay_s=1.0, seed=2)))
    g.send(
        g.enc.command_long_encode(
            1, 1, mav2.MAV_CMD_SET_MESSAGE_INTERVAL, 0, 33, 1e5, 0, 0, 0, 0, 0
        )
    )
    v = MavlinkVehicle(MavlinkConfig("udpin:127.0.0.1:1"))
    early, late = [], []
    while g.t < 2.0:
        g.t += DT
        for m in g.decode(g.ap.step(g.t)):
            if m.get_type() in ("HEARTBEAT", "GLOBAL_POSITION_INT"):
                v._handle(m, g.t)
            if m.get_type() == "GLOBAL_POSITION_INT":
                (early if g.t < 1.0 else late).append(m)
    assert early and all(m.lat == 0 and m.lon == 0 for m in early)
    assert late and all(m.lat != 0 for m in late)
    assert v.telemetry.null_positions == len(early)
    assert abs(v.telemetry.lat_deg - late[-1].lat * 1e-7) < 1e-12


def test_a_position_without_a_trusted_fix_is_not_a_fix() -> None:
    """ArduCopter dead-reckons on after losing GNSS and keeps streaming
    GLOBAL_POSITION_INT: the backend counts those as positions but not as fixes (the
    drone core then holds after its position timeout) until GPS_RAW_INT reports a 3D fix
    and the EKF an absolute horizontal position again."""
    from encircle.vehicle.mavlink import MavlinkConfig, MavlinkVehicle

    enc = mav2.MAVLink(_Sink(), srcSystem=1, srcComponent=1)
    dec = mav2.MAVLink(_Sink())
    v = MavlinkVehicle(MavlinkConfig("udpin:127.0.0.1:1"))

    def feed(msg: Any, t: float) -> None:
        for m in dec.parse_buffer(msg.pack(enc)) or []:
            v._handle(m, t)

    ok = mav2.EKF_ATTITUDE | mav2.EKF_VELOCITY_HORIZ | mav2.EKF_POS_HORIZ_ABS
    feed(
        enc.heartbeat_encode(mav2.MAV_TYPE_QUADROTOR, mav2.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 4, 4),
        0.0,
    )
    position = enc.global_position_int_encode(0, 473977000, 85456000, 500000, 0, 0, 0, 0, 0)
    feed(position, 0.1)  # no GPS_RAW_INT nor EKF report yet: trusted (PX4-like)
    assert v.telemetry.last_position_s == 0.1
    steps = [
        (enc.gps_raw_int_encode(0, 3, 0, 0, 0, 0, 0, 0, 0, 10), True),
        (enc.ekf_status_report_encode(ok, 0, 0, 0, 0, 0), True),
        (enc.gps_raw_int_encode(0, 1, 0, 0, 0, 0, 0, 0, 0, 0), False),  # GNSS lost
        (enc.gps_raw_int_encode(0, 3, 0, 0, 0, 0, 0, 0, 0, 10), True),
        (enc.ekf_status_report_encode(mav2.EKF_ATTITUDE, 0, 0, 0, 0, 0), False),  # EKF
        (enc.ekf_status_report_encode(ok, 0, 0, 0, 0, 0), True),
    ]
    for k, (msg, trusted) in enumerate(steps):
        t = 1.0 + k
        before = v.telemetry.untrusted_positions
        feed(msg, t)
        feed(position, t + 0.5)
        assert (v.telemetry.last_position_s == t + 0.5) is trusted, (k, v.telemetry)
        assert v.telemetry.untrusted_positions == before + (not trusted)
        assert abs(v.telemetry.lat_deg - 47.3977) < 1e-9  # the position is kept either way

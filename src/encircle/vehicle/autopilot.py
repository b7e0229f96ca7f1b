"""A simulated autopilot, sans-IO: MAVLink 2 bytes and time in, MAVLink 2 bytes out.

:class:`SimAutopilot` is a small autopilot around the flight simulator's quadrotor model
(:class:`encircle.vehicle.model.QuadrotorModel` driven through
:func:`encircle.vehicle.model.closed_loop_velocity_step`, i.e. the paper's velocity loop
on the model's closed-loop attitude/thrust dynamics).  It owns no socket, clock, thread
or sleep: a host feeds it received bytes with :meth:`SimAutopilot.receive` and calls
:meth:`SimAutopilot.step` at :attr:`SimAutopilot.next_deadline` (or more often); both
take ``now`` (s, any monotonic time base) and return the packed MAVLink messages to
send, one datagram each.  :class:`encircle.vehicle.mavsim.SimCopter` is its UDP server.

It implements what a companion computer needs:

* HEARTBEAT (1 Hz) with type quadrotor, autopilot ArduPilot or PX4, mode and armed flag;
* SYS_STATUS (battery voltage, current, remaining %), BATTERY_STATUS (cell voltages,
  consumed charge and energy, remaining %, time remaining, charge state), GPS_RAW_INT
  (3D fix after ``gps_fix_delay_s``; no fix during a GPS dropout), EKF_STATUS_REPORT
  (ArduPilot), EXTENDED_SYS_STATE (landed state), HOME_POSITION once the fix is there,
  GLOBAL_POSITION_INT, LOCAL_POSITION_NED (not sent while there is no fix, but for the
  ArduPilot flavour's GLOBAL_POSITION_INT with lat = lon = 0 before the first fix, as
  ArduCopter sends it before its EKF has an origin), ATTITUDE at
  the requested rates (SET_MESSAGE_INTERVAL, REQUEST_DATA_STREAM);
* COMMAND_LONG DO_SET_MODE / SET_MODE, COMPONENT_ARM_DISARM, NAV_TAKEOFF, NAV_LAND,
  NAV_RETURN_TO_LAUNCH, SET_MESSAGE_INTERVAL, REQUEST_MESSAGE, each answered with a
  COMMAND_ACK;
* SET_POSITION_TARGET_LOCAL_NED velocity + yaw setpoints in GUIDED (ArduPilot) or OFFBOARD
  (PX4), with the autopilots' timeouts: ArduPilot stops (holds) after ``guided_timeout_s``
  (GUID_TIMEOUT, 3 s) without a setpoint; PX4 accepts OFFBOARD only while a setpoint stream
  (> 2 Hz) is present and falls back to AUTO.LOITER after ``offboard_loss_s``
  (COM_OF_LOSS_T, 1 s) without one;
* LAND (descend, disarm on touchdown), RTL (fly home at the current height, land),
  BRAKE / AUTO.LOITER (hold the position);
* the battery (:meth:`encircle.vehicle.model.QuadrotorModel.battery_step`) drains while
  the vehicle is on; at ``battery_failsafe_pct`` it switches to LAND (ArduPilot's
  BATT_FS_CRT_ACT = Land, PX4's critical battery action); an empty battery stops the
  motors;
* wind and GPS error (σ, bias, dropouts) from the model's :class:`QuadrotorParams`;
* optional MAVLink 2 signing: outgoing messages signed, unsigned or badly signed
  incoming messages dropped and counted.

Frames: the model runs in the vehicle's local NED frame whose origin is ``home`` (its
EKF origin); GLOBAL_POSITION_INT and LOCAL_POSITION_NED report the model's position
estimate (:attr:`encircle.vehicle.model.GpsState.position_ned`: the fixes fused with the
velocity estimate, the same filter the flight simulator's drones fly on), GPS_RAW_INT the
receiver's last fix; both through :func:`encircle.geo.ned_to_geodetic`.  The autopilot's
own hold, RTL and land modes steer on the true position.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import ardupilotmega as mav2

from encircle.control.cascade import AttitudeCommand, PIDState
from encircle.control.config import ControllerConfig
from encircle.errors import EncircleError
from encircle.geo import Reference, ned_to_geodetic
from encircle.vehicle.mavlink import (
    ARDUCOPTER_MODES,
    PX4_MODES,
    Autopilot,
    decode_mode,
    px4_custom_mode,
)
from encircle.vehicle.model import (
    LAND_SPEED_MS,
    RTL_SPEED_MS,
    TAKEOFF_SPEED_MS,
    QuadrotorModel,
    QuadrotorParams,
    QuadState,
    closed_loop_velocity_step,
    hold_velocity,
)

__all__ = ["SimAutopilot", "SimCopterConfig", "SimCopterError"]

ACCEPTED: int = int(mav2.MAV_RESULT_ACCEPTED)
DENIED: int = int(mav2.MAV_RESULT_DENIED)
FAILED: int = int(mav2.MAV_RESULT_FAILED)
UNSUPPORTED: int = int(mav2.MAV_RESULT_UNSUPPORTED)


class SimCopterError(EncircleError):
    """The simulated copter cannot start (bad address, port in use)."""


@dataclass(frozen=True)
class SimCopterConfig:
    """Settings of one simulated copter.

    autopilot: which flight stack to imitate; home: WGS84 position of the EKF origin and
    take-off point (deg, deg, m AMSL); target: where telemetry goes (host, port), as a
    SITL ``--out``; bind: local (host, port), port 0 = any; system_id/component_id: its
    MAVLink ids; gps_fix_delay_s: time from boot to a 3D fix; physics_hz: model step rate;
    guided_timeout_s: ArduPilot GUID_TIMEOUT; offboard_loss_s: PX4 COM_OF_LOSS_T;
    disarm_delay_s: auto-disarm on the ground when armed and idle (DISARM_DELAY /
    COM_DISARM_PRFLT); takeoff_speed_ms / land_speed_ms / rtl_speed_ms: the autopilot's
    own climb, descent and return speeds; signing_key: 32 bytes or None; seed: the
    random generator of GPS noise, gusts and dropouts; gps_noise: False reports the true
    state (no GPS model at all); battery_wh: capacity of the pack, Wh (None: the
    airframe's :class:`~encircle.vehicle.model.BatteryConfig`); battery_soc: its charge
    at boot (fraction 0..1); battery_failsafe_pct: LAND at or below this charge (%, 0:
    never); battery_low_pct: the charge reported as LOW in BATTERY_STATUS (%).
    position_fault / position_fault_at_s: fault injection for tests of the drones'
    failsafes, from that many seconds after boot on: ``"stop"`` sends no more
    GLOBAL_POSITION_INT (heartbeats go on), ``"garbage"`` sends it with a valid CRC and
    latitude INT32_MAX (214.7°); ``"none"`` (default) never.
    """

    autopilot: Autopilot = Autopilot.ARDUPILOT
    home: tuple[float, float, float] = (47.397742, 8.545594, 488.0)
    target: tuple[str, int] = ("127.0.0.1", 14550)
    bind: tuple[str, int] = ("127.0.0.1", 0)
    system_id: int = 1
    component_id: int = 1
    gps_fix_delay_s: float = 1.0
    physics_hz: float = 50.0
    guided_timeout_s: float = 3.0
    offboard_loss_s: float = 1.0
    disarm_delay_s: float = 10.0
    takeoff_speed_ms: float = TAKEOFF_SPEED_MS
    land_speed_ms: float = LAND_SPEED_MS
    rtl_speed_ms: float = RTL_SPEED_MS
    default_stream_hz: float = 2.0
    signing_key: bytes | None = None
    seed: int = 0
    gps_noise: bool = True
    battery_wh: float | None = None
    battery_soc: float = 1.0
    battery_failsafe_pct: float = 5.0
    battery_low_pct: float = 20.0
    position_fault: str = "none"
    position_fault_at_s: float = math.inf

    def __post_init__(self) -> None:
        if self.signing_key is not None and len(self.signing_key) != 32:
            raise SimCopterError("a MAVLink 2 signing key has 32 bytes")
        if not self.physics_hz > 0:
            raise SimCopterError("physics_hz must be > 0")
        if self.position_fault not in ("none", "stop", "garbage"):
            raise SimCopterError(
                f"position_fault must be none, stop or garbage, got {self.position_fault!r}"
            )
        if self.battery_wh is not None and not (
            math.isfinite(self.battery_wh) and self.battery_wh > 0
        ):
            raise SimCopterError(f"battery_wh must be > 0, got {self.battery_wh}")
        if not 0.0 <= self.battery_soc <= 1.0:
            raise SimCopterError(f"battery_soc must be in [0, 1], got {self.battery_soc}")
        for name in ("battery_failsafe_pct", "battery_low_pct"):
            value = getattr(self, name)
            if not 0.0 <= value <= 100.0:
                raise SimCopterError(f"{name} must be in [0, 100], got {value}")


class _Outbox:
    """File-like sink for pymavlink: collects each packed message (one datagram each)."""

    def __init__(self) -> None:
        self.packets: list[bytes] = []

    def write(self, buf: bytes) -> None:
        self.packets.append(bytes(buf))

    def drain(self) -> list[bytes]:
        out, self.packets = self.packets, []
        return out


_DEFAULT_STREAMS = (
    mav2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
    mav2.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
    mav2.MAVLINK_MSG_ID_ATTITUDE,
    mav2.MAVLINK_MSG_ID_GPS_RAW_INT,
    mav2.MAVLINK_MSG_ID_SYS_STATUS,
    mav2.MAVLINK_MSG_ID_EXTENDED_SYS_STATE,
    mav2.MAVLINK_MSG_ID_EKF_STATUS_REPORT,
    mav2.MAVLINK_MSG_ID_HOME_POSITION,
    mav2.MAVLINK_MSG_ID_BATTERY_STATUS,
)
_STREAM_GROUPS = {
    mav2.MAV_DATA_STREAM_ALL: _DEFAULT_STREAMS,
    mav2.MAV_DATA_STREAM_POSITION: (
        mav2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
        mav2.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
    ),
    mav2.MAV_DATA_STREAM_EXTRA1: (mav2.MAVLINK_MSG_ID_ATTITUDE,),
    mav2.MAV_DATA_STREAM_EXTENDED_STATUS: (
        mav2.MAVLINK_MSG_ID_SYS_STATUS,
        mav2.MAVLINK_MSG_ID_GPS_RAW_INT,
        mav2.MAVLINK_MSG_ID_EKF_STATUS_REPORT,
    ),
    mav2.MAV_DATA_STREAM_EXTRA3: (mav2.MAVLINK_MSG_ID_BATTERY_STATUS,),
}
_BATTERY_SENSOR: int = int(mav2.MAV_SYS_STATUS_SENSOR_BATTERY)


class SimAutopilot:
    """One simulated MAVLink autopilot, sans-IO (see the module docstring).

    Parameters
    ----------
    config : SimCopterConfig, optional
    params : QuadrotorParams, optional
        The airframe, its wind, GPS and battery (the ground is put at the home height).
    controller : ControllerConfig, optional
        The velocity loop's configuration.
    now : float
        The boot time, s, in the time base of every later ``now``.
    wall_time_s : float
        Unix time at boot, s: the start of the MAVLink 2 signing timestamp.
    """

    def __init__(
        self,
        config: SimCopterConfig | None = None,
        *,
        params: QuadrotorParams | None = None,
        controller: ControllerConfig | None = None,
        now: float = 0.0,
        wall_time_s: float = 1.7e9,
    ) -> None:
        self.config = cfg = config if config is not None else SimCopterConfig()
        self.home = Reference(*cfg.home)
        prm = params if params is not None else QuadrotorParams()
        prm = replace(prm, ground_z_ned=0.0)
        self.model = QuadrotorModel(prm)
        self.controller = controller if controller is not None else ControllerConfig()
        self.dt = 1.0 / cfg.physics_hz
        self.rng = np.random.default_rng(cfg.seed)
        self.state = QuadState.at_rest(np.zeros((1, 3)))
        self.gps = self.model.gps_start(self.state, self.rng)
        self.battery = self.model.battery_start(1, cfg.battery_wh, cfg.battery_soc)
        self.loop = PIDState.zeros(1)
        self.outbox = _Outbox()
        self.mav = mav2.MAVLink(self.outbox, srcSystem=cfg.system_id, srcComponent=cfg.component_id)
        self.mav.robust_parsing = True
        if cfg.signing_key is not None:
            self.mav.signing.secret_key = cfg.signing_key
            self.mav.signing.sign_outgoing = True
            self.mav.signing.link_id = 0
            self.mav.signing.timestamp = int((wall_time_s - 1420070400) * 1e5)
        self.boot = now
        self.now = now
        self.sim_time = 0.0
        px4 = cfg.autopilot is Autopilot.PX4
        self.mode = "POSCTL" if px4 else "STABILIZE"
        self.armed = False
        self.armed_idle_since: float | None = None
        self.phase = "ground"  # ground | takeoff | air | land
        self.takeoff_z = 0.0
        self.hold_ned = np.zeros(3)
        self.v_sp = np.zeros(3)
        self.yaw_sp = 0.0
        self.last_setpoint: float = -math.inf
        self.setpoint_stream_start: float = -math.inf
        self.setpoints_received = 0
        self.rejected_messages = 0
        self.messages_received = 0
        self.offboard_failsafes = 0
        self.battery_failsafes = 0
        self.intervals: dict[int, float] = dict.fromkeys(
            _DEFAULT_STREAMS, 1.0 / cfg.default_stream_hz
        )
        self.intervals[mav2.MAVLINK_MSG_ID_HOME_POSITION] = 5.0
        self.intervals[mav2.MAVLINK_MSG_ID_BATTERY_STATUS] = 1.0
        self.next_due: dict[int, float] = {}
        self.next_heartbeat = self.boot
        self.next_physics = self.boot

    # -- internals -------------------------------------------------------------------
    @property
    def px4(self) -> bool:
        return self.config.autopilot is Autopilot.PX4

    @property
    def first_fix_due(self) -> bool:
        """Still within the boot delay before the first GPS fix (no EKF origin yet)."""
        return self.now - self.boot < self.config.gps_fix_delay_s

    @property
    def has_fix(self) -> bool:
        """A GPS position: the boot delay is over and the receiver is not in a dropout."""
        if self.first_fix_due:
            return False
        return not self.config.gps_noise or bool(self.gps.has_fix[0])

    @property
    def battery_pct(self) -> int:
        """State of charge in whole percent (0..100), as reported."""
        return int(self.battery.remaining_pct[0])

    def battery_power_w(self) -> float:
        """The electrical power drawn now, W (not low-passed)."""
        return float(self.model.battery_power_w(self.state)[0])

    @property
    def battery_voltage_v(self) -> float:
        """Pack voltage, V."""
        return float(self.model.params.battery.voltage_v(self.battery.soc)[0])

    @property
    def position_ned(self) -> np.ndarray[Any, np.dtype[np.float64]]:
        """True position (3,) m in the local NED frame (origin: home)."""
        return np.asarray(self.state.position_ned[0].copy())

    @property
    def in_air(self) -> bool:
        return bool(self.state.position_ned[0, 2] < -0.1)

    def true_geodetic(self) -> tuple[float, float, float]:
        """True WGS84 position (lat_deg, lon_deg, alt_m AMSL)."""
        lat, lon, alt = ned_to_geodetic(self.state.position_ned[0], self.home)
        return float(lat), float(lon), float(alt)

    def _custom_mode(self) -> int:
        if self.px4:
            return px4_custom_mode(*PX4_MODES[self.mode])
        return ARDUCOPTER_MODES[self.mode]

    def _mode_id(self, name: str) -> str:
        table = {
            "land": "AUTO.LAND" if self.px4 else "LAND",
            "rtl": "AUTO.RTL" if self.px4 else "RTL",
            "hold": "AUTO.LOITER" if self.px4 else "BRAKE",
            "guided": "OFFBOARD" if self.px4 else "GUIDED",
        }
        return table[name]

    # -- the sans-IO interface -------------------------------------------------------
    @property
    def next_deadline(self) -> float:
        """The next time (s) :meth:`step` has something to do (physics or telemetry)."""
        due = min((self.next_due.get(m, self.now) for m in self.intervals), default=math.inf)
        return min(self.next_physics, self.next_heartbeat, due)

    def receive(self, data: bytes, now: float) -> list[bytes]:
        """Handle one received datagram at ``now``; returns the replies (COMMAND_ACK...)."""
        self.now = max(self.now, now)
        try:
            msgs = self.mav.parse_buffer(data) or []
        except Exception:  # pymavlink raises on some malformed input
            self.rejected_messages += 1
            return self.outbox.drain()
        for msg in msgs:
            if msg.get_type() == "BAD_DATA":
                self.rejected_messages += 1
                continue
            self.messages_received += 1
            try:
                self._handle(msg)
            except (ValueError, KeyError, TypeError, OverflowError):
                self.rejected_messages += 1
        return self.outbox.drain()

    def step(self, now: float) -> list[bytes]:
        """Advance the physics to ``now`` (fixed steps of 1/physics_hz) and return the
        telemetry due by then.  A gap of more than 1 s (a suspended host) is skipped, not
        replayed."""
        if now - self.next_physics > 1.0:
            self.next_physics = now
        while self.next_physics <= now:
            self.now = self.next_physics
            self._physics_step()
            self.next_physics += self.dt
        self.now = max(self.now, now)
        self._send_telemetry()
        return self.outbox.drain()

    # -- message handling ------------------------------------------------------------
    def _ack(self, command: int, result: int) -> None:
        self.mav.command_ack_send(command, result)

    def _handle(self, msg: Any) -> None:
        mtype = msg.get_type()
        cfg = self.config
        if mtype in ("HEARTBEAT", "RADIO_STATUS", "SYSTEM_TIME"):
            return
        target = getattr(msg, "target_system", cfg.system_id)
        if target not in (0, cfg.system_id):
            return
        if mtype == "COMMAND_LONG":
            self._command(int(msg.command), msg)
        elif mtype == "SET_MODE":
            name = self._mode_from_custom(int(msg.custom_mode))
            if name is not None:
                self._try_set_mode(name)
        elif mtype == "SET_POSITION_TARGET_LOCAL_NED":
            self._setpoint(msg)
        elif mtype == "REQUEST_DATA_STREAM":
            rate = float(msg.req_message_rate)
            for mid in _STREAM_GROUPS.get(int(msg.req_stream_id), ()):
                if msg.start_stop and rate > 0:
                    self.intervals[mid] = 1.0 / rate
                else:
                    self.intervals.pop(mid, None)

    def _mode_from_custom(self, custom: int) -> str | None:
        name = decode_mode(self.config.autopilot, custom)
        return None if name.startswith("UNKNOWN") else name

    def _command(self, command: int, msg: Any) -> None:
        p = [msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7]
        if command == mav2.MAV_CMD_DO_SET_MODE:
            if self.px4:
                main, sub = int(p[1]), int(p[2])
                name = self._mode_from_custom(px4_custom_mode(main, sub))
            else:
                name = self._mode_from_custom(int(p[1]))
            self._ack(command, UNSUPPORTED if name is None else self._try_set_mode(name))
        elif command == mav2.MAV_CMD_COMPONENT_ARM_DISARM:
            self._ack(command, self._arm(p[0] >= 0.5, force=abs(p[1] - 21196) < 0.5))
        elif command == mav2.MAV_CMD_NAV_TAKEOFF:
            self._ack(command, self._takeoff(p[6]))
        elif command == mav2.MAV_CMD_NAV_LAND:
            self._ack(command, self._try_set_mode(self._mode_id("land")))
        elif command == mav2.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            self._ack(command, self._try_set_mode(self._mode_id("rtl")))
        elif command == mav2.MAV_CMD_SET_MESSAGE_INTERVAL:
            mid, interval_us = int(p[0]), p[1]
            if interval_us < 0:
                self.intervals.pop(mid, None)
            elif interval_us == 0:
                self.intervals.setdefault(mid, 1.0 / self.config.default_stream_hz)
            else:
                self.intervals[mid] = max(interval_us * 1e-6, 0.01)
            self.next_due.pop(mid, None)
            self._ack(command, ACCEPTED)
        elif command == mav2.MAV_CMD_REQUEST_MESSAGE:
            self._ack(command, ACCEPTED)
            self._send_message(int(p[0]))
        else:
            self._ack(command, UNSUPPORTED)

    def _try_set_mode(self, name: str) -> int:
        needs_position = name in ("GUIDED", "OFFBOARD", "RTL", "AUTO.RTL", "BRAKE", "AUTO.LOITER")
        if needs_position and not self.has_fix:
            return DENIED
        if name == "OFFBOARD":
            # PX4: only with a live setpoint stream (> 2 Hz for at least half a second)
            live = self.now - self.last_setpoint <= 0.5
            if not live or self.now - self.setpoint_stream_start < 0.5:
                return DENIED
        if name in ("BRAKE", "AUTO.LOITER"):
            self.hold_ned = self.position_ned
        if self.phase == "takeoff" and name != self.mode and name != "AUTO.TAKEOFF":
            # a mode change ends an autopilot take-off (as in ArduPilot and PX4)
            self.phase = "air"
            self.hold_ned = self.position_ned
            self.v_sp = np.zeros(3)
        self.mode = name
        if name in ("LAND", "AUTO.LAND", "RTL", "AUTO.RTL") and not self.in_air:
            self._disarm()
        return ACCEPTED

    def _arm(self, arm: bool, force: bool = False) -> int:
        if not arm:
            if self.in_air and not force:
                return DENIED
            self._disarm()
            return ACCEPTED
        if self.armed:
            return ACCEPTED
        if not self.has_fix and not force:
            return DENIED
        if bool(self.battery.depleted[0]):
            return FAILED
        if self.battery_pct <= self.config.battery_failsafe_pct and not force:
            return DENIED
        if self.mode in ("LAND", "AUTO.LAND", "RTL", "AUTO.RTL"):
            return DENIED
        self.armed = True
        self.armed_idle_since = self.now
        self.state = replace(self.state, armed=np.array([True]))
        # ArduCopter zeroes the height above home at arming: the baro is zeroed here
        self.gps = self.model.baro_zero(self.gps, self.state)
        return ACCEPTED

    def _disarm(self) -> None:
        self.armed = False
        self.armed_idle_since = None
        self.phase = "ground"
        self.state = replace(self.state, armed=np.array([False]))

    def _takeoff(self, alt: float) -> int:
        if not self.armed or self.in_air:
            return FAILED
        if self.px4:
            height = alt - self.home.alt_m if math.isfinite(alt) else 2.5
            self.mode = "AUTO.TAKEOFF"
        else:
            if self.mode != "GUIDED":
                return FAILED
            height = alt
        if not 0.5 <= height <= 500.0:
            return DENIED
        self.takeoff_z = -float(height)
        self.phase = "takeoff"
        self.armed_idle_since = None
        self.hold_ned = self.position_ned
        self.hold_ned[2] = self.takeoff_z
        return ACCEPTED

    def _setpoint(self, msg: Any) -> None:
        mask = int(msg.type_mask)
        if mask & 0b111 != 0b111 or mask & 0b111000:
            # only velocity setpoints are modelled (position fields must be ignored,
            # velocity fields used); anything else is ignored like an unsupported combo
            return
        if msg.coordinate_frame not in (mav2.MAV_FRAME_LOCAL_NED, mav2.MAV_FRAME_LOCAL_OFFSET_NED):
            return
        v = np.array([msg.vx, msg.vy, msg.vz], dtype=np.float64)
        if not np.all(np.isfinite(v)):
            return
        if self.now - self.last_setpoint > 0.5:
            self.setpoint_stream_start = self.now
        self.last_setpoint = self.now
        self.setpoints_received += 1
        active = self.mode == "OFFBOARD" if self.px4 else self.mode == "GUIDED"
        if not active:
            return
        self.v_sp = v
        if not mask & mav2.POSITION_TARGET_TYPEMASK_YAW_IGNORE and math.isfinite(msg.yaw):
            self.yaw_sp = float(msg.yaw)
        if self.phase == "takeoff" and not self.px4:
            self.phase = "air"

    # -- physics ---------------------------------------------------------------------
    def _hold_velocity(
        self, target: np.ndarray[Any, np.dtype[np.float64]]
    ) -> np.ndarray[Any, np.dtype[np.float64]]:
        cfg = self.config
        v = hold_velocity(
            target,
            self.state.position_ned[0],
            horizontal_ms=cfg.rtl_speed_ms,
            up_ms=cfg.takeoff_speed_ms,
            down_ms=cfg.land_speed_ms,
        )
        return np.asarray(v[0])

    def _physics_step(self) -> None:
        cfg = self.config
        pos = self.state.position_ned[0]
        yaw = float(self.state.attitude_rad[0, 2])
        v_cmd = np.zeros(3)
        yaw_cmd = yaw
        if not self.armed:
            self.phase = "ground"
        elif (
            self.armed_idle_since is not None
            and not self.in_air
            and self.now - self.armed_idle_since > cfg.disarm_delay_s
        ):
            self._disarm()
        if self.armed:
            mode = self.mode
            if mode in ("LAND", "AUTO.LAND"):
                self.phase = "land"
                v_cmd = np.array([0.0, 0.0, cfg.land_speed_ms])
                if pos[2] > -0.05 and self.state.velocity_ned[0, 2] < 0.2:
                    self._disarm()
            elif mode in ("RTL", "AUTO.RTL"):
                home = np.array([0.0, 0.0, min(pos[2], -2.0)])
                if math.hypot(pos[0], pos[1]) < 0.5:
                    self.mode = self._mode_id("land")
                v_cmd = self._hold_velocity(home)
            elif self.phase == "takeoff":
                v_cmd = self._hold_velocity(self.hold_ned)
                if abs(pos[2] - self.takeoff_z) < 0.3:
                    self.phase = "air"
                    self.v_sp = np.zeros(3)
                    self.yaw_sp = yaw
                    self.hold_ned = pos.copy()
                    if self.px4:
                        self.mode = "AUTO.LOITER"
            elif mode in ("GUIDED", "OFFBOARD") and self.in_air:
                silent = self.now - self.last_setpoint
                if mode == "OFFBOARD" and silent > cfg.offboard_loss_s:
                    self.offboard_failsafes += 1
                    self.mode = "AUTO.LOITER"
                    self.hold_ned = pos.copy()
                elif mode == "GUIDED" and silent > cfg.guided_timeout_s:
                    v_cmd = np.zeros(3)
                    yaw_cmd = yaw
                else:
                    v_cmd, yaw_cmd = self.v_sp, self.yaw_sp
            elif self.in_air:
                v_cmd = self._hold_velocity(self.hold_ned)
            elif self.phase == "ground":
                v_cmd = np.zeros(3)
        if self.armed:
            self.state, self.loop, _ = closed_loop_velocity_step(
                self.model,
                self.state,
                self.loop,
                v_cmd.reshape(1, 3),
                np.array([yaw_cmd]),
                self.dt,
                config=self.controller,
                rng=self.rng,
            )
        elif pos[2] < 0.0:  # motors stopped above the ground (empty pack, forced disarm): it falls
            self.loop = PIDState.zeros(1)
            z = np.zeros(1)
            fall = AttitudeCommand(z, z, self.state.attitude_rad[:, 2].copy(), z)
            self.state = self.model.step(self.state, fall, self.dt, self.rng)
        else:
            self.loop = PIDState.zeros(1)
            self.state = replace(
                self.state,
                velocity_ned=np.zeros((1, 3)),
                thrust_ms2=np.zeros(1),
            )
        self.gps, _ = self.model.gps_step(self.gps, self.state, self.dt, self.rng)
        self._battery_step()
        self.sim_time += self.dt

    def _battery_step(self) -> None:
        self.battery = self.model.battery_step(self.battery, self.state, self.dt)
        cfg = self.config
        if not self.armed:
            return
        if bool(self.battery.depleted[0]):
            self._disarm()  # an empty pack: the motors stop, wherever the vehicle is
            return
        landing = self.mode in ("LAND", "AUTO.LAND")
        if self.battery_pct <= cfg.battery_failsafe_pct and not landing and self.in_air:
            self.battery_failsafes += 1
            self.phase = "air" if self.phase == "takeoff" else self.phase
            self.mode = self._mode_id("land")

    # -- telemetry -------------------------------------------------------------------
    def _send_telemetry(self) -> None:
        now = self.now
        if now >= self.next_heartbeat:
            self.next_heartbeat = now + 1.0
            self._send_heartbeat()
        for mid, interval in list(self.intervals.items()):
            due = self.next_due.get(mid, now)
            if now >= due:
                self.next_due[mid] = max(due + interval, now - interval)
                self._send_message(mid)

    def _send_heartbeat(self) -> None:
        base = mav2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mav2.MAV_MODE_FLAG_STABILIZE_ENABLED
        if self.mode in ("GUIDED", "OFFBOARD"):
            base |= mav2.MAV_MODE_FLAG_GUIDED_ENABLED
        if self.armed:
            base |= mav2.MAV_MODE_FLAG_SAFETY_ARMED
        status = mav2.MAV_STATE_ACTIVE if self.armed else mav2.MAV_STATE_STANDBY
        autopilot = mav2.MAV_AUTOPILOT_PX4 if self.px4 else mav2.MAV_AUTOPILOT_ARDUPILOTMEGA
        self.mav.heartbeat_send(
            mav2.MAV_TYPE_QUADROTOR, autopilot, base, self._custom_mode(), status
        )

    def _measured(
        self,
    ) -> tuple[np.ndarray[Any, np.dtype[np.float64]], np.ndarray[Any, np.dtype[np.float64]]]:
        if self.config.gps_noise:
            return self.gps.position_ned[0], self.gps.velocity_ned[0]
        return self.state.position_ned[0], self.state.velocity_ned[0]

    def _battery_current_a(self) -> float:
        return self.battery_power_w() / max(self.battery_voltage_v, 1e-3)

    def _charge_state(self) -> int:
        pct = self.battery_pct
        if pct <= 0:
            return int(mav2.MAV_BATTERY_CHARGE_STATE_EMERGENCY)
        if pct <= self.config.battery_failsafe_pct:
            return int(mav2.MAV_BATTERY_CHARGE_STATE_CRITICAL)
        if pct <= self.config.battery_low_pct:
            return int(mav2.MAV_BATTERY_CHARGE_STATE_LOW)
        return int(mav2.MAV_BATTERY_CHARGE_STATE_OK)

    def _send_message(self, mid: int) -> None:
        boot_ms = int((self.now - self.boot) * 1000) & 0xFFFFFFFF
        fix = self.has_fix
        pos, vel = self._measured()
        if mid == mav2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT:
            if not fix:
                if not self.px4 and self.first_fix_due:
                    # ArduCopter streams it before its EKF has an origin, all zeros (as
                    # SITL does: lat = lon = 0); PX4 sends none without a global position
                    self.mav.global_position_int_send(boot_ms, 0, 0, 0, 0, 0, 0, 0, 65535)
                return
            faulty = self.now - self.boot >= self.config.position_fault_at_s
            if faulty and self.config.position_fault == "stop":
                return
            lat, lon, alt = ned_to_geodetic(pos, self.home)
            if faulty and self.config.position_fault == "garbage":
                # INT32_MAX on the wire (214.7°), with a valid CRC all the same
                lat = np.asarray((2**31 - 1) * 1e-7, dtype=np.float64)
            yaw = float(self.state.attitude_rad[0, 2])
            hdg = round(math.degrees(yaw) % 360.0 * 100) % 36000
            self.mav.global_position_int_send(
                boot_ms,
                round(float(lat) * 1e7),
                round(float(lon) * 1e7),
                round(float(alt) * 1e3),
                round(-float(pos[2]) * 1e3),
                int(np.clip(round(vel[0] * 100), -32767, 32767)),
                int(np.clip(round(vel[1] * 100), -32767, 32767)),
                int(np.clip(round(vel[2] * 100), -32767, 32767)),
                hdg,
            )
        elif mid == mav2.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
            if fix:
                self.mav.local_position_ned_send(
                    boot_ms, *(float(x) for x in pos), *(float(x) for x in vel)
                )
        elif mid == mav2.MAVLINK_MSG_ID_ATTITUDE:
            r, p, y = (float(x) for x in self.state.attitude_rad[0])
            self.mav.attitude_send(boot_ms, r, p, y, 0.0, 0.0, 0.0)
        elif mid == mav2.MAVLINK_MSG_ID_GPS_RAW_INT:
            raw = self.gps.fix_ned[0] if self.config.gps_noise else pos  # the receiver's fix
            g = [float(x) for x in ned_to_geodetic(raw, self.home)] if fix else [0.0, 0.0, 0.0]
            booted = not self.first_fix_due
            self.mav.gps_raw_int_send(
                int((self.now - self.boot) * 1e6),
                3 if fix else (1 if booted else 0),
                round(g[0] * 1e7),
                round(g[1] * 1e7),
                round(g[2] * 1e3),
                80 if fix else 9999,
                120 if fix else 9999,
                65535,
                65535,
                12 if fix else 0,
            )
        elif mid == mav2.MAVLINK_MSG_ID_SYS_STATUS:
            sensors = 0b1111111 | _BATTERY_SENSOR
            health = sensors
            if self._charge_state() >= mav2.MAV_BATTERY_CHARGE_STATE_CRITICAL:
                health &= ~_BATTERY_SENSOR
            self.mav.sys_status_send(
                sensors,
                sensors,
                health,
                250,
                min(round(self.battery_voltage_v * 1000.0), 65535),
                min(round(self._battery_current_a() * 100.0), 32767),
                self.battery_pct,
                0,
                0,
                0,
                0,
                0,
                0,
            )
        elif mid == mav2.MAVLINK_MSG_ID_BATTERY_STATUS:
            bcfg = self.model.params.battery
            cell_mv = min(round(self.battery_voltage_v / bcfg.cells * 1000.0), 65534)
            cells = [cell_mv] * min(bcfg.cells, 10) + [65535] * (10 - min(bcfg.cells, 10))
            used_wh = float(self.battery.capacity_wh[0] - self.battery.energy_wh[0])
            nominal_v = float(bcfg.voltage_v(0.5))  # charge counted at the mid-curve voltage
            remaining = float(self.battery.remaining_s[0])
            self.mav.battery_status_send(
                0,
                mav2.MAV_BATTERY_FUNCTION_ALL,
                mav2.MAV_BATTERY_TYPE_LIPO,
                32767,
                cells,
                min(round(self._battery_current_a() * 100.0), 32767),
                round(used_wh / nominal_v * 1000.0),
                round(used_wh * 36.0),
                self.battery_pct,
                min(round(remaining), 2**31 - 1) if math.isfinite(remaining) else 0,
                self._charge_state(),
            )
        elif mid == mav2.MAVLINK_MSG_ID_EXTENDED_SYS_STATE:
            if not self.armed or not self.in_air:
                landed = mav2.MAV_LANDED_STATE_ON_GROUND
            elif self.phase == "takeoff":
                landed = mav2.MAV_LANDED_STATE_TAKEOFF
            elif self.mode in ("LAND", "AUTO.LAND"):
                landed = mav2.MAV_LANDED_STATE_LANDING
            else:
                landed = mav2.MAV_LANDED_STATE_IN_AIR
            self.mav.extended_sys_state_send(mav2.MAV_VTOL_STATE_UNDEFINED, landed)
        elif mid == mav2.MAVLINK_MSG_ID_EKF_STATUS_REPORT:
            if self.px4:
                return
            flags = mav2.EKF_ATTITUDE
            if fix:
                flags |= (
                    mav2.EKF_VELOCITY_HORIZ
                    | mav2.EKF_VELOCITY_VERT
                    | mav2.EKF_POS_HORIZ_REL
                    | mav2.EKF_POS_HORIZ_ABS
                    | mav2.EKF_POS_VERT_ABS
                    | mav2.EKF_PRED_POS_HORIZ_REL
                    | mav2.EKF_PRED_POS_HORIZ_ABS
                )
            self.mav.ekf_status_report_send(flags, 0.1, 0.1, 0.1, 0.1, 0.0)
        elif mid == mav2.MAVLINK_MSG_ID_HOME_POSITION:
            if not fix:
                return
            h = self.home
            self.mav.home_position_send(
                round(h.lat_deg * 1e7),
                round(h.lon_deg * 1e7),
                round(h.alt_m * 1e3),
                0.0,
                0.0,
                0.0,
                [1.0, 0.0, 0.0, 0.0],
                0.0,
                0.0,
                0.0,
            )

    def status(self) -> dict[str, Any]:
        """True state and counters as a JSON-ready dict (for status files and tests)."""
        lat, lon, alt = self.true_geodetic()
        remaining = float(self.battery.remaining_s[0])
        return {
            "autopilot": self.config.autopilot.value,
            "mode": self.mode,
            "armed": self.armed,
            "in_air": self.in_air,
            "true_lat_deg": lat,
            "true_lon_deg": lon,
            "true_alt_m": alt,
            "true_local_ned": [float(x) for x in self.state.position_ned[0]],
            "sim_time_s": self.sim_time,
            "setpoints_received": self.setpoints_received,
            "messages_received": self.messages_received,
            "rejected_messages": self.rejected_messages,
            "offboard_failsafes": self.offboard_failsafes,
            "battery_failsafes": self.battery_failsafes,
            "battery_remaining_pct": self.battery_pct,
            "battery_voltage_v": self.battery_voltage_v,
            "battery_energy_wh": float(self.battery.energy_wh[0]),
            "battery_remaining_s": remaining if math.isfinite(remaining) else None,
            "gps_fix": self.has_fix,
            "gps_fix_age_s": float(self.gps.fix_age_s[0]),
            "signing": self.config.signing_key is not None,
        }

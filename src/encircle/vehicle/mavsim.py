"""A simulated copter that speaks MAVLink 2 over UDP, the way ArduPilot SITL does.

:class:`SimCopter` is a small autopilot around the flight simulator's quadrotor model
(:class:`encircle.vehicle.model.QuadrotorModel` driven through
:func:`encircle.vehicle.model.closed_loop_velocity_step`, i.e. the paper's velocity loop
on the model's closed-loop attitude/thrust dynamics).  Like a SITL vehicle it sends its
telemetry to a fixed UDP address (``127.0.0.1:14550`` by default) and answers whoever
talks to it.  It implements what a companion computer needs:

* HEARTBEAT (1 Hz) with type quadrotor, autopilot ArduPilot or PX4, mode and armed flag;
* SYS_STATUS, GPS_RAW_INT (3D fix after ``gps_fix_delay_s``), EKF_STATUS_REPORT
  (ArduPilot), EXTENDED_SYS_STATE (landed state), HOME_POSITION once the fix is there,
  GLOBAL_POSITION_INT, LOCAL_POSITION_NED, ATTITUDE at the requested rates
  (SET_MESSAGE_INTERVAL, REQUEST_DATA_STREAM);
* COMMAND_LONG DO_SET_MODE / SET_MODE, COMPONENT_ARM_DISARM, NAV_TAKEOFF, NAV_LAND,
  NAV_RETURN_TO_LAUNCH, SET_MESSAGE_INTERVAL, each answered with a COMMAND_ACK;
* SET_POSITION_TARGET_LOCAL_NED velocity + yaw setpoints in GUIDED (ArduPilot) or OFFBOARD
  (PX4), with the autopilots' timeouts: ArduPilot stops (holds) after ``guided_timeout_s``
  (GUID_TIMEOUT, 3 s) without a setpoint; PX4 accepts OFFBOARD only while a setpoint stream
  (> 2 Hz) is present and falls back to AUTO.LOITER after ``offboard_loss_s``
  (COM_OF_LOSS_T, 1 s) without one;
* LAND (descend, disarm on touchdown), RTL (fly home at the current height, land),
  BRAKE / AUTO.LOITER (hold the position);
* optional MAVLink 2 signing: outgoing messages signed, unsigned or badly signed
  incoming messages dropped and counted.

Frames: the model runs in the vehicle's local NED frame whose origin is ``home`` (its
EKF origin); GLOBAL_POSITION_INT is computed from it with :func:`encircle.geo.ned_to_geodetic`.
"""

from __future__ import annotations

import math
import os
import select
import socket
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import ardupilotmega as mav2

from encircle.control.cascade import PIDState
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
    QuadrotorModel,
    QuadrotorParams,
    QuadState,
    closed_loop_velocity_step,
)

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
    own climb, descent and return speeds; signing_key: 32 bytes or None; seed: GPS noise.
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
    takeoff_speed_ms: float = 2.5
    land_speed_ms: float = 1.5
    rtl_speed_ms: float = 5.0
    default_stream_hz: float = 2.0
    signing_key: bytes | None = None
    seed: int = 0
    gps_noise: bool = True

    def __post_init__(self) -> None:
        if self.signing_key is not None and len(self.signing_key) != 32:
            raise SimCopterError("a MAVLink 2 signing key has 32 bytes")
        if not self.physics_hz > 0:
            raise SimCopterError("physics_hz must be > 0")


class _Writer:
    """File-like sink for pymavlink: send each packed message to every known peer."""

    def __init__(self, sock: socket.socket, peers: list[tuple[str, int]]) -> None:
        self.sock = sock
        self.peers = peers
        self.sent = 0

    def write(self, buf: bytes) -> None:
        for peer in self.peers:
            try:
                self.sock.sendto(buf, peer)
                self.sent += 1
            except OSError:
                pass


_DEFAULT_STREAMS = (
    mav2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
    mav2.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
    mav2.MAVLINK_MSG_ID_ATTITUDE,
    mav2.MAVLINK_MSG_ID_GPS_RAW_INT,
    mav2.MAVLINK_MSG_ID_SYS_STATUS,
    mav2.MAVLINK_MSG_ID_EXTENDED_SYS_STATE,
    mav2.MAVLINK_MSG_ID_EKF_STATUS_REPORT,
    mav2.MAVLINK_MSG_ID_HOME_POSITION,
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
}


class SimCopter:
    """One simulated MAVLink copter (see the module docstring).

    Drive it with :meth:`run` (blocking, bounded by ``duration_s`` or ``stop``) or by
    calling :meth:`service` repeatedly from your own loop.
    """

    def __init__(
        self,
        config: SimCopterConfig | None = None,
        *,
        params: QuadrotorParams | None = None,
        controller: ControllerConfig | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.config = cfg = config if config is not None else SimCopterConfig()
        self.clock = clock
        self.home = Reference(*cfg.home)
        prm = params if params is not None else QuadrotorParams()
        prm = replace(prm, ground_z_ned=0.0)
        self.model = QuadrotorModel(prm)
        self.controller = controller if controller is not None else ControllerConfig()
        self.dt = 1.0 / cfg.physics_hz
        self.rng = np.random.default_rng(cfg.seed)
        self.state = QuadState.at_rest(np.zeros((1, 3)))
        self.gps = self.model.gps_start(self.state, self.rng)
        self.loop = PIDState.zeros(1)
        try:
            self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            self.sock.bind(cfg.bind)
            self.sock.setblocking(False)
        except OSError as exc:
            raise SimCopterError(f"cannot bind {cfg.bind[0]}:{cfg.bind[1]}: {exc}") from None
        self.peers: list[tuple[str, int]] = [cfg.target]
        self.writer = _Writer(self.sock, self.peers)
        self.mav = mav2.MAVLink(self.writer, srcSystem=cfg.system_id, srcComponent=cfg.component_id)
        self.mav.robust_parsing = True
        if cfg.signing_key is not None:
            self.mav.signing.secret_key = cfg.signing_key
            self.mav.signing.sign_outgoing = True
            self.mav.signing.link_id = 0
            self.mav.signing.timestamp = int((time.time() - 1420070400) * 1e5)
        self.boot = clock()
        self.now = self.boot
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
        self.intervals: dict[int, float] = dict.fromkeys(
            _DEFAULT_STREAMS, 1.0 / cfg.default_stream_hz
        )
        self.intervals[mav2.MAVLINK_MSG_ID_HOME_POSITION] = 5.0
        self.next_due: dict[int, float] = {}
        self.next_heartbeat = self.boot
        self.next_physics = self.boot

    # -- internals -------------------------------------------------------------------
    @property
    def px4(self) -> bool:
        return self.config.autopilot is Autopilot.PX4

    @property
    def has_fix(self) -> bool:
        return self.now - self.boot >= self.config.gps_fix_delay_s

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

    def close(self) -> None:
        """Close the socket."""
        self.sock.close()

    @property
    def address(self) -> tuple[str, int]:
        """The local (host, port) the copter listens on."""
        host, port = self.sock.getsockname()[:2]
        return str(host), int(port)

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

    # -- main loop -------------------------------------------------------------------
    def run(self, duration_s: float | None = None, stop: Callable[[], bool] | None = None) -> None:
        """Serve until ``duration_s`` elapsed or ``stop()`` returns True."""
        end = math.inf if duration_s is None else self.clock() + duration_s
        while self.clock() < end and not (stop is not None and stop()):
            timeout = max(0.0, min(self.next_physics, end) - self.clock())
            try:
                select.select([self.sock], [], [], min(timeout, 0.1))
            except (OSError, ValueError):
                return
            self.service()

    def service(self) -> None:
        """Receive pending messages, advance physics to now, send due telemetry."""
        self._receive()
        now = self.clock()
        if now - self.next_physics > 1.0:  # we were suspended: do not replay the gap
            self.next_physics = now
        while self.next_physics <= now:
            self.now = self.next_physics
            self._physics_step()
            self.next_physics += self.dt
        self.now = now
        self._send_telemetry()

    def _receive(self) -> None:
        for _ in range(256):
            try:
                data, addr = self.sock.recvfrom(4096)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                return
            if addr not in self.peers:
                self.peers.append(addr)
                del self.peers[1:-4]  # the fixed target plus the last few clients
            try:
                msgs = self.mav.parse_buffer(data) or []
            except Exception:  # pymavlink raises on some malformed input
                self.rejected_messages += 1
                continue
            for msg in msgs:
                if msg.get_type() == "BAD_DATA":
                    self.rejected_messages += 1
                    continue
                self.messages_received += 1
                try:
                    self._handle(msg)
                except (ValueError, KeyError, TypeError, OverflowError):
                    self.rejected_messages += 1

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
        if self.mode in ("LAND", "AUTO.LAND", "RTL", "AUTO.RTL"):
            return DENIED
        self.armed = True
        self.armed_idle_since = self.now
        self.state = replace(self.state, armed=np.array([True]))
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
        err = target - self.state.position_ned[0]
        v = 1.0 * err
        h = math.hypot(v[0], v[1])
        if h > self.config.rtl_speed_ms:
            v[:2] *= self.config.rtl_speed_ms / h
        v[2] = float(np.clip(v[2], -self.config.takeoff_speed_ms, self.config.land_speed_ms))
        return np.asarray(v)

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
        else:
            self.loop = PIDState.zeros(1)
            self.state = replace(
                self.state,
                velocity_ned=np.zeros((1, 3)),
                thrust_ms2=np.zeros(1),
            )
        self.gps, _ = self.model.gps_step(self.gps, self.state, self.dt, self.rng)
        self.sim_time += self.dt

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

    def _send_message(self, mid: int) -> None:
        boot_ms = int((self.now - self.boot) * 1000) & 0xFFFFFFFF
        fix = self.has_fix
        pos, vel = self._measured()
        if mid == mav2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT:
            if not fix:
                return
            lat, lon, alt = ned_to_geodetic(pos, self.home)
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
            g = [float(x) for x in ned_to_geodetic(pos, self.home)] if fix else [0.0, 0.0, 0.0]
            self.mav.gps_raw_int_send(
                int((self.now - self.boot) * 1e6),
                3 if fix else 0,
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
            sensors = 0b1111111
            self.mav.sys_status_send(
                sensors, sensors, sensors, 250, 12600, -1, 90, 0, 0, 0, 0, 0, 0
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
            "signing": self.config.signing_key is not None,
        }

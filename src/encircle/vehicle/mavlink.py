"""MAVLink backend: drive an ArduPilot Copter (GUIDED) or a PX4 multicopter (OFFBOARD).

The backend is written for a companion computer next to the flight controller.  It is
non-blocking at its core: :meth:`MavlinkVehicle.poll` reads every pending message and
updates :attr:`MavlinkVehicle.telemetry`; commands are sent at once and their
COMMAND_ACKs recorded (a refusal shows in ``state().refused``); an asyncio host calls
:meth:`poll` from a reader callback on :meth:`fileno`.

Sequence (see ``docs/runtime.md`` for the autopilot-side parameters)::

    v = MavlinkVehicle(MavlinkConfig("udpin:0.0.0.0:14550"))
    v.connect()                            # then poll() from the event loop
    v.request_streams()                    # SET_MESSAGE_INTERVAL (+ REQUEST_DATA_STREAM)
    v.position_fix_ok()                    # GPS 3D fix, EKF absolute position, home
    v.set_mode(Mode.READY); v.arm(); v.takeoff(10.0)   # requests: effects in v.state()
    v.send_velocity(v_ned, yaw_rad)        # >= 10 Hz (SET_POSITION_TARGET_LOCAL_NED)
    v.land()  /  v.return_home()

The waiting (bounded, with retries) is :mod:`encircle.vehicle.sequences`.

Frames: velocities are NED in m/s (``MAV_FRAME_LOCAL_NED``), yaw in rad from north
towards east; positions are reported as WGS84 lat/lon (deg), altitude AMSL (m), and
LOCAL_POSITION_NED (m, from the autopilot's EKF origin).
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from enum import Enum
from typing import Any

import numpy as np
from numpy.typing import NDArray

from encircle.errors import EncircleError
from encircle.geo import NedFrame, Reference
from encircle.vehicle.base import Command, Mode, Vehicle, VehicleState, VelocitySetpoint

os.environ.setdefault("MAVLINK20", "1")  # MAVLink 2 framing (needed for signing)

from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

# POSITION_TARGET_TYPEMASK bits: ignore position (0-2), acceleration (6-8), yaw rate (11);
# use velocity (3-5) and yaw (10).  = 0b1001_1100_0111 = 0x09C7 = 2503, the value in
# ArduPilot's "Copter Commands in Guided Mode" table for "velocity + yaw".
TYPE_MASK_VELOCITY_YAW = (
    mavlink2.POSITION_TARGET_TYPEMASK_X_IGNORE
    | mavlink2.POSITION_TARGET_TYPEMASK_Y_IGNORE
    | mavlink2.POSITION_TARGET_TYPEMASK_Z_IGNORE
    | mavlink2.POSITION_TARGET_TYPEMASK_AX_IGNORE
    | mavlink2.POSITION_TARGET_TYPEMASK_AY_IGNORE
    | mavlink2.POSITION_TARGET_TYPEMASK_AZ_IGNORE
    | mavlink2.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
)
assert TYPE_MASK_VELOCITY_YAW == 0x09C7

#: ArduCopter flight-mode numbers (custom_mode of HEARTBEAT).
ARDUCOPTER_MODES: dict[str, int] = {
    "STABILIZE": 0,
    "ACRO": 1,
    "ALT_HOLD": 2,
    "AUTO": 3,
    "GUIDED": 4,
    "LOITER": 5,
    "RTL": 6,
    "CIRCLE": 7,
    "LAND": 9,
    "BRAKE": 17,
}
#: PX4 (main_mode, sub_mode); custom_mode = main << 16 | sub << 24.
PX4_MODES: dict[str, tuple[int, int]] = {
    "MANUAL": (1, 0),
    "ALTCTL": (2, 0),
    "POSCTL": (3, 0),
    "AUTO.READY": (4, 1),
    "AUTO.TAKEOFF": (4, 2),
    "AUTO.LOITER": (4, 3),
    "AUTO.MISSION": (4, 4),
    "AUTO.RTL": (4, 5),
    "AUTO.LAND": (4, 6),
    "ACRO": (5, 0),
    "OFFBOARD": (6, 0),
    "STABILIZED": (7, 0),
}

#: Telemetry requested from the autopilot (message id -> rate in Hz, scaled by config).
STREAMS: tuple[tuple[int, float], ...] = (
    (mavlink2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 1.0),
    (mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 0.2),
    (mavlink2.MAVLINK_MSG_ID_ATTITUDE, 0.2),
    (mavlink2.MAVLINK_MSG_ID_GPS_RAW_INT, 0.2),
    (mavlink2.MAVLINK_MSG_ID_SYS_STATUS, 0.2),
    (mavlink2.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, 0.2),
    (mavlink2.MAVLINK_MSG_ID_HOME_POSITION, 0.1),
    (mavlink2.MAVLINK_MSG_ID_EKF_STATUS_REPORT, 0.2),  # ArduPilot only (PX4 ignores it)
)


class MavlinkError(EncircleError):
    """The autopilot link failed, timed out, or refused a command."""


class Autopilot(Enum):
    """Which flight stack is on the other side (from the HEARTBEAT's autopilot field)."""

    ARDUPILOT = "ardupilot"
    PX4 = "px4"


def px4_custom_mode(main: int, sub: int) -> int:
    """PX4's custom_mode word from its main and sub mode numbers."""
    return (main << 16) | (sub << 24)


def decode_mode(autopilot: Autopilot | None, custom_mode: int) -> str:
    """The mode name of a HEARTBEAT custom_mode (``"UNKNOWN(n)"`` when unknown)."""
    if autopilot is Autopilot.PX4:
        main, sub = (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF
        for name, (m, s) in PX4_MODES.items():
            if m == main and (s == sub or (s == 0 and main != 4)):
                return name
        return f"UNKNOWN({main}.{sub})"
    for name, num in ARDUCOPTER_MODES.items():
        if num == custom_mode:
            return name
    return f"UNKNOWN({custom_mode})"


@dataclass(frozen=True)
class MavlinkConfig:
    """How to reach the autopilot.

    url: a pymavlink connection string (``udpin:0.0.0.0:14550`` to listen for a SITL or a
    telemetry router that sends to us, ``udpout:HOST:PORT``, ``tcp:HOST:5760``,
    ``/dev/ttyACM0`` with ``baud``).  source_system/source_component: our own MAVLink ids
    (245, as MAVSDK, so as not to collide with a ground station's 255;
    191 = MAV_COMP_ID_ONBOARD_COMPUTER).  signing_key: 32-byte MAVLink 2 signing key, or
    None for unsigned.  stream_rate_hz: rate of position and attitude telemetry.
    link_timeout_s: the autopilot counts as lost after this long without a message.
    """

    url: str
    baud: int = 57600
    source_system: int = 245
    source_component: int = 191
    target_system: int | None = None
    reference: Reference | None = None
    signing_key: bytes | None = None
    signing_link_id: int = 1
    stream_rate_hz: float = 10.0
    link_timeout_s: float = 2.0
    heartbeat_period_s: float = 1.0

    def __post_init__(self) -> None:
        if self.signing_key is not None and len(self.signing_key) != 32:
            raise MavlinkError("a MAVLink 2 signing key has 32 bytes")
        if not self.stream_rate_hz > 0:
            raise MavlinkError("stream_rate_hz must be > 0")


@dataclass
class Telemetry:
    """Latest state read from the autopilot (None / NaN until first received).

    lat_deg, lon_deg, alt_m: WGS84 position, altitude AMSL (m); relative_alt_m: height
    above home (m); gps_alt_m: the GNSS receiver's own altitude AMSL (m, GPS_RAW_INT; NaN
    without a 3D fix); velocity_ned: (3,) m/s; local_ned: (3,) m from the EKF origin;
    attitude_rad: (roll, pitch, yaw) rad; times are the host's monotonic clock (s).
    """

    autopilot: Autopilot | None = None
    system_id: int | None = None
    component_id: int | None = None
    armed: bool = False
    mode: str = "UNKNOWN"
    custom_mode: int = 0
    system_status: int = 0
    lat_deg: float = math.nan
    lon_deg: float = math.nan
    alt_m: float = math.nan
    relative_alt_m: float = math.nan
    velocity_ned: NDArray[np.float64] = field(default_factory=lambda: np.full(3, np.nan))
    local_ned: NDArray[np.float64] = field(default_factory=lambda: np.full(3, np.nan))
    attitude_rad: NDArray[np.float64] = field(default_factory=lambda: np.full(3, np.nan))
    gps_fix_type: int = 0
    gps_alt_m: float = math.nan
    satellites: int = 0
    ekf_flags: int | None = None
    home_received: bool = False
    home: tuple[float, float, float] | None = None  # lat_deg, lon_deg, alt_m (AMSL)
    landed_state: int = 0
    battery_remaining_pct: int = -1
    last_heartbeat_s: float = -math.inf
    last_message_s: float = -math.inf
    last_position_s: float = -math.inf
    messages: int = 0
    bad_data: int = 0
    null_positions: int = 0  # GLOBAL_POSITION_INT at lat = lon = 0 (no position yet)
    untrusted_positions: int = 0  # GLOBAL_POSITION_INT without a trusted fix (not a fix)
    gps_seen: bool = False  # a GPS_RAW_INT has been received


_EKF_POS_OK = mavlink2.EKF_ATTITUDE | mavlink2.EKF_VELOCITY_HORIZ | mavlink2.EKF_POS_HORIZ_ABS


class MavlinkVehicle(Vehicle):
    """One autopilot over one MAVLink connection (non-blocking; see module docstring).

    Also implements :class:`encircle.vehicle.base.Vehicle` (``state``, ``send``, ``arm``,
    ``takeoff``, ``land``): positions relative to ``MavlinkConfig.reference`` (the
    mission's C), or to the autopilot's home when no reference is given.
    """

    def __init__(self, config: MavlinkConfig, clock: Callable[[], float] = time.monotonic) -> None:
        self.config = config
        self.clock = clock
        self.telemetry = Telemetry()
        self.acks: dict[int, int] = {}
        self.statustexts: list[str] = []
        self._conn: Any = None
        self._last_hb_sent = -math.inf
        self._boot = clock()
        self.setpoints_sent = 0
        #: the last velocity setpoint sent (3,) m/s NED (NaN before the first)
        self.last_setpoint_ned: NDArray[np.float64] = np.full(3, np.nan)
        self._last_state_fix = -math.inf
        self._pending: int | None = None  # the command of the latest request
        self._pending_what = ""
        self._refused: str | None = None
        self._frame: NedFrame | None = None  # the NED frame of the latest reference

    # -- connection ------------------------------------------------------------------
    def connect(self) -> None:
        """Open the connection (does not wait for anything)."""
        try:
            self._conn = mavutil.mavlink_connection(
                self.config.url,
                baud=self.config.baud,
                source_system=self.config.source_system,
                source_component=self.config.source_component,
                dialect="ardupilotmega",
                autoreconnect=True,
            )
        except (OSError, ValueError) as exc:
            raise MavlinkError(
                f"cannot open MAVLink connection {self.config.url!r}: {exc}"
            ) from None
        if self.config.signing_key is not None:
            self._conn.setup_signing(
                self.config.signing_key,
                sign_outgoing=True,
                allow_unsigned_callback=None,
                link_id=self.config.signing_link_id,
            )

    def close(self) -> None:
        """Close the connection (idempotent)."""
        if self._conn is not None:
            self._conn.close()
            self._conn = None

    @property
    def mav(self) -> Any:
        """The pymavlink MAVLink encoder of this connection."""
        if self._conn is None:
            raise MavlinkError("not connected; call connect() first")
        return self._conn.mav

    @property
    def signing_counters(self) -> dict[str, int]:
        """pymavlink's signature counters (good, bad, rejected unsigned)."""
        s = self.mav.signing
        return {"goodsig": s.goodsig_count, "badsig": s.badsig_count, "reject": s.reject_count}

    def fileno(self) -> int:
        """File descriptor to wait on (select / asyncio add_reader)."""
        return int(self._conn.fd) if self._conn is not None else -1

    @property
    def target(self) -> tuple[int, int]:
        """(system id, component id) of the autopilot."""
        t = self.telemetry
        return (t.system_id or 1, t.component_id or 1)

    def link_alive(self, now: float | None = None) -> bool:
        """True while messages from the autopilot arrive within ``link_timeout_s``."""
        now = self.clock() if now is None else now
        return now - self.telemetry.last_message_s <= self.config.link_timeout_s

    # -- receiving -------------------------------------------------------------------
    def poll(self, max_messages: int = 500) -> int:
        """Read and process every pending message; send our heartbeat when due.

        Returns the number of messages processed (bounded by ``max_messages``).
        """
        if self._conn is None:
            return 0
        now = self.clock()
        if now - self._last_hb_sent >= self.config.heartbeat_period_s:
            self._send_heartbeat(now)
        count = 0
        for _ in range(max_messages):
            try:
                msg = self._conn.recv_msg()
            except (OSError, ValueError):
                break
            if msg is None:
                # nothing complete pending; more datagrams (if any) wake the reader / the
                # select of wait_for again (level-triggered), so there is no need to spin
                break
            count += 1
            self._handle(msg, now)
        return count

    def _send_heartbeat(self, now: float) -> None:
        self._last_hb_sent = now
        self.mav.heartbeat_send(
            mavlink2.MAV_TYPE_ONBOARD_CONTROLLER,
            mavlink2.MAV_AUTOPILOT_INVALID,
            0,
            0,
            mavlink2.MAV_STATE_ACTIVE,
        )

    def _handle(self, msg: Any, now: float) -> None:
        mtype = msg.get_type()
        t = self.telemetry
        if mtype == "BAD_DATA":
            t.bad_data += 1
            return
        src_sys, src_comp = msg.get_srcSystem(), msg.get_srcComponent()
        if mtype == "HEARTBEAT":
            if msg.type in (mavlink2.MAV_TYPE_GCS, mavlink2.MAV_TYPE_ONBOARD_CONTROLLER):
                return
            if msg.autopilot == mavlink2.MAV_AUTOPILOT_INVALID:
                return
            if self.config.target_system is not None and src_sys != self.config.target_system:
                return
            if t.system_id is None:
                t.system_id, t.component_id = src_sys, src_comp
            if src_sys != t.system_id:
                return
            t.autopilot = (
                Autopilot.PX4
                if msg.autopilot == mavlink2.MAV_AUTOPILOT_PX4
                else (Autopilot.ARDUPILOT)
            )
            t.armed = bool(msg.base_mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED)
            t.custom_mode = int(msg.custom_mode)
            t.mode = decode_mode(t.autopilot, t.custom_mode)
            t.system_status = int(msg.system_status)
            t.last_heartbeat_s = now
            t.last_message_s = now
            t.messages += 1
            return
        if t.system_id is None or src_sys != t.system_id:
            return
        t.last_message_s = now
        t.messages += 1
        if mtype == "GLOBAL_POSITION_INT":
            if msg.lat == 0 and msg.lon == 0:
                # ArduPilot streams zeros until its EKF has an origin: no position (not a
                # fix at 0°N 0°E, which would read as implausible)
                t.null_positions += 1
                return
            t.lat_deg = msg.lat * 1e-7
            t.lon_deg = msg.lon * 1e-7
            t.alt_m = msg.alt * 1e-3
            t.relative_alt_m = msg.relative_alt * 1e-3
            t.velocity_ned = np.array([msg.vx, msg.vy, msg.vz], dtype=np.float64) * 1e-2
            if self.fix_trusted():
                t.last_position_s = now
            else:
                # ArduCopter dead-reckons on after losing GNSS: a position, but not a fix
                # to fly a formation on (the core holds once no fix came for its timeout)
                t.untrusted_positions += 1
        elif mtype == "LOCAL_POSITION_NED":
            t.local_ned = np.array([msg.x, msg.y, msg.z], dtype=np.float64)
        elif mtype == "ATTITUDE":
            t.attitude_rad = np.array([msg.roll, msg.pitch, msg.yaw], dtype=np.float64)
        elif mtype == "GPS_RAW_INT":
            t.gps_fix_type = int(msg.fix_type)
            t.gps_alt_m = msg.alt * 1e-3 if t.gps_fix_type >= 3 else math.nan
            t.gps_seen = True
            t.satellites = int(msg.satellites_visible)
        elif mtype == "EKF_STATUS_REPORT":
            t.ekf_flags = int(msg.flags)
        elif mtype == "HOME_POSITION":
            t.home_received = True
            t.home = (msg.latitude * 1e-7, msg.longitude * 1e-7, msg.altitude * 1e-3)
        elif mtype == "EXTENDED_SYS_STATE":
            t.landed_state = int(msg.landed_state)
        elif mtype == "SYS_STATUS":
            t.battery_remaining_pct = int(msg.battery_remaining)
        elif mtype == "COMMAND_ACK":
            cmd, result = int(msg.command), int(msg.result)
            self.acks[cmd] = result
            if cmd == self._pending and result not in (
                mavlink2.MAV_RESULT_ACCEPTED,
                mavlink2.MAV_RESULT_IN_PROGRESS,
            ):
                hint = f"; autopilot says: {self.statustexts[-3:]}" if self.statustexts else ""
                self._refused = f"{self._pending_what} refused (MAV_RESULT {result}){hint}"
        elif mtype == "STATUSTEXT":
            self.statustexts.append(str(msg.text))
            del self.statustexts[:-50]

    # -- waits ---------------------------------------------------------------------
    def fix_trusted(self) -> bool:
        """The latest GPS_RAW_INT says 3D fix or better (none heard yet: trusted) and, on
        ArduPilot, the EKF reports an absolute horizontal position."""
        t = self.telemetry
        if t.gps_seen and t.gps_fix_type < 3:
            return False
        return t.ekf_flags is None or (t.ekf_flags & _EKF_POS_OK) == _EKF_POS_OK

    def position_fix_ok(self) -> bool:
        """3D GPS fix, a global position, home set and (ArduPilot) EKF absolute position."""
        t = self.telemetry
        if t.gps_fix_type < 3 or not math.isfinite(t.lat_deg) or not t.home_received:
            return False
        return self.fix_trusted()

    def command_nowait(self, command: int, *params: float) -> None:
        """COMMAND_LONG without waiting (for use from an event loop)."""
        p = [float(x) for x in params] + [0.0] * (7 - len(params))
        sysid, compid = self.target
        self.acks.pop(command, None)
        self.mav.command_long_send(sysid, compid, command, 0, *p)

    # -- telemetry streams -----------------------------------------------------------
    def request_streams(self) -> None:
        """Ask for position/attitude at ``stream_rate_hz`` (SET_MESSAGE_INTERVAL).

        ArduPilot also gets the legacy REQUEST_DATA_STREAM (its SRx_ rates), which older
        firmware and MAVProxy setups still rely on.
        """
        sysid, compid = self.target
        if self.telemetry.autopilot is not Autopilot.PX4:
            # legacy group rates first; the per-message intervals below then override them
            rate = max(1, round(self.config.stream_rate_hz))
            for stream in (
                mavlink2.MAV_DATA_STREAM_POSITION,
                mavlink2.MAV_DATA_STREAM_EXTRA1,
                mavlink2.MAV_DATA_STREAM_EXTENDED_STATUS,
            ):
                self.mav.request_data_stream_send(sysid, compid, stream, rate, 1)
        for msg_id, scale in STREAMS:
            interval_us = 1e6 / (self.config.stream_rate_hz * scale)
            self.mav.command_long_send(
                sysid,
                compid,
                mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL,
                0,
                msg_id,
                interval_us,
                0,
                0,
                0,
                0,
                0,
            )

    # -- modes, arming, takeoff, landing ---------------------------------------------
    def mode_params(self, name: str) -> tuple[float, float, float]:
        """MAV_CMD_DO_SET_MODE params 1-3 for a mode name of this flight stack."""
        if self.telemetry.autopilot is Autopilot.PX4:
            if name not in PX4_MODES:
                raise MavlinkError(f"unknown PX4 mode {name!r}")
            main, sub = PX4_MODES[name]
            return (mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, main, sub)
        if name not in ARDUCOPTER_MODES:
            raise MavlinkError(f"unknown ArduCopter mode {name!r}")
        return (mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, ARDUCOPTER_MODES[name], 0)

    def mode_name(self, mode: Mode | str) -> str:
        """This flight stack's name of a generic mode (a :class:`Mode` or its value)."""
        generic = Mode(mode)
        px4 = self.telemetry.autopilot is Autopilot.PX4
        table = {
            Mode.READY: "AUTO.LOITER" if px4 else "GUIDED",
            Mode.GUIDED: "OFFBOARD" if px4 else "GUIDED",
            Mode.LAND: "AUTO.LAND" if px4 else "LAND",
            Mode.RTL: "AUTO.RTL" if px4 else "RTL",
            Mode.HOLD: "AUTO.LOITER" if px4 else "BRAKE",
        }
        return table[generic]

    def _request(self, command: int, what: str, *params: float) -> None:
        self._pending, self._pending_what, self._refused = command, what, None
        self.command_nowait(command, *params)

    def set_mode(self, mode: Mode | str) -> None:
        """Request a generic mode (MAV_CMD_DO_SET_MODE with the flight stack's custom mode)."""
        name = self.mode_name(mode)
        self._request(mavlink2.MAV_CMD_DO_SET_MODE, f"mode {name}", *self.mode_params(name))

    def arm(self) -> None:
        """Request arming: MAV_CMD_COMPONENT_ARM_DISARM(1)."""
        self._request(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, "arming", 1)

    def disarm(self) -> None:
        """Request disarming (only accepted by the autopilot on the ground)."""
        self._request(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, "disarming", 0)

    def takeoff(self, height_m: float) -> None:
        """Request MAV_CMD_NAV_TAKEOFF to ``height_m`` above home (armed, in Mode.READY).

        ArduPilot takes param7 as altitude relative to home; PX4 takes it AMSL (NaN
        lat/lon = here), so home altitude is added for PX4.
        """
        t = self.telemetry
        if t.autopilot is Autopilot.PX4:
            home_alt = t.alt_m - (t.relative_alt_m if math.isfinite(t.relative_alt_m) else 0.0)
            params = (-1, 0, 0, math.nan, math.nan, math.nan, home_alt + height_m)
        else:
            params = (0, 0, 0, 0, 0, 0, height_m)
        self._request(mavlink2.MAV_CMD_NAV_TAKEOFF, "take-off", *params)

    def send_velocity(self, velocity_ned: NDArray[np.float64], yaw_rad: float) -> None:
        """SET_POSITION_TARGET_LOCAL_NED: velocity (3,) m/s NED and absolute yaw (rad).

        Must be repeated at >= 10 Hz: ArduPilot stops after GUID_TIMEOUT (3 s) without
        one, PX4 leaves OFFBOARD below 2 Hz (COM_OF_LOSS_T).
        """
        v = np.asarray(velocity_ned, dtype=np.float64).reshape(3)
        if not (np.all(np.isfinite(v)) and math.isfinite(yaw_rad)):
            raise MavlinkError("velocity setpoint must be finite")
        sysid, compid = self.target
        boot_ms = int((self.clock() - self._boot) * 1000) & 0xFFFFFFFF
        self.mav.set_position_target_local_ned_send(
            boot_ms,
            sysid,
            compid,
            mavlink2.MAV_FRAME_LOCAL_NED,
            TYPE_MASK_VELOCITY_YAW,
            0.0,
            0.0,
            0.0,
            float(v[0]),
            float(v[1]),
            float(v[2]),
            0.0,
            0.0,
            0.0,
            float(yaw_rad),
            0.0,
        )
        self.setpoints_sent += 1
        self.last_setpoint_ned = v

    def hold(self) -> None:
        """Zero velocity at the current yaw (hover in place)."""
        yaw = float(self.telemetry.attitude_rad[2])
        self.send_velocity(np.zeros(3), yaw if math.isfinite(yaw) else 0.0)

    # -- the Vehicle interface ---------------------------------------------------------
    def state(self) -> VehicleState:
        """Latest telemetry as a :class:`VehicleState` (never blocks; polls first).

        ``position_ned`` (3,) m relative to ``config.reference`` (else home; NaN before a
        fix); ``fresh_fix`` is True when GLOBAL_POSITION_INT arrived since the last call;
        ``gnss_down_m``: ``position_ned``'s down moved by the GNSS altitude's difference
        from the estimate's (GPS_RAW_INT against GLOBAL_POSITION_INT; NaN without both).
        """
        self.poll()
        t = self.telemetry
        ref = self.config.reference
        if ref is None and t.home is not None:
            ref = Reference(*t.home)
        if ref is not None and math.isfinite(t.lat_deg):
            frame = self._frame
            if frame is None or frame.reference != ref:
                self._frame = frame = NedFrame(ref)
            pos = np.array(frame.to_ned(t.lat_deg, t.lon_deg, t.alt_m), dtype=np.float64)
        else:
            pos = np.full(3, np.nan)
        fresh = t.last_position_s > self._last_state_fix
        self._last_state_fix = t.last_position_s
        if t.landed_state:
            in_air = t.landed_state in (
                mavlink2.MAV_LANDED_STATE_IN_AIR,
                mavlink2.MAV_LANDED_STATE_TAKEOFF,
                mavlink2.MAV_LANDED_STATE_LANDING,
            )
        else:
            in_air = t.armed and t.relative_alt_m > 0.5
        battery = float(t.battery_remaining_pct) if t.battery_remaining_pct >= 0 else None
        return VehicleState(
            time_s=self.clock(),
            position_ned=pos,
            velocity_ned=t.velocity_ned.copy(),
            attitude_rad=t.attitude_rad.copy(),
            armed=t.armed,
            in_air=bool(in_air),
            fresh_fix=fresh,
            mode=t.mode,
            height_m=t.relative_alt_m,
            link_ok=self.link_alive(),
            battery_pct=battery,
            refused=self._refused,
            gnss_down_m=float(pos[2] + (t.alt_m - t.gps_alt_m)),
        )

    def send(self, command: Command) -> None:
        """A velocity setpoint (attitude setpoints are not supported over this backend)."""
        if not isinstance(command, VelocitySetpoint):
            raise NotImplementedError("the MAVLink backend takes velocity setpoints only")
        self.send_velocity(np.asarray(command.velocity_ned, dtype=np.float64), command.yaw_rad)

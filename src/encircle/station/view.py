"""What the station knows of the fleet: per-drone and fleet state, alarms (sans-IO).

:class:`FleetView` is fed every authenticated payload the observer receives
(:meth:`FleetView.receive`) and produces the JSON document of ``GET /api/state``
(:meth:`FleetView.snapshot`).  It owns no socket and no clock: the host passes ``now``
(monotonic seconds) and ``wall`` (seconds since the Unix epoch).

Frames: a drone broadcasts its position in metres NED relative to the reference point C
of the mission it started with (epoch 0); the drone core keeps that frame when a pose
moves C.  The agent before the drone core re-based its positions on the C of each pose it
adopted; :meth:`FleetView.frame_reference` tells the two apart.  The view converts every
position to WGS84, then to NED relative to the station's current C, and measures each
drone's error against the target of its slot in the mission of its own epoch.
A drone's epoch is the higher of the ``mission_epoch`` of its state and the epochs of the
poses it re-broadcasts (drones re-broadcast the latest pose they adopted), so the view
works with drones that do not fill the state's epoch field.  Poses and whole-mission
updates sent by another operator are learnt too (the next command goes above them).
"""

from __future__ import annotations

import collections
import datetime as dt
import enum
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from encircle.errors import EncircleError, ProtocolError
from encircle.geo import Reference, geodetic_to_ned, ned_to_geodetic
from encircle.mission import Mission
from encircle.protocol.commands import MissionAdopted, MissionReassembler
from encircle.protocol.messages import (
    BeatMessage,
    ClaimMessage,
    CommandMessage,
    DynamicMessage,
    DynamicType,
    Failsafe,
    FlightPhase,
    FullMessage,
    LeaveMessage,
    MissionChunkMessage,
    PoseMessage,
    StateMessage,
    decode,
)
from encircle.shapes import Pose
from encircle.shapes.targets import slot_targets

FloatArray = NDArray[np.float64]

#: A drone silent for longer than this (s) is shown as stale.
STALE_S = 3.0
#: A stale drone silent for longer than this (s) is dropped from the view.
FORGET_S = 120.0
#: Trail length (points, one per TRAIL_PERIOD_S).
TRAIL_POINTS = 30
TRAIL_PERIOD_S = 1.0
#: Formation tolerance (m) and how long the fleet may take to reach it after a change (s).
FORMATION_TOLERANCE_M = 1.0
FORMATION_TIMEOUT_S = 60.0
#: Rejected datagrams counted over this window (s) for the "rising" alarm.
REJECT_WINDOW_S = 10.0
#: Senders remembered at most (the stalest is forgotten beyond it).
MAX_DRONES = 4096
#: Missions remembered by epoch (the drones may fly older epochs for a while).
MAX_EPOCHS = 32


_DRONE_KINDS = (StateMessage, ClaimMessage, FullMessage, BeatMessage, LeaveMessage, DynamicMessage)


class Health(enum.Enum):
    """Colour class of a drone on the map."""

    HEALTHY = "healthy"
    STALE = "stale"
    FAILSAFE = "failsafe"
    DEPARTED = "departed"


def iso(wall_s: float) -> str:
    """ISO 8601 UTC timestamp (milliseconds) of a wall-clock time (s since the epoch)."""
    t = dt.datetime.fromtimestamp(wall_s, tz=dt.UTC)
    return t.isoformat(timespec="milliseconds").replace("+00:00", "Z")


def mission_with_pose(mission: Mission, msg: PoseMessage) -> Mission:
    """``mission`` under the pose and reference of ``msg`` (raises on invalid values)."""
    pose = Pose(msg.scale, msg.rotation_rad, msg.tilt_axis, msg.tilt_angle_rad)
    ref = Reference(msg.lat_deg, msg.lon_deg, msg.alt_m)
    return Mission(ref, mission.shape.with_pose(pose), mission.source)


@dataclass
class DroneRecord:
    """The latest of one drone (keyed by its per-boot nonce)."""

    nonce: bytes
    first_s: float
    heard_s: float
    heard_wall: float
    state_s: float = -math.inf
    position_ned: tuple[float, float, float] | None = None  # m, relative to its epoch's C
    velocity_ned: tuple[float, float, float] = (0.0, 0.0, 0.0)
    slot: int | None = None
    fleet_size: int | None = None
    state_epoch: int = 0
    pose_epoch: int = 0
    phase: FlightPhase = FlightPhase.UNKNOWN
    failsafe: Failsafe = Failsafe.NONE
    battery_pct: int | None = None
    yaw_rad: float | None = None
    departed: bool = False
    trail: collections.deque[tuple[float, float]] = field(
        default_factory=lambda: collections.deque(maxlen=TRAIL_POINTS)
    )
    trail_s: float = -math.inf

    @property
    def epoch(self) -> int:
        """The mission epoch the drone flies (state field or re-broadcast pose)."""
        return max(self.state_epoch, self.pose_epoch)


@dataclass
class FleetView:
    """The station's picture of the fleet, built only from authenticated datagrams.

    Parameters
    ----------
    mission:
        The mission the fleet started with (epoch 0).
    """

    mission: Mission
    epoch: int = 0  # the station's current (commanded or learnt) mission epoch
    command_epoch: int = 0
    last_command: str | None = None
    drones: dict[bytes, DroneRecord] = field(default_factory=dict)
    missions: dict[int, Mission] = field(default_factory=dict)
    accepted: int = 0
    decode_errors: int = 0
    invalid_poses: int = 0
    changed_s: float = 0.0
    _arrivals: collections.deque[float] = field(
        default_factory=lambda: collections.deque(maxlen=20000)
    )
    _reassembler: MissionReassembler = field(default_factory=MissionReassembler, repr=False)
    _rejects: collections.deque[tuple[float, int]] = field(
        default_factory=lambda: collections.deque(maxlen=256)
    )

    def __post_init__(self) -> None:
        self.missions.setdefault(0, self.mission)

    # ------------------------------------------------------------------ input
    def max_epoch_seen(self) -> int:
        """The highest epoch of anything heard or sent (the next command goes above)."""
        seen = [d.epoch for d in self.drones.values()]
        return max([self.epoch, self.command_epoch, *seen])

    def adopt(self, epoch: int, mission: Mission, now: float) -> None:
        """The station commands ``mission`` at ``epoch`` (a pose or a whole mission)."""
        self.missions[epoch] = mission
        self._reassembler.advance(epoch)
        if epoch >= self.epoch:
            self.epoch = epoch
            self.mission = mission
            self.changed_s = now
        while len(self.missions) > MAX_EPOCHS:  # epoch 0 (the frame) always stays
            del self.missions[min(k for k in self.missions if k > 0)]

    def receive(self, nonce: bytes, payload: bytes, now: float, wall: float) -> None:
        """One authenticated payload of sender ``nonce`` (never raises on its content)."""
        self.accepted += 1
        self._arrivals.append(now)
        try:
            msg = decode(payload)
        except ProtocolError:
            self.decode_errors += 1
            return
        if isinstance(msg, MissionChunkMessage):
            # another operator's (or a drone's re-broadcast) mission update: learn it
            out = self._reassembler.feed(msg, now)
            if isinstance(out, MissionAdopted) and out.epoch > self.epoch:
                self.adopt(out.epoch, out.mission, now)
            return
        if isinstance(msg, CommandMessage):  # another operator's: our next epoch goes above
            self.command_epoch = max(self.command_epoch, int(msg.epoch))
            return
        rec = self.drones.get(nonce)
        is_drone_kind = isinstance(msg, _DRONE_KINDS)
        if rec is None:
            if not is_drone_kind:
                # another operator's pose: learn the epoch, not a drone
                if isinstance(msg, PoseMessage):
                    self._learn_pose(msg, now)
                return
            if len(self.drones) >= MAX_DRONES:  # a flood of senders: forget the stalest
                del self.drones[min(self.drones, key=lambda k: self.drones[k].heard_s)]
            rec = DroneRecord(nonce, now, now, wall)
            self.drones[nonce] = rec
        rec.heard_s, rec.heard_wall = now, wall
        if isinstance(msg, StateMessage):
            self._on_state(rec, msg, now)
        elif isinstance(msg, LeaveMessage) or (
            isinstance(msg, DynamicMessage) and msg.type is DynamicType.LEAVE
        ):
            rec.departed = True
        elif isinstance(msg, PoseMessage):
            if self._learn_pose(msg, now):
                rec.pose_epoch = max(rec.pose_epoch, int(msg.epoch))
        else:
            rec.departed = False

    def _learn_pose(self, msg: PoseMessage, now: float) -> bool:
        e = int(msg.epoch)
        if e in self.missions:
            return True
        base = self.missions[max(k for k in self.missions if k < e)] if e > 0 else None
        if base is None:
            return False
        try:
            mission = mission_with_pose(base, msg)
        except (EncircleError, ValueError, TypeError):
            self.invalid_poses += 1
            return False
        self.adopt(e, mission, now)
        return True

    def _on_state(self, rec: DroneRecord, msg: StateMessage, now: float) -> None:
        rec.state_s = now
        rec.position_ned = msg.position_ned
        rec.velocity_ned = msg.velocity_ned
        rec.slot, rec.fleet_size = msg.slot, msg.fleet_size
        rec.state_epoch = max(rec.state_epoch, msg.mission_epoch)
        rec.phase, rec.failsafe, rec.battery_pct = msg.phase, msg.failsafe, msg.battery_pct
        rec.yaw_rad = msg.yaw_rad
        rec.departed = False
        if now - rec.trail_s >= TRAIL_PERIOD_S:
            lat, lon, _ = self.geodetic(rec)
            rec.trail.append((lat, lon))
            rec.trail_s = now

    def note_rejected(self, total: int, now: float) -> None:
        """The transport's running count of rejected datagrams (for the rising alarm)."""
        if not self._rejects or self._rejects[-1][1] != total:
            self._rejects.append((now, total))

    # ------------------------------------------------------------------ geometry
    def mission_of(self, epoch: int) -> Mission:
        """The mission of ``epoch`` (the newest known one at or below it)."""
        if epoch in self.missions:
            return self.missions[epoch]
        lower = [k for k in self.missions if k <= epoch]
        return self.missions[max(lower)] if lower else self.mission

    def frame_reference(self, rec: DroneRecord) -> Reference:
        """The point C that a drone's broadcast positions are relative to.

        A drone that fills the state's ``mission_epoch`` (the drone core) keeps the frame
        of the mission it started with (epoch 0) whatever the poses do; a drone whose epoch
        is known only from its pose re-broadcasts (the agent before the drone core)
        re-bases its positions on the C of the epoch it flies.  At epoch 0 both agree.
        """
        if rec.state_epoch > 0 or rec.epoch == 0:
            return self.missions[0].reference
        return self.mission_of(rec.epoch).reference

    def geodetic(self, rec: DroneRecord) -> tuple[float, float, float]:
        """WGS84 (lat_deg, lon_deg, alt_m) of a drone's last position."""
        assert rec.position_ned is not None
        ref = self.frame_reference(rec)
        lat, lon, alt = ned_to_geodetic(np.asarray(rec.position_ned, dtype=np.float64), ref)
        return float(lat), float(lon), float(alt)

    def target_ned(self, mission: Mission, slot: int, size: int) -> FloatArray:
        """Target (3,) m NED (relative to the mission's C) of ``slot`` in a fleet of ``size``."""
        return slot_target_ned(mission, slot, size)

    def curve(self, points: int = 180) -> list[list[float]]:
        """The current shape curve as ``points`` [lat, lon, alt] triples."""
        beta = np.linspace(0.0, 2.0 * math.pi, points, endpoint=False)
        ned = self.mission.shape.points_ned(beta)
        lat, lon, alt = ned_to_geodetic(ned, self.mission.reference)
        return np.column_stack([lat, lon, alt]).tolist()  # type: ignore[no-any-return]

    # ------------------------------------------------------------------ output
    def live(self, now: float) -> list[DroneRecord]:
        """Drones heard within STALE_S that did not announce their departure."""
        return [
            d
            for d in self.drones.values()
            if not d.departed and now - d.heard_s <= STALE_S and d.position_ned is not None
        ]

    def _forget(self, now: float) -> None:
        for k in [k for k, d in self.drones.items() if now - d.heard_s > FORGET_S]:
            del self.drones[k]

    def snapshot(self, now: float, wall: float, transport: dict[str, Any]) -> dict[str, Any]:
        """The document of ``GET /api/state`` (see docs/station.md for every key)."""
        self._forget(now)
        while self._arrivals and now - self._arrivals[0] > 5.0:
            self._arrivals.popleft()
        ref = self.mission.reference
        drones: list[dict[str, Any]] = []
        live = self.live(now)
        errors: list[float] = []
        positions: list[FloatArray] = []
        alarms: list[dict[str, Any]] = []
        sizes = collections.Counter(d.fleet_size for d in live if d.fleet_size)
        n_display = sizes.most_common(1)[0][0] if sizes else len(live)
        for rec in sorted(
            self.drones.values(), key=lambda d: (d.slot is None, d.slot or 0, d.first_s)
        ):
            if rec.position_ned is None:
                continue
            age = now - rec.heard_s
            lat, lon, alt = self.geodetic(rec)
            ned_c = geodetic_to_ned(lat, lon, alt, ref).reshape(3)
            mission = self.mission_of(rec.epoch)
            error = None
            target = None
            if rec.slot is not None and rec.fleet_size and 0 <= rec.slot < rec.fleet_size:
                tgt = self.target_ned(mission, rec.slot, rec.fleet_size)
                here = geodetic_to_ned(lat, lon, alt, mission.reference).reshape(3)
                error = float(np.linalg.norm(here - tgt))
                tlat, tlon, talt = ned_to_geodetic(tgt, mission.reference)
                target = {"lat": float(tlat), "lon": float(tlon), "alt_m": float(talt)}
            vn, ve, vd = rec.velocity_ned
            speed = math.hypot(vn, ve)
            health = Health.HEALTHY
            if rec.departed:
                health = Health.DEPARTED
            elif age > STALE_S:
                health = Health.STALE
            elif rec.failsafe is not Failsafe.NONE:
                health = Health.FAILSAFE
            if health is Health.HEALTHY:
                positions.append(ned_c)
                if error is not None:
                    errors.append(error)
            drones.append(
                {
                    "id": rec.nonce.hex(),
                    "slot": rec.slot,
                    "fleet_size": rec.fleet_size,
                    "lat": lat,
                    "lon": lon,
                    "alt_m": alt,
                    "ned_m": [float(v) for v in ned_c],
                    "velocity_ned_ms": [vn, ve, vd],
                    "speed_ms": math.sqrt(vn * vn + ve * ve + vd * vd),
                    "yaw_deg": None if rec.yaw_rad is None else math.degrees(rec.yaw_rad),
                    "course_deg": math.degrees(math.atan2(ve, vn)) % 360.0 if speed > 0.2 else None,
                    "target": target,
                    "error_m": error,
                    "epoch": rec.epoch,
                    "phase": rec.phase.name.lower(),
                    "failsafe": None
                    if rec.failsafe is Failsafe.NONE
                    else rec.failsafe.name.lower(),
                    "battery_pct": rec.battery_pct,
                    "age_s": age,
                    "last_heard": iso(rec.heard_wall),
                    "health": health.value,
                    "trail": [list(p) for p in rec.trail],
                }
            )
            if health is Health.STALE and age <= FORGET_S:
                alarms.append(
                    {
                        "kind": "drone_lost",
                        "drone": rec.nonce.hex(),
                        "slot": rec.slot,
                        "message": f"drone {_name(rec)} silent for {age:.0f} s",
                    }
                )
            elif health is Health.DEPARTED:
                alarms.append(
                    {
                        "kind": "drone_departed",
                        "drone": rec.nonce.hex(),
                        "slot": rec.slot,
                        "message": f"drone {_name(rec)} left the fleet",
                    }
                )
            elif health is Health.FAILSAFE:
                alarms.append(
                    {
                        "kind": "failsafe",
                        "drone": rec.nonce.hex(),
                        "slot": rec.slot,
                        "message": f"drone {_name(rec)} failsafe: {rec.failsafe.name.lower()}",
                    }
                )
        rms = math.sqrt(sum(e * e for e in errors) / len(errors)) if errors else None
        emax = max(errors) if errors else None
        min_sep = None
        if len(positions) >= 2:
            p = np.array(positions)
            dd = np.linalg.norm(p[:, None, :] - p[None, :, :], axis=2)
            dd[np.diag_indices(len(p))] = np.inf
            min_sep = float(dd.min())
        spacing = _spacing_error_deg(np.array(positions)) if len(positions) >= 2 else None
        if (
            live
            and emax is not None
            and emax > FORMATION_TOLERANCE_M
            and now - self.changed_s > FORMATION_TIMEOUT_S
        ):
            alarms.append(
                {
                    "kind": "formation_not_reached",
                    "message": f"formation not reached: max error {emax:.1f} m",
                }
            )
        rejected = int(transport.get("rejected", 0)) + self.decode_errors
        self.note_rejected(rejected, now)
        while self._rejects and now - self._rejects[0][0] > REJECT_WINDOW_S:
            self._rejects.popleft()
        rising = 0
        if len(self._rejects) >= 2:
            rising = self._rejects[-1][1] - self._rejects[0][1]
        if rising > 0:
            alarms.append(
                {
                    "kind": "rejected_rising",
                    "message": f"{rising} datagrams rejected in the last {REJECT_WINDOW_S:g} s",
                }
            )
        foreign = list(transport.get("foreign_fleets", []))
        if foreign:
            ids = ", ".join(f["key_id"] for f in foreign)
            alarms.append(
                {
                    "kind": "foreign_fleet",
                    "message": f"another fleet is on this group (key id {ids})",
                }
            )
        shape_targets: list[dict[str, float]] = []
        if n_display:
            pts = slot_targets(self.mission.shape, range(n_display), [n_display] * n_display)
            tl, tn, ta = ned_to_geodetic(pts, ref)
            shape_targets = [
                {"slot": k, "lat": float(a), "lon": float(b), "alt_m": float(c)}
                for k, (a, b, c) in enumerate(zip(tl, tn, ta, strict=True))
            ]
        pose = self.mission.shape.pose
        return {
            "time": iso(wall),
            "mode": "live",
            "epoch": self.epoch,
            "command_epoch": self.command_epoch,
            "last_command": self.last_command,
            "reference": {"lat": ref.lat_deg, "lon": ref.lon_deg, "alt_m": ref.alt_m},
            "pose": {
                "scale_m": pose.scale,
                "rotation_deg": math.degrees(pose.rotation_rad),
                "tilt": {
                    "axis": list(pose.tilt_axis),
                    "angle_deg": math.degrees(pose.tilt_angle_rad),
                },
            },
            "shape": {
                "source": _jsonable_source(self.mission.source),
                "curve": self.curve(),
                "targets": shape_targets,
            },
            "fleet": {
                "size": len(live),
                "reported_size": n_display if sizes else None,
                "formation_rms_m": rms,
                "formation_max_m": emax,
                "spacing_error_deg": spacing,
                "min_separation_m": min_sep,
                "messages_per_s": len(self._arrivals) / 5.0,
                "accepted": self.accepted,
                "rejected": rejected,
                "rejected_by_reason": {
                    **transport.get("rejected_by_reason", {}),
                    "undecodable": self.decode_errors,
                },
                "adopted": sum(1 for d in live if d.epoch >= self.epoch),
                "foreign_fleets": foreign,
            },
            "drones": drones,
            "alarms": alarms,
        }


def slot_target_ned(mission: Mission, slot: int, size: int) -> FloatArray:
    """Target (3,) m NED relative to the mission's C of ``slot`` in a fleet of ``size``.

    :func:`encircle.shapes.targets.slot_targets`, the drones' own mapping (no
    border-following offset, no height floor).
    """
    from encircle.shapes.targets import slot_targets

    out: FloatArray = slot_targets(mission.shape, [slot], [size])[0]
    return out


def _name(rec: DroneRecord) -> str:
    return f"slot {rec.slot}" if rec.slot is not None else rec.nonce.hex()[:6]


def _jsonable_source(source: dict[str, Any]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in source.items():
        if isinstance(v, str | int | float | bool) or v is None:
            out[str(k)] = v
    return out


def _spacing_error_deg(ned: FloatArray) -> float:
    """Largest deviation (deg) of the bearing gaps between drones from 360°/N."""
    beta = np.sort(np.arctan2(ned[:, 1], ned[:, 0]) % (2.0 * math.pi))
    gaps = np.diff(np.concatenate([beta, beta[:1] + 2.0 * math.pi]))
    return float(np.degrees(np.max(np.abs(gaps - 2.0 * math.pi / len(beta)))))

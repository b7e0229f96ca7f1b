"""Operator commands: validate the JSON of ``POST /api/command`` and build the messages.

Pure functions, no I/O.  Every problem raises :class:`CommandError` with the HTTP status
(400 malformed, 409 not possible now, 413 too large, 422 well-formed but refused) and one
clear line; nothing is sent and nothing changes when it does.

Kinds (``{"kind": ...}``):

* ``pose`` - new absolute values, each optional (missing: unchanged), in the keys of a
  scenario's pose event: ``reference = {lat, lon, alt_m}``, ``scale_m``,
  ``rotation_deg``, ``tilt = {axis: [n, e, d], angle_deg}``;
* ``mission`` - a whole new shape: ``{"builtin": NAME, "harmonics": H, "params": {..}}``,
  ``{"csv": TEXT}`` (polar samples, see ``encircle design --samples``) or
  ``{"geojson": TEXT}`` (a polygon), plus optional pose keys as above and
  ``samples`` (analysis samples, default 1000);
* ``hold`` / ``land`` / ``return`` / ``resume``, and ``follow`` with ``rate_deg_s`` (the
  border-following rate of every drone, deg/s of bearing).
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from encircle.errors import EncircleError
from encircle.geo import Reference
from encircle.mission import Mission
from encircle.protocol.commands import MAX_UPDATE_SCALE_M, check_update, mission_chunks
from encircle.protocol.messages import (
    MAX_FOLLOW_RATE_RAD_S,
    MAX_MISSION_BYTES,
    CommandKind,
    CommandMessage,
    Message,
    PoseMessage,
)
from encircle.shapes import Pose

#: Clearance (m) every target must keep above the ground.
GROUND_CLEARANCE_M = 1.0
#: Largest move of C in one command (m); a typo in lat/lon must not send the fleet away.
MAX_MOVE_M = 5000.0
#: Largest rotation a pose may carry (deg; more turns than this are a typo).
MAX_ANGLE_DEG = 3600.0
#: Largest text of a CSV or GeoJSON upload (bytes).
MAX_UPLOAD_BYTES = 512 * 1024

SIMPLE_KINDS = {
    "hold": CommandKind.HOLD,
    "land": CommandKind.LAND,
    "return": CommandKind.RETURN,
    "resume": CommandKind.RESUME,
}
KINDS = ("pose", "mission", "follow", *SIMPLE_KINDS)


class CommandError(EncircleError):
    """A command the station refuses; ``status`` is the HTTP status to answer with."""

    def __init__(self, message: str, status: int = 400) -> None:
        super().__init__(message)
        self.status = status


@dataclass(frozen=True)
class Plan:
    """What a valid command does: the messages to send and the mission it commands."""

    kind: str
    epoch: int
    messages: tuple[Message, ...]
    mission: Mission | None = None  # the new commanded mission (pose / mission kinds)


def _number(doc: Mapping[str, Any], key: str, where: str) -> float:
    v = doc[key]
    if isinstance(v, bool) or not isinstance(v, int | float):
        raise CommandError(f"{where}{key} must be a number, got {json.dumps(v)[:40]}")
    f = float(v)
    if not math.isfinite(f):
        raise CommandError(f"{where}{key} must be finite, got {v}")
    return f


def _table(doc: Mapping[str, Any], key: str, allowed: set[str]) -> Mapping[str, Any]:
    t = doc[key]
    if not isinstance(t, Mapping):
        raise CommandError(f"{key} must be an object")
    extra = sorted(set(t) - allowed)
    if extra:
        raise CommandError(f"unknown key {key}.{extra[0]}")
    return t


def _check_keys(doc: Mapping[str, Any], allowed: set[str]) -> None:
    extra = sorted(set(doc) - allowed - {"kind"})
    if extra:
        raise CommandError(f"unknown key {extra[0]!r} for a {doc['kind']} command")


_POSE_KEYS = {"reference", "scale_m", "rotation_deg", "tilt"}


def parse_pose(doc: Mapping[str, Any], current: Mission) -> tuple[Reference, Pose]:
    """New absolute reference and pose from the pose keys of ``doc`` (missing: current)."""
    ref = current.reference
    pose = current.shape.pose
    if "reference" in doc:
        r = _table(doc, "reference", {"lat", "lon", "alt_m"})
        lat = _number(r, "lat", "reference.") if "lat" in r else ref.lat_deg
        lon = _number(r, "lon", "reference.") if "lon" in r else ref.lon_deg
        alt = _number(r, "alt_m", "reference.") if "alt_m" in r else ref.alt_m
        if not -90.0 <= lat <= 90.0:
            raise CommandError(f"reference.lat must be in [-90, 90] degrees, got {lat}")
        if not -180.0 <= lon <= 180.0:
            raise CommandError(f"reference.lon must be in [-180, 180] degrees, got {lon}")
        ref = Reference(lat, lon, alt)
    scale = pose.scale
    if "scale_m" in doc:
        scale = _number(doc, "scale_m", "")
        if not 0.0 < scale <= MAX_UPDATE_SCALE_M:
            raise CommandError(f"scale_m must be in (0, {MAX_UPDATE_SCALE_M:g}] m, got {scale}")
    rotation = pose.rotation_rad
    if "rotation_deg" in doc:
        rotation_deg = _number(doc, "rotation_deg", "")
        if abs(rotation_deg) > MAX_ANGLE_DEG:
            raise CommandError(
                f"rotation_deg must be within ±{MAX_ANGLE_DEG:g}, got {rotation_deg}"
            )
        rotation = math.radians(rotation_deg)
    axis, angle = pose.tilt_axis, pose.tilt_angle_rad
    if "tilt" in doc:
        t = _table(doc, "tilt", {"axis", "angle_deg"})
        if "axis" in t:
            a = t["axis"]
            if not isinstance(a, list) or len(a) != 3:
                raise CommandError("tilt.axis must be a list of 3 numbers (NED)")
            vals = [_number({"axis": x}, "axis", "tilt.") for x in a]
            norm = math.sqrt(sum(v * v for v in vals))
            if norm < 1e-9:
                raise CommandError("tilt.axis must not be zero")
            axis = (vals[0] / norm, vals[1] / norm, vals[2] / norm)
        if "angle_deg" in t:
            angle_deg = _number(t, "angle_deg", "tilt.")
            if abs(angle_deg) > 180.0:
                raise CommandError(f"tilt.angle_deg must be within ±180, got {angle_deg}")
            angle = math.radians(angle_deg)
    try:
        new_pose = Pose(scale, rotation, axis, angle)
    except (EncircleError, ValueError) as exc:
        raise CommandError(f"invalid pose: {exc}") from None
    return ref, new_pose


def check_flyable(mission: Mission, current: Mission, ground_alt_m: float) -> None:
    """Refuse a mission whose targets are not finite or come within GROUND_CLEARANCE_M of
    the ground, or whose C moved more than MAX_MOVE_M (3D distance) (422)."""
    beta = np.linspace(0.0, 2.0 * math.pi, 720, endpoint=False)
    points = mission.shape.points_ned(beta)
    if not np.all(np.isfinite(points)):
        raise CommandError("the shape's target points are not finite numbers", 422)
    lowest_down = float(np.max(points[:, 2]))
    lowest_alt = mission.reference.alt_m - lowest_down
    if lowest_alt < ground_alt_m + GROUND_CLEARANCE_M:
        raise CommandError(
            f"the shape would reach {lowest_alt:.1f} m altitude, below the ground "
            f"({ground_alt_m:.1f} m) + {GROUND_CLEARANCE_M:g} m clearance",
            422,
        )
    from encircle.geo import haversine_m

    a, b = current.reference, mission.reference
    moved = math.hypot(
        float(haversine_m(a.lat_deg, a.lon_deg, b.lat_deg, b.lon_deg)), b.alt_m - a.alt_m
    )
    if moved > MAX_MOVE_M:
        raise CommandError(
            f"the reference point would move {moved:.0f} m, more than {MAX_MOVE_M:g} m "
            "in one command",
            422,
        )


def _shape_from(doc: Mapping[str, Any], current: Mission) -> tuple[Mission, Mapping[str, Any]]:
    """The new shape (unit pose) of a mission command, and the pose keys to apply."""
    from encircle.shapes import design_shape
    from encircle.shapes.polygon import parse_polygon, polygon_signature
    from encircle.shapes.samples import from_builtin, parse_samples_csv
    from encircle.shapes.signatures import canonical_name, resolve_params

    sources = [k for k in ("builtin", "csv", "geojson") if k in doc]
    if len(sources) != 1:
        raise CommandError("a mission command needs exactly one of builtin, csv, geojson")
    src = sources[0]
    samples = 1000
    if "samples" in doc:
        s = doc["samples"]
        if isinstance(s, bool) or not isinstance(s, int) or not 16 <= s <= 4096:
            raise CommandError(f"samples must be an integer in [16, 4096], got {s!r}")
        samples = s
    harmonics = None
    if "harmonics" in doc:
        h = doc["harmonics"]
        if isinstance(h, bool) or not isinstance(h, int) or not 1 <= h <= 2048:
            raise CommandError(f"harmonics must be an integer in [1, 2048], got {h!r}")
        harmonics = h
    try:
        if src == "builtin":
            name = doc["builtin"]
            if not isinstance(name, str):
                raise CommandError("builtin must be a shape name")
            params = doc.get("params", {})
            if not isinstance(params, Mapping) or not all(
                isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)
                for v in params.values()
            ):
                raise CommandError("params must be an object of finite numbers")
            canon = canonical_name(name)
            merged = resolve_params(canon, {str(k): float(v) for k, v in params.items()})
            signature = from_builtin(canon, merged, samples)
            source: dict[str, Any] = {"kind": "builtin", "name": canon}
            scale = current.shape.pose.scale
        else:
            text = doc[src]
            if not isinstance(text, str):
                raise CommandError(f"{src} must be the file's text")
            if len(text.encode("utf-8")) > MAX_UPLOAD_BYTES:
                raise CommandError(f"{src} upload exceeds {MAX_UPLOAD_BYTES} bytes", 413)
            if src == "csv":
                signature = parse_samples_csv(text, "uploaded CSV", samples)
            else:
                poly = parse_polygon(text, "uploaded GeoJSON", current.reference)
                signature = polygon_signature(poly.north_m, poly.east_m, samples, "GeoJSON")
            source = {"kind": "samples" if src == "csv" else "polygon", "upload": True}
            scale = 1.0  # samples and polygons are in metres
        design = design_shape(signature, harmonics=harmonics, pose=Pose(scale=scale), smooth="auto")
    except CommandError:
        raise
    except (EncircleError, ValueError) as exc:
        raise CommandError(f"cannot build the shape: {' '.join(str(exc).split())}", 422) from None
    source["harmonics"] = len(design.shape.harmonics.index)
    mission = Mission(current.reference, design.shape, source)
    pose_doc = {k: doc[k] for k in _POSE_KEYS if k in doc}
    if "scale_m" not in pose_doc:
        pose_doc["scale_m"] = scale
    return mission, pose_doc


def plan_command(
    doc: Any, *, epoch: int, current: Mission, ground_alt_m: float, wall: float
) -> Plan:
    """Validate one command document and return what to send (raises CommandError)."""
    if not isinstance(doc, Mapping):
        raise CommandError("the command must be a JSON object")
    kind = doc.get("kind")
    if kind not in KINDS:
        raise CommandError(
            f"unknown command kind {json.dumps(kind)[:40]}; use one of {', '.join(KINDS)}"
        )
    if kind in SIMPLE_KINDS:
        _check_keys(doc, set())
        msg = CommandMessage(epoch, SIMPLE_KINDS[kind], wall)
        return Plan(kind, epoch, (msg,))
    if kind == "follow":
        _check_keys(doc, {"rate_deg_s"})
        if "rate_deg_s" not in doc:
            raise CommandError("a follow command needs rate_deg_s")
        rate = math.radians(_number(doc, "rate_deg_s", ""))
        if abs(rate) > MAX_FOLLOW_RATE_RAD_S:
            raise CommandError(
                f"rate_deg_s must be within ±{math.degrees(MAX_FOLLOW_RATE_RAD_S):.1f}", 422
            )
        msg = CommandMessage(epoch, CommandKind.FOLLOW_SPEED, wall, rate)
        return Plan(kind, epoch, (msg,))
    if kind == "pose":
        _check_keys(doc, _POSE_KEYS)
        if not any(k in doc for k in _POSE_KEYS):
            raise CommandError(
                "a pose command needs at least one of " + ", ".join(sorted(_POSE_KEYS))
            )
        ref, pose = parse_pose(doc, current)
        mission = Mission(ref, current.shape.with_pose(pose), current.source)
        check_flyable(mission, current, ground_alt_m)
        pmsg = PoseMessage(
            epoch,
            pose.scale,
            pose.rotation_rad,
            pose.tilt_axis,
            pose.tilt_angle_rad,
            ref.lat_deg,
            ref.lon_deg,
            ref.alt_m,
        )
        return Plan(kind, epoch, (pmsg,), mission)
    _check_keys(doc, {"builtin", "csv", "geojson", "harmonics", "params", "samples", *_POSE_KEYS})
    shaped, pose_doc = _shape_from(doc, current)
    ref, pose = parse_pose(pose_doc, current)
    mission = Mission(ref, shaped.shape.with_pose(pose), shaped.source)
    check_flyable(mission, current, ground_alt_m)
    why = check_update(mission)
    if why is not None:
        raise CommandError(f"mission refused: {why}", 422)
    try:
        chunks = mission_chunks(mission, epoch)
    except EncircleError as exc:
        raise CommandError(str(exc), 413) from None
    assert sum(len(c.data) for c in chunks) <= MAX_MISSION_BYTES
    return Plan(kind, epoch, tuple(chunks), mission)

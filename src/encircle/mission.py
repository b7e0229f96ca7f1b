"""The mission file (TOML): reference point, kept harmonics, pose and provenance.

Layout (format version 2; version 1 files, which have no ``shape.kind`` and are always
polar, still load)::

    format = "encircle-mission"
    version = 2

    [reference]            # the reference point C (WGS84)
    lat_deg = 49.44
    lon_deg = 1.09
    alt_m = 50.0

    [shape]
    kind = "polar"         # or "elliptic" (then [elliptic] replaces [harmonics])
    method = "exact"       # polar only: or "paper" (eq. 3 literally)

    [harmonics]            # polar: unit-scale harmonics a_n = magnitude * exp(i*phase)
    sample_count = 1000    # N of the analysis (0 if unknown)
    index = [0, 3]
    magnitude = [0.8333333333333334, 0.08333333333333333]
    phase = [0.0, 0.0]     # rad

    # [elliptic]           # elliptic: descriptors (a_n, b_n, c_n, d_n), unit scale
    # index = [0, 1, ...]
    # a = [...]  b = [...]  c = [...]  d = [...]
    # corner_weight = 0.1  # how the descriptors were made (informative): the corner
    # parameter = "arc"    # weight μ and the curve parameter ("arc" or "samples")

    [pose]
    scale = 20.0           # m per signature unit
    rotation_rad = 0.0
    tilt_axis = [1.0, 0.0, 0.0]   # NED
    tilt_angle_rad = 0.0

    [source]               # what the mission was made from (free-form, informative)
    kind = "builtin"
    name = "pear"

Floats are written with ``repr`` precision, so ``load_mission(save_mission(m)) == m``.
Every problem in a file raises :class:`MissionError` naming the file and the field.
"""

from __future__ import annotations

import math
import os
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import tomli_w

from encircle._io import atomic_write_text, check_nesting, read_input_bytes
from encircle.errors import EncircleError, MissionError
from encircle.geo import Reference
from encircle.limits import MAX_ALT_M, MAX_ANGLE_DEG, MAX_SCALE_M, MIN_ALT_M
from encircle.shapes import METHODS, Harmonics, Pose, Shape
from encircle.shapes.curve import ShapeKind
from encircle.shapes.elliptic import PARAMETERS, EllipticHarmonics, EllipticShape

FORMAT_NAME = "encircle-mission"
FORMAT_VERSION = 2
#: Versions this code reads (1: polar only, no ``shape.kind``).
READABLE_VERSIONS = (1, 2)

_TOP_KEYS = {
    "format",
    "version",
    "reference",
    "shape",
    "harmonics",
    "elliptic",
    "pose",
    "source",
}


@dataclass(frozen=True)
class Mission:
    """Everything a drone needs: reference point C, the posed shape, and provenance.

    ``shape`` is a polar :class:`~encircle.shapes.Shape` or an
    :class:`~encircle.shapes.elliptic.EllipticShape` (``shape.kind`` tells which).
    """

    reference: Reference
    shape: Shape | EllipticShape
    source: dict[str, Any] = field(default_factory=dict)


def _shape_tables(shape: Shape | EllipticShape) -> dict[str, Any]:
    if isinstance(shape, EllipticShape):
        h = shape.harmonics
        c = h.coefficients
        return {
            "shape": {"kind": ShapeKind.ELLIPTIC.value},
            "elliptic": {
                "index": [int(v) for v in h.index],
                "a": [float(v) for v in c[:, 0]],
                "b": [float(v) for v in c[:, 1]],
                "c": [float(v) for v in c[:, 2]],
                "d": [float(v) for v in c[:, 3]],
                "corner_weight": float(h.corner_weight),
                "parameter": h.parameter,
            },
        }
    ph = shape.harmonics
    return {
        "shape": {"kind": ShapeKind.POLAR.value, "method": shape.method},
        "harmonics": {
            "sample_count": int(ph.sample_count),
            "index": [int(v) for v in ph.index],
            "magnitude": [float(v) for v in ph.magnitude],
            "phase": [float(v) for v in ph.phase],
        },
    }


def mission_to_dict(mission: Mission) -> dict[str, Any]:
    """The TOML document of ``mission`` as plain Python data."""
    p = mission.shape.pose
    return {
        "format": FORMAT_NAME,
        "version": FORMAT_VERSION,
        "reference": {
            "lat_deg": mission.reference.lat_deg,
            "lon_deg": mission.reference.lon_deg,
            "alt_m": mission.reference.alt_m,
        },
        **_shape_tables(mission.shape),
        "pose": {
            "scale": p.scale,
            "rotation_rad": p.rotation_rad,
            "tilt_axis": list(p.tilt_axis),
            "tilt_angle_rad": p.tilt_angle_rad,
        },
        "source": _clean_source(mission.source),
    }


def _clean_source(source: Mapping[str, Any]) -> dict[str, Any]:
    def clean(v: Any, where: str) -> Any:
        if isinstance(v, Mapping):
            return {str(k): clean(x, f"{where}.{k}") for k, x in v.items()}
        if isinstance(v, (list, tuple)):
            return [clean(x, where) for x in v]
        if isinstance(v, (bool, int, str)):
            return v
        if isinstance(v, (float, np.floating)):
            f = float(v)
            if not math.isfinite(f):
                raise MissionError(f"mission field {where} must be finite")
            return f
        if isinstance(v, np.integer):
            return int(v)
        raise MissionError(f"mission field {where} has a value TOML cannot hold: {v!r}")

    out: dict[str, Any] = clean(dict(source), "source")
    return out


def dumps_mission(mission: Mission) -> str:
    """The mission as TOML text."""
    return tomli_w.dumps(mission_to_dict(mission))


def save_mission(mission: Mission, path: str | os.PathLike[str]) -> None:
    """Write ``mission`` to ``path`` as TOML, atomically."""
    atomic_write_text(path, dumps_mission(mission))


class _Fields:
    """Typed field access that names the file and the field in every error."""

    def __init__(self, where: str) -> None:
        self.where = where

    def fail(self, fieldname: str, what: str) -> MissionError:
        return MissionError(f"{self.where}: field {fieldname!r}: {what}")

    def table(self, doc: Mapping[str, Any], key: str, allowed: set[str]) -> Mapping[str, Any]:
        if key not in doc:
            raise self.fail(key, "missing table")
        t = doc[key]
        if not isinstance(t, Mapping):
            raise self.fail(key, "must be a table")
        extra = sorted(set(t) - allowed)
        if extra:
            raise self.fail(f"{key}.{extra[0]}", "unknown field")
        return t

    def number(self, t: Mapping[str, Any], table: str, key: str) -> float:
        name = f"{table}.{key}"
        if key not in t:
            raise self.fail(name, "missing")
        v = t[key]
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise self.fail(name, f"must be a number, got {v!r}")
        f = float(v)
        if not math.isfinite(f):
            raise self.fail(name, "must be finite")
        return f

    def numbers(
        self, t: Mapping[str, Any], table: str, key: str, integer: bool = False
    ) -> list[Any]:
        name = f"{table}.{key}"
        if key not in t:
            raise self.fail(name, "missing")
        v = t[key]
        if not isinstance(v, list):
            raise self.fail(name, "must be an array")
        out: list[Any] = []
        for i, x in enumerate(v):
            if isinstance(x, bool) or not isinstance(x, (int, float)):
                raise self.fail(f"{name}[{i}]", f"must be a number, got {x!r}")
            if integer and not isinstance(x, int):
                raise self.fail(f"{name}[{i}]", f"must be an integer, got {x!r}")
            if not math.isfinite(float(x)):
                raise self.fail(f"{name}[{i}]", "must be finite")
            out.append(x)
        return out


def mission_from_dict(doc: Mapping[str, Any], where: str = "<mission>") -> Mission:
    """Validate a parsed mission document; ``where`` names the file in errors."""
    f = _Fields(where)
    extra = sorted(set(doc) - _TOP_KEYS)
    if extra:
        raise f.fail(extra[0], "unknown field")
    if doc.get("format") != FORMAT_NAME:
        raise f.fail("format", f"must be {FORMAT_NAME!r}, got {doc.get('format')!r}")
    version = doc.get("version")
    if isinstance(version, bool) or not isinstance(version, int):
        raise f.fail("version", f"must be an integer, got {version!r}")
    if version not in READABLE_VERSIONS:
        raise f.fail(
            "version",
            f"unsupported mission format version {version} (this encircle reads versions "
            f"{', '.join(str(v) for v in READABLE_VERSIONS)})",
        )
    ref_t = f.table(doc, "reference", {"lat_deg", "lon_deg", "alt_m"})
    lat = f.number(ref_t, "reference", "lat_deg")
    lon = f.number(ref_t, "reference", "lon_deg")
    alt = f.number(ref_t, "reference", "alt_m")
    if not -90.0 <= lat <= 90.0:
        raise f.fail("reference.lat_deg", f"must be in [-90, 90], got {lat}")
    if not -180.0 <= lon <= 180.0:
        raise f.fail("reference.lon_deg", f"must be in [-180, 180], got {lon}")
    if not MIN_ALT_M <= alt <= MAX_ALT_M:
        raise f.fail("reference.alt_m", f"must be in [{MIN_ALT_M:g}, {MAX_ALT_M:g}], got {alt}")
    reference = Reference(lat, lon, alt)

    shape_t = f.table(doc, "shape", {"method"} if version == 1 else {"kind", "method"})
    if version == 1:
        kind = ShapeKind.POLAR
    else:
        raw_kind = shape_t.get("kind")
        if raw_kind not in [k.value for k in ShapeKind]:
            raise f.fail("shape.kind", f"must be 'polar' or 'elliptic', got {raw_kind!r}")
        kind = ShapeKind(raw_kind)
    pose = _pose(f, doc)
    source = doc.get("source", {})
    if not isinstance(source, Mapping):
        raise f.fail("source", "must be a table")
    shape: Shape | EllipticShape
    if kind is ShapeKind.ELLIPTIC:
        if "method" in shape_t:
            raise f.fail("shape.method", "only applies to the polar kind")
        if "harmonics" in doc:
            raise f.fail("harmonics", "an elliptic mission has [elliptic], not [harmonics]")
        shape = EllipticShape(_elliptic(f, doc), pose)
    else:
        if "elliptic" in doc:
            raise f.fail("elliptic", "a polar mission has [harmonics], not [elliptic]")
        method = shape_t.get("method", "exact")
        if method not in METHODS:
            raise f.fail("shape.method", f"must be one of {', '.join(METHODS)}, got {method!r}")
        shape = Shape(_polar(f, doc), pose, str(method))
    return Mission(reference, shape, dict(source))


def _elliptic(f: _Fields, doc: Mapping[str, Any]) -> EllipticHarmonics:
    e_t = f.table(doc, "elliptic", {"index", "a", "b", "c", "d", "corner_weight", "parameter"})
    index = f.numbers(e_t, "elliptic", "index", integer=True)
    cols = [f.numbers(e_t, "elliptic", key) for key in ("a", "b", "c", "d")]
    if any(len(c) != len(index) for c in cols):
        raise f.fail(
            "elliptic",
            "index, a, b, c and d differ in length ("
            + ", ".join(str(len(c)) for c in [index, *cols])
            + ")",
        )
    weight = f.number(e_t, "elliptic", "corner_weight") if "corner_weight" in e_t else 0.0
    parameter = e_t.get("parameter", "arc")
    if parameter not in PARAMETERS:
        raise f.fail("elliptic.parameter", f"must be 'arc' or 'samples', got {parameter!r}")
    try:
        return EllipticHarmonics(
            np.array(index, dtype=np.int64),
            np.array(cols, dtype=np.float64).T.reshape(-1, 4),
            weight,
            str(parameter),
        )
    except EncircleError as exc:
        raise f.fail("elliptic", str(exc)) from None


def _polar(f: _Fields, doc: Mapping[str, Any]) -> Harmonics:
    h_t = f.table(doc, "harmonics", {"sample_count", "index", "magnitude", "phase"})
    sample_count = h_t.get("sample_count", 0)
    if isinstance(sample_count, bool) or not isinstance(sample_count, int) or sample_count < 0:
        raise f.fail("harmonics.sample_count", f"must be an integer >= 0, got {sample_count!r}")
    index = f.numbers(h_t, "harmonics", "index", integer=True)
    magnitude = f.numbers(h_t, "harmonics", "magnitude")
    phase = f.numbers(h_t, "harmonics", "phase")
    if not (len(index) == len(magnitude) == len(phase)):
        raise f.fail(
            "harmonics",
            f"index, magnitude and phase differ in length ({len(index)}, {len(magnitude)}, "
            f"{len(phase)})",
        )
    try:
        return Harmonics(
            np.array(index, dtype=np.int64),
            np.array(magnitude, dtype=np.float64),
            np.array(phase, dtype=np.float64),
            sample_count,
        )
    except EncircleError as exc:
        raise f.fail("harmonics", str(exc)) from None


def _pose(f: _Fields, doc: Mapping[str, Any]) -> Pose:
    pose_t = f.table(doc, "pose", {"scale", "rotation_rad", "tilt_axis", "tilt_angle_rad"})
    scale = f.number(pose_t, "pose", "scale")
    if not 0 < scale <= MAX_SCALE_M:
        raise f.fail("pose.scale", f"must be in (0, {MAX_SCALE_M:g}] m, got {scale}")
    rotation = f.number(pose_t, "pose", "rotation_rad")
    if abs(rotation) > math.radians(MAX_ANGLE_DEG):
        raise f.fail("pose.rotation_rad", f"must be within ±{math.radians(MAX_ANGLE_DEG):g}")
    axis = f.numbers(pose_t, "pose", "tilt_axis")
    if len(axis) != 3:
        raise f.fail("pose.tilt_axis", f"must have 3 numbers, got {len(axis)}")
    if math.hypot(*(float(a) for a in axis)) < 1e-12:
        raise f.fail("pose.tilt_axis", "must be non-zero")
    angle = f.number(pose_t, "pose", "tilt_angle_rad")
    if abs(angle) > math.radians(MAX_ANGLE_DEG):
        raise f.fail("pose.tilt_angle_rad", f"must be within ±{math.radians(MAX_ANGLE_DEG):g}")
    return Pose(scale, rotation, (float(axis[0]), float(axis[1]), float(axis[2])), angle)


def loads_mission(text: str, where: str = "<mission>") -> Mission:
    """Parse mission TOML text; ``where`` names the file in errors."""
    check_nesting(text, "toml", where, MissionError)
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise MissionError(f"{where}: not valid TOML: {exc}") from None
    return mission_from_dict(doc, where)


def load_mission(path: str | os.PathLike[str]) -> Mission:
    """Read and validate a mission file; MissionError names the file and the field."""
    p = Path(path)
    raw = read_input_bytes(p, "mission file", error=MissionError)
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError:
        raise MissionError(f"{p}: not UTF-8 text") from None
    return loads_mission(text, str(p))

"""Closed polygons → polar signatures around the reference point (ray casting).

Input (parsed from text; the caller reads the file):

* GeoJSON: a ``Polygon`` geometry, or a ``Feature`` / one-feature ``FeatureCollection``
  holding one; outer ring only (holes are refused), positions ``[lon, lat(, alt)]``
  in degrees.  Vertices go to local NED around the reference point with
  :func:`encircle.geo.geodetic_to_ned` (altitude ignored: the shape is planar).  Without
  an explicit reference, the polygon's area centroid is used.
* local metres: JSON ``{"north_m": [...], "east_m": [...]}`` or a CSV with header
  ``north_m,east_m``; the reference point is the origin.

A polygon is usable only if it is *star-shaped from C*: every ray from C meets the
boundary exactly once.  For a simple closed polygon that holds iff C lies strictly on the
inner side of every edge's line (C in the polygon's kernel) and the boundary winds once
around C; both are checked exactly, then each grid bearing is ray cast.
"""

from __future__ import annotations

import csv
import io
import json
import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from encircle._io import check_nesting
from encircle.errors import ShapeError
from encircle.geo import Reference, geodetic_to_ned, ned_to_geodetic
from encircle.limits import MAX_SCALE_M
from encircle.shapes.samples import SampledSignature

TWO_PI = 2.0 * math.pi


class NotStarShapedError(ShapeError):
    """The polygon is not star-shaped from the reference point (no polar signature)."""


@dataclass(frozen=True, eq=False)
class LocalPolygon:
    """Polygon vertices (K,) north_m and east_m relative to C, and C itself if geodetic."""

    north_m: NDArray[np.float64]
    east_m: NDArray[np.float64]
    reference: Reference | None


def _clean_ring(
    north: NDArray[np.float64], east: NDArray[np.float64], where: str
) -> NDArray[np.float64]:
    """(K, 2) vertices without the closing duplicate or repeated points."""
    p = np.stack([north, east], axis=-1)
    if not np.all(np.isfinite(p)):
        raise ShapeError(f"{where}: polygon coordinates must be finite numbers")
    keep = np.ones(len(p), dtype=bool)
    keep[1:] = np.any(np.abs(np.diff(p, axis=0)) > 0, axis=1)
    p = p[keep]
    if len(p) > 1 and np.array_equal(p[0], p[-1]):
        p = p[:-1]
    if len(p) < 3:
        raise ShapeError(f"{where}: a polygon needs at least 3 distinct vertices, got {len(p)}")
    return p


def polygon_signature(
    north_m: ArrayLike, east_m: ArrayLike, count: int = 1000, where: str = "polygon"
) -> SampledSignature:
    """Polar signature (m) of a polygon around the origin C, sampled on ``count`` bearings.

    north_m, east_m: (K,) vertices in order (closing vertex optional).  Raises ShapeError
    when the polygon is not star-shaped from C (some ray from C would cross the boundary
    more than once, or C is outside or on the boundary).
    """
    p = _clean_ring(
        np.asarray(north_m, dtype=np.float64).reshape(-1),
        np.asarray(east_m, dtype=np.float64).reshape(-1),
        where,
    )
    if count < 3:
        raise ShapeError(f"{where}: the analysis grid needs at least 3 points, got {count}")
    q = np.roll(p, -1, axis=0)
    edge = q - p
    cross_pq = p[:, 0] * q[:, 1] - p[:, 1] * q[:, 0]
    area2 = float(np.sum(cross_pq))
    size = float(np.max(np.abs(p)))
    if abs(area2) <= 1e-12 * size * size:
        raise ShapeError(f"{where}: the polygon has no area")
    orient = 1.0 if area2 > 0 else -1.0
    # side of C = origin relative to each edge: cross(edge, C - p) = cross(p, q) here
    side = orient * cross_pq / np.maximum(np.hypot(edge[:, 0], edge[:, 1]), 1e-300)
    bad = np.nonzero(side <= 1e-9 * size)[0]
    if bad.size:
        k = int(bad[0])
        raise NotStarShapedError(
            f"{where}: the polygon is not star-shaped from the reference point: the line of "
            f"edge {k + 1} (vertex {k + 1} to {(k + 1) % len(p) + 1}) passes on the wrong "
            "side of it, so a ray from the reference crosses the boundary more than once "
            "(or the reference is outside / on the boundary)"
        )
    ang = np.arctan2(p[:, 1], p[:, 0])
    turn = np.angle(np.exp(1j * (np.roll(ang, -1) - ang)))
    winding = round(float(np.sum(turn)) / TWO_PI)
    if abs(winding) != 1:
        raise NotStarShapedError(
            f"{where}: the polygon winds {abs(winding)} times around the reference point; "
            "rays from it cross the boundary more than once (self-intersecting polygon)"
        )
    beta = TWO_PI * np.arange(count) / count
    u = np.stack([np.cos(beta), np.sin(beta)], axis=-1)  # (M, 2)
    # ray C + t·u meets p + s·edge: t = cross(p, e)/cross(u, e), s = cross(p, u)/cross(u, e)
    denom = np.multiply.outer(u[:, 0], edge[:, 1]) - np.multiply.outer(u[:, 1], edge[:, 0])
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (p[:, 0] * edge[:, 1] - p[:, 1] * edge[:, 0]) / denom
        s = (np.multiply.outer(u[:, 1], p[:, 0]) - np.multiply.outer(u[:, 0], p[:, 1])) / denom
    tol = 1e-9
    hit = (np.abs(denom) > 1e-15) & (s >= -tol) & (s <= 1 + tol) & (t > 0)
    t_hit = np.where(hit, t, np.nan)
    n_hits = hit.sum(axis=1)
    if np.any(n_hits == 0):
        raise NotStarShapedError(f"{where}: some rays from the reference point miss the polygon")
    d = np.nanmin(t_hit, axis=1)
    spread = np.nanmax(t_hit, axis=1) - d
    if np.any(spread > 1e-7 * size):
        i = int(np.argmax(spread))
        raise NotStarShapedError(
            f"{where}: the polygon is not star-shaped from the reference point: the ray at "
            f"bearing {math.degrees(beta[i]):.6g} deg crosses the boundary more than once"
        )
    return SampledSignature(d, 0.0, beta, d, False, count // 2)


def _geojson_ring(doc: Any, where: str) -> list[Any]:
    kind = doc.get("type") if isinstance(doc, dict) else None
    if kind == "FeatureCollection":
        feats = doc.get("features")
        if not isinstance(feats, list) or len(feats) != 1:
            n = len(feats) if isinstance(feats, list) else 0
            raise ShapeError(f"{where}: field 'features': need exactly one feature, got {n}")
        return _geojson_ring(feats[0], where)
    if kind == "Feature":
        return _geojson_ring(doc.get("geometry"), where)
    if kind != "Polygon":
        raise ShapeError(f"{where}: field 'type': need a GeoJSON Polygon, got {kind!r}")
    coords = doc.get("coordinates")
    if not isinstance(coords, list) or not coords:
        raise ShapeError(f"{where}: field 'coordinates': need a list of linear rings")
    if len(coords) > 1:
        raise ShapeError(f"{where}: field 'coordinates': polygons with holes are not supported")
    ring = coords[0]
    if not isinstance(ring, list):
        raise ShapeError(f"{where}: field 'coordinates[0]': need a list of positions")
    return ring


def _numbers(values: Any, field: str, where: str) -> NDArray[np.float64]:
    if not isinstance(values, list):
        raise ShapeError(f"{where}: field {field!r}: need a list of numbers")
    for i, v in enumerate(values):
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise ShapeError(f"{where}: field '{field}[{i}]': not a finite number: {v!r}")
    return np.asarray(values, dtype=np.float64)


def parse_polygon(
    text: str, where: str = "polygon", reference: Reference | None = None
) -> LocalPolygon:
    """Parse GeoJSON, local-metre JSON or CSV polygon text (see module docstring)."""
    stripped = text.lstrip()
    if stripped.startswith(("{", "[")):
        check_nesting(text, "json", where, ShapeError)
        try:
            doc = json.loads(text)
        except json.JSONDecodeError as exc:
            raise ShapeError(f"{where}: not valid JSON: {exc.msg} (line {exc.lineno})") from None
        if isinstance(doc, dict) and "north_m" in doc:
            north = _numbers(doc.get("north_m"), "north_m", where)
            east = _numbers(doc.get("east_m"), "east_m", where)
            if north.size != east.size:
                raise ShapeError(f"{where}: north_m and east_m differ in length")
            return LocalPolygon(north, east, None)
        ring = _geojson_ring(doc, where)
        lon, lat = [], []
        for i, pos in enumerate(ring):
            if not isinstance(pos, list) or len(pos) < 2:
                raise ShapeError(f"{where}: field 'coordinates[0][{i}]': need [lon, lat]")
            vals = _numbers(pos[:2], f"coordinates[0][{i}]", where)
            lon.append(vals[0])
            lat.append(vals[1])
        lat_a, lon_a = np.asarray(lat), np.asarray(lon)
        if np.any(np.abs(lat_a) > 90) or np.any(np.abs(lon_a) > 180):
            raise ShapeError(f"{where}: positions must be [lon, lat] in degrees")
        given = reference is not None
        if reference is None:
            reference = _centroid_reference(lat_a, lon_a, where)
        ned = geodetic_to_ned(lat_a, lon_a, np.full(lat_a.shape, reference.alt_m), reference)
        far = float(np.min(np.hypot(ned[:, 0], ned[:, 1])))
        if given and far > MAX_SCALE_M:
            raise ShapeError(
                f"{where}: the polygon lies {far / 1000.0:.1f} km from the reference point "
                f"C ({reference.lat_deg:.6f}, {reference.lon_deg:.6f}); a perimeter is "
                f"designed around C, at most {MAX_SCALE_M / 1000.0:g} km away: check the "
                "reference or the polygon's coordinates ([lon, lat])"
            )
        return LocalPolygon(ned[:, 0], ned[:, 1], reference)
    return _parse_local_csv(text, where)


def _centroid_reference(
    lat: NDArray[np.float64], lon: NDArray[np.float64], where: str
) -> Reference:
    """Area centroid of a lat/lon ring, computed in a local tangent frame."""
    base = Reference(float(lat[0]), float(lon[0]), 0.0)
    ned = geodetic_to_ned(lat, lon, np.zeros_like(lat), base)
    p = _clean_ring(ned[:, 0], ned[:, 1], where)
    q = np.roll(p, -1, axis=0)
    c = p[:, 0] * q[:, 1] - p[:, 1] * q[:, 0]
    a = float(np.sum(c)) / 2.0
    if abs(a) < 1e-9:
        raise ShapeError(f"{where}: the polygon has no area")
    cn = float(np.sum((p[:, 0] + q[:, 0]) * c)) / (6.0 * a)
    ce = float(np.sum((p[:, 1] + q[:, 1]) * c)) / (6.0 * a)
    la, lo, _ = ned_to_geodetic(np.array([cn, ce, 0.0]), base)
    return Reference(float(la), float(lo), 0.0)


def _parse_local_csv(text: str, where: str) -> LocalPolygon:
    rows = [
        (no, line)
        for no, line in enumerate(text.splitlines(), start=1)
        if line.strip() and not line.lstrip().startswith("#")
    ]
    if not rows:
        raise ShapeError(f"{where}: empty polygon file")
    header = [h.strip() for h in next(csv.reader(io.StringIO(rows[0][1])))]
    for col in ("north_m", "east_m"):
        if col not in header:
            raise ShapeError(
                f"{where}: line {rows[0][0]}: header has no column {col!r} "
                f"(need north_m,east_m; or GeoJSON)"
            )
    i_n, i_e = header.index("north_m"), header.index("east_m")
    north, east = [], []
    for no, line in rows[1:]:
        fields = next(csv.reader(io.StringIO(line)))
        vals = []
        for col, idx in (("north_m", i_n), ("east_m", i_e)):
            raw = fields[idx].strip() if idx < len(fields) else ""
            try:
                v = float(raw)
            except ValueError:
                raise ShapeError(
                    f"{where}: line {no}, column {col!r}: not a number: {raw!r}"
                ) from None
            if not math.isfinite(v):
                raise ShapeError(f"{where}: line {no}, column {col!r}: not finite: {raw!r}")
            vals.append(v)
        north.append(vals[0])
        east.append(vals[1])
    return LocalPolygon(np.asarray(north), np.asarray(east), None)

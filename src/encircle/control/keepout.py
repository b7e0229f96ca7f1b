"""Keep-out interior: route drones around the shape, along an offset of its curve.

Over a fire the shape's interior is the one place not to fly.  With a keep-out, a
drone whose straight way to its reference would cross the interior (less a margin) is
given a "carrot" instead: a point on the curve pushed outward by the margin, a
look-ahead distance further along it, in the direction that reaches the reference's
side of the curve first.  A drone found inside is sent to the nearest point of the offset
curve.  Vectorised over drones; :func:`encircle.control.formation_step` applies it, so the
simulator and a real drone route the same way.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

#: Samples along each drone's straight way to its carrot tested against the interior
#: (the carrot is at most the look-ahead away); the way to the reference is sampled every
#: :data:`SAMPLE_SPACING_M` metres instead (at most :data:`MAX_SAMPLES` samples).
SEGMENT_SAMPLES = 9
SAMPLE_SPACING_M = 0.5
MAX_SAMPLES = 400


@dataclass(frozen=True)
class KeepOut:
    """A keep-out region and the path around it.

    ``shape``: the posed shape (its interior, less ``margin_m``, is forbidden);
    ``offset_ned`` (K, 3): the curve pushed outward by ``margin_m`` + ``clearance_m``,
    evenly spaced, oriented with increasing bearing (m NED relative to C, in the same frame
    as the shape: add ``centre_ned`` for a moved C); ``lookahead_m``: how far along the
    offset curve the carrot runs ahead of the drone.
    """

    shape: Any
    margin_m: float
    offset_ned: FloatArray
    lookahead_m: float = 6.0
    centre_ned: FloatArray = field(default_factory=lambda: np.zeros(3))
    clearance_m: float = 2.0

    @staticmethod
    def around(
        shape: Any,
        margin_m: float = 2.0,
        clearance_m: float = 2.0,
        count: int = 720,
        centre_ned: FloatArray | None = None,
    ) -> KeepOut:
        """The keep-out of ``shape``: forbidden within its curve less ``margin_m``; the
        detour runs ``clearance_m`` outside the curve."""
        from encircle.shapes.geometry import offset_curve_ned

        path = offset_curve_ned(shape, margin_m + clearance_m, count)
        c = np.zeros(3) if centre_ned is None else np.asarray(centre_ned, dtype=np.float64)
        return KeepOut(
            shape,
            margin_m,
            np.asarray(path, dtype=np.float64),
            centre_ned=c,
            clearance_m=clearance_m,
        )

    def inside(self, points_ned: NDArray[np.float64]) -> BoolArray:
        """Which points (M, 3) lie inside the interior less the margin."""
        from encircle.shapes.geometry import interior_contains

        p = np.asarray(points_ned, dtype=np.float64).reshape(-1, 3) - self.centre_ned
        return interior_contains(self.shape, p, self.margin_m)

    def near(self, points_ned: NDArray[np.float64]) -> BoolArray:
        """Which points (M, 3) lie within the offset curve (the interior grown by the
        detour's clearance): a straight way through them passes too close."""
        import shapely

        region = self.__dict__.get("_grown")
        if region is None:
            region = shapely.Polygon(self.offset_ned[:, :2]).buffer(0)
            shapely.prepare(region)
            object.__setattr__(self, "_grown", region)
        p = np.asarray(points_ned, dtype=np.float64).reshape(-1, 3) - self.centre_ned
        flat = self.shape.flatten_ned(p)
        out: BoolArray = np.asarray(shapely.contains_xy(region, flat[:, 0], flat[:, 1]))
        return out


def keep_out_push(
    keep_out: KeepOut, positions_ned: NDArray[np.float64], speed_ms: float
) -> FloatArray:
    """An outward velocity (N, 3) m/s for drones inside the shape's curve.

    Zero outside the curve and within half the margin inside it; deeper, toward the
    nearest point of the curve, growing to ``speed_ms`` at the margin (and beyond): a wall
    that avoidance's pushes cannot drive a drone through.  Planar (in the shape's plane).
    """
    import shapely

    p = np.asarray(positions_ned, dtype=np.float64)
    out = np.zeros((len(p), 3))
    if len(p) == 0:
        return out
    from encircle.shapes.geometry import _region

    region = _region(keep_out.shape, 0.0)
    if region.is_empty:
        return out
    rel = p - keep_out.centre_ned
    flat = keep_out.shape.flatten_ned(rel)
    inside = np.asarray(shapely.contains_xy(region, flat[:, 0], flat[:, 1]), dtype=bool)
    if not np.any(inside):
        return out
    rows = np.flatnonzero(inside)
    boundary = region.exterior
    pts = shapely.points(flat[rows, 0], flat[rows, 1])
    along = shapely.line_locate_point(boundary, pts)
    near = shapely.get_coordinates(shapely.line_interpolate_point(boundary, along))
    away = near - flat[rows, :2]
    depth = np.linalg.norm(away, axis=1)
    unit = away / np.maximum(depth, 1e-9)[:, None]
    # zero within half the margin (drones hold their targets on the curve), full at the
    # margin, where the interior begins
    half = 0.5 * max(keep_out.margin_m, 1e-3)
    scale = speed_ms * np.clip((depth - half) / half, 0.0, 1.0)
    planar = np.zeros((len(rows), 3))
    planar[:, :2] = unit * scale[:, None]
    # back into NED like the curve (the shape's plane, tilted)
    lifted = keep_out.shape.lift_ned(planar[:, :2]) - keep_out.shape.lift_ned(
        np.zeros((len(rows), 2))
    )
    out[rows] = lifted
    return out


def route_around(
    keep_out: KeepOut, positions_ned: NDArray[np.float64], references_ned: NDArray[np.float64]
) -> FloatArray:
    """References (N, 3) that never lead across the interior (see the module docstring).

    ``positions_ned``, ``references_ned``: (N, 3) m NED.  Rows whose straight way is clear
    keep their reference; the others get the carrot on the offset curve.  Inputs are not
    modified.
    """
    p = np.asarray(positions_ned, dtype=np.float64)
    ref = np.asarray(references_ned, dtype=np.float64)
    n = len(p)
    out = ref.copy()
    if n == 0:
        return out
    longest = float(np.nanmax(np.linalg.norm((ref - p)[:, :2], axis=1))) if n else 0.0
    count = int(min(MAX_SAMPLES, max(SEGMENT_SAMPLES, np.ceil(longest / SAMPLE_SPACING_M) + 1)))
    t = np.linspace(0.0, 1.0, count)
    pts = p[:, None, :] + t[None, :, None] * (ref - p)[:, None, :]  # (N, S, 3)
    flat_pts = pts.reshape(-1, 3)
    inside = keep_out.inside(flat_pts).reshape(n, count)
    # blocked: the way passes inside the offset curve (too close to the interior), away
    # from its two ends (the drone may sit on the curve; the reference is on it)
    near = keep_out.near(flat_pts).reshape(n, count)
    free_end = keep_out.margin_m + keep_out.clearance_m + 1.0
    to_ref = np.linalg.norm((pts - ref[:, None, :])[:, :, :2], axis=2)
    from_start = np.linalg.norm((pts - p[:, None, :])[:, :, :2], axis=2)
    hit = inside | (near & (to_ref > free_end) & (from_start > free_end))
    hit[:, 0] = inside[:, 0]
    s = np.linspace(0.0, 1.0, SEGMENT_SAMPLES)
    blocked = np.any(hit, axis=1)
    if not np.any(blocked):
        return out
    path = keep_out.offset_ned + keep_out.centre_ned  # (K, 3)
    k = len(path)
    seg = np.linalg.norm(np.diff(path, axis=0, append=path[:1]), axis=1)
    step = float(np.mean(seg)) if k else 1.0
    rows = np.flatnonzero(blocked)
    pb, rb = p[rows], ref[rows]
    # nearest offset-curve index of the drone and of its reference (planar distance)
    dp = np.linalg.norm(pb[:, None, :2] - path[None, :, :2], axis=2)
    dr = np.linalg.norm(rb[:, None, :2] - path[None, :, :2], axis=2)
    ip, ir = np.argmin(dp, axis=1), np.argmin(dr, axis=1)
    forward = np.mod(ir - ip, k)
    direction = np.where(forward <= k - forward, 1, -1)
    gap = np.minimum(forward, k - forward)
    most = max(1, round(keep_out.lookahead_m / max(step, 1e-9)))
    # the farthest point ahead (up to the look-ahead) whose straight way is clear: a chord
    # round a convex corner of the offset curve (a finger's tip) may cut the interior
    steps = np.arange(1, most + 1)
    cand = np.mod(ip[:, None] + direction[:, None] * np.minimum(steps[None, :], gap[:, None]), k)
    cp = path[cand]  # (B, L, 3)
    seg = pb[:, None, None, :] + s[None, None, :, None] * (cp - pb[:, None, :])[:, :, None, :]
    bad = keep_out.inside(seg.reshape(-1, 3)).reshape(len(rows), most, SEGMENT_SAMPLES)
    clear = ~np.any(bad[:, :, 1:], axis=2)  # the start may be inside: that is the exit
    last_clear = np.where(np.any(clear, axis=1), most - 1 - np.argmax(clear[:, ::-1], axis=1), 0)
    carrot = cp[np.arange(len(rows)), last_clear]
    inside_now = hit[rows, 0]
    # a drone inside the interior goes straight out to the nearest offset point
    carrot = np.where(inside_now[:, None], path[ip], carrot)
    # fly at the reference's height while going round (the carrot's plane is the shape's)
    carrot[:, 2] = rb[:, 2]
    out[rows] = carrot
    return out

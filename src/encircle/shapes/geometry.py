"""Planar geometry of closed curves: arc resampling, curve-to-curve distances, keep-out.

Curve distances (used by the elliptic kind's error report and by the benchmark): a closed
polyline is resampled evenly in arc length, and the distance of each sample to the other
polyline is the exact point-to-segment distance.  The other polyline is densified so that
no segment is longer than h (1/10 000 of its length); the nearest point then lies on a
segment with an end within (distance to the nearest vertex + h), and every segment next
to a vertex in that ball is tested (scipy's cKDTree finds them).

Keep-out (the interior of the shape less a margin, and the curve pushed outward by a
margin) works in the shape's own plane: points are rotated back by the tilt and projected
onto the plane, the posed curve is a dense polygon (shapely), and an outward offset is
brought back into NED by the tilt.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from encircle.errors import ShapeError
from encircle.shapes.curve import PosedCurve

#: Points of the dense polygon used for keep-out tests and offsets.
KEEPOUT_POINTS = 2048


def closed_lengths(poly: NDArray[np.float64]) -> NDArray[np.float64]:
    """Segment lengths (K,) of the closed polyline (K, 2), the closing segment last."""
    d = np.roll(poly, -1, axis=0) - poly
    out: NDArray[np.float64] = np.hypot(d[:, 0], d[:, 1])
    return out


def resample_closed(poly: ArrayLike, count: int) -> NDArray[np.float64]:
    """``count`` points (count, 2) evenly spaced in arc length along a closed polyline.

    Starts at the polyline's first vertex; zero-length segments are harmless.
    """
    p = np.asarray(poly, dtype=np.float64).reshape(-1, 2)
    seg = closed_lengths(p)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    if not s[-1] > 0.0:
        raise ShapeError("the curve has no length")
    q = np.vstack([p, p[:1]])
    u = s[-1] * np.arange(int(count)) / int(count)
    return np.stack([np.interp(u, s, q[:, 0]), np.interp(u, s, q[:, 1])], axis=-1)


def _even_vertices(poly: NDArray[np.float64], step: float) -> NDArray[np.float64]:
    """The closed polyline's vertices plus points every ``step`` of arc length, in order.

    The shape is unchanged (only vertices on its segments are added) and no segment is
    longer than ``step``.
    """
    seg = closed_lengths(poly)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    extra = np.arange(0.0, s[-1], step)
    both = np.unique(np.concatenate([s[:-1], extra]))
    q = np.vstack([poly, poly[:1]])
    return np.stack([np.interp(both, s, q[:, 0]), np.interp(both, s, q[:, 1])], axis=-1)


def _segment_sq(
    p: NDArray[np.float64], v: NDArray[np.float64], a: NDArray[np.int64]
) -> NDArray[np.float64]:
    """Squared distances from points p (..., 2) to segments v[a] → v[a + 1] (closed)."""
    pa = v[a]
    ab = v[(a + 1) % len(v)] - pa
    ap = p - pa
    den = np.maximum(np.sum(ab * ab, axis=-1), 1e-300)
    t = np.clip(np.sum(ap * ab, axis=-1) / den, 0.0, 1.0)
    diff = ap - t[..., None] * ab
    out: NDArray[np.float64] = np.sum(diff * diff, axis=-1)
    return out


def distance_to_polyline(points: ArrayLike, poly: ArrayLike) -> NDArray[np.float64]:
    """Distance (M,) from points (M, 2) to the closed polyline (K, 2), same unit."""
    from scipy.spatial import cKDTree

    p = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    v = np.asarray(poly, dtype=np.float64).reshape(-1, 2)
    length = float(closed_lengths(v).sum())
    if not length > 0.0:
        raise ShapeError("the curve has no length")
    step = length / 10000.0
    v = _even_vertices(v, step)
    k = len(v)
    tree = cKDTree(v)
    near = min(4, k)
    dist, nn = tree.query(p, k=near)
    dist = np.asarray(dist).reshape(len(p), -1)
    nn = np.asarray(nn, dtype=np.int64).reshape(len(p), -1)
    pp = p[:, None, :]
    best = np.minimum(_segment_sq(pp, v, (nn - 1) % k), _segment_sq(pp, v, nn)).min(axis=1)
    # the nearest point lies on a segment with an end within (nearest vertex + step); the
    # k nearest vertices cover that ball unless the k-th is inside it: those few points
    # (near vertex clusters) get every vertex of the ball
    reach = dist[:, 0] + 1.0001 * step
    full = np.nonzero(dist[:, -1] <= reach)[0] if near < k else np.zeros(0, dtype=np.int64)
    if full.size:
        balls = tree.query_ball_point(p[full], reach[full])
        counts = np.fromiter((len(b) for b in balls), dtype=np.int64, count=full.size)
        idx = np.fromiter((i for b in balls for i in b), dtype=np.int64, count=int(counts.sum()))
        owner = np.repeat(full, counts)
        sq = np.minimum(_segment_sq(p[owner], v, (idx - 1) % k), _segment_sq(p[owner], v, idx))
        np.minimum.at(best, owner, sq)
    out: NDArray[np.float64] = np.sqrt(best)
    return out


@dataclass(frozen=True)
class BoundaryError:
    """Distances between a reconstructed curve and the true one (both directions).

    abs_* are in the curves' unit; rel_* are divided by ``radius`` (the true curve's mean
    radius).  The mean is the symmetric mean (the average of the two directions' means,
    each over points evenly spaced in arc length); the max is the larger of the two
    directions' maxima (the Hausdorff distance); the variance is over all the distances
    of both directions (population variance).
    """

    abs_mean: float
    abs_max: float
    abs_var: float
    rel_mean: float
    rel_max: float
    rel_var: float
    radius: float

    def as_dict(self) -> dict[str, float]:
        """The six metrics (without the radius)."""
        d = asdict(self)
        d.pop("radius")
        return d

    @property
    def percent(self) -> float:
        """100 × rel_mean."""
        return 100.0 * self.rel_mean


def mean_radius(poly: ArrayLike) -> float:
    """Arc-length-weighted mean distance of a closed polyline (K, 2) from its area centroid."""
    p = np.asarray(poly, dtype=np.float64).reshape(-1, 2)
    q = np.roll(p, -1, axis=0)
    cross = p[:, 0] * q[:, 1] - q[:, 0] * p[:, 1]
    area = 0.5 * float(cross.sum())
    if abs(area) < 1e-300:
        centre = p.mean(axis=0)
    else:
        centre = np.array(
            [
                float(((p[:, 0] + q[:, 0]) * cross).sum()) / (6.0 * area),
                float(((p[:, 1] + q[:, 1]) * cross).sum()) / (6.0 * area),
            ]
        )
    seg = closed_lengths(p)
    mid = 0.5 * (p + q)
    r = np.hypot(mid[:, 0] - centre[0], mid[:, 1] - centre[1])
    return float((r * seg).sum() / seg.sum())


def boundary_error(
    reconstructed: ArrayLike,
    true_curve: ArrayLike,
    radius: float,
    count: int = 8192,
    bound: bool = False,
) -> BoundaryError:
    """Symmetric nearest-point distances between two closed polylines (K, 2).

    Each polyline is resampled with ``count`` points evenly spaced in arc length and the
    distance of each point to the other polyline is measured (see the module docstring).
    ``radius`` (> 0) divides the absolute errors into relative ones.  With ``bound`` the
    max is an upper bound of the Hausdorff distance: the largest sampled distance plus
    half the larger sample spacing (the distance to a set is 1-Lipschitz, and every point
    of a polyline is within half a spacing of a sample).
    """
    if not (math.isfinite(radius) and radius > 0.0):
        raise ShapeError(f"the mean radius must be a finite number > 0, got {radius!r}")
    a = np.asarray(reconstructed, dtype=np.float64).reshape(-1, 2)
    b = np.asarray(true_curve, dtype=np.float64).reshape(-1, 2)
    if not (np.all(np.isfinite(a)) and np.all(np.isfinite(b))):
        raise ShapeError("curve points must be finite")
    da = distance_to_polyline(resample_closed(a, count), b)
    db = distance_to_polyline(resample_closed(b, count), a)
    both = np.concatenate([da, db])
    mean = 0.5 * (float(da.mean()) + float(db.mean()))
    worst = float(both.max())
    if bound:
        spacing = max(float(closed_lengths(a).sum()), float(closed_lengths(b).sum())) / count
        worst += 0.5 * spacing
    var = float(both.var())
    return BoundaryError(mean, worst, var, mean / radius, worst / radius, var / radius**2, radius)


# -- keep-out ----------------------------------------------------------------------------


def _polygon(shape: PosedCurve, count: int) -> Any:
    """The posed planar curve as a valid shapely (Multi)Polygon."""
    import shapely

    poly = shapely.Polygon(shape.planar_polyline(count))
    if not poly.is_valid:
        poly = shapely.make_valid(poly)
    return poly


def _region(shape: PosedCurve, margin_m: float) -> Any:
    """The interior shrunk by ``margin_m``, prepared; cached on the (immutable) shape."""
    import shapely

    cache: dict[float, Any] = shape.__dict__.setdefault("_keepout_regions", {})
    if margin_m not in cache:
        region = _polygon(shape, KEEPOUT_POINTS)
        if margin_m > 0.0:
            region = region.buffer(-margin_m)
        if not region.is_empty:
            shapely.prepare(region)
        cache[margin_m] = region
    return cache[margin_m]


def interior_contains(
    shape: PosedCurve, points_ned: ArrayLike, margin_m: float = 0.0
) -> NDArray[np.bool_]:
    """Whether each point (M, 3) m NED lies inside the shape's interior less a margin.

    Planar test in the shape's own plane: the points are rotated back by the tilt and
    projected onto the plane; the interior is the posed curve (a polygon of
    ``KEEPOUT_POINTS`` points) shrunk by ``margin_m`` >= 0.  Points within the margin of
    the curve, and points outside, are False.  Returns (M,) bool.  The region is built
    once per shape and margin (cached on the shape), so a call per simulation step costs
    only the point tests.
    """
    import shapely

    if not (math.isfinite(margin_m) and margin_m >= 0.0):
        raise ShapeError(f"the keep-out margin must be a finite number >= 0, got {margin_m!r}")
    flat = shape.flatten_ned(points_ned)
    region = _region(shape, float(margin_m))
    if region.is_empty:
        return np.zeros(len(flat), dtype=bool)
    out: NDArray[np.bool_] = np.asarray(
        shapely.contains_xy(region, flat[:, 0], flat[:, 1]), dtype=bool
    )
    return out


def offset_curve_ned(shape: PosedCurve, margin_m: float, count: int) -> NDArray[np.float64]:
    """The curve pushed outward by ``margin_m`` >= 0 (count, 3) m NED, in its own plane.

    The outer boundary of the posed planar curve's polygon buffered by the margin (round
    joins), resampled evenly in arc length with ``count`` points, oriented like the curve
    (increasing bearing) and starting at the offset point nearest to the curve's start;
    then tilted into NED like the curve.  With margin 0 it is the curve itself.
    """
    if not (math.isfinite(margin_m) and margin_m >= 0.0):
        raise ShapeError(f"the keep-out margin must be a finite number >= 0, got {margin_m!r}")
    n = int(count)
    if n < 3:
        raise ShapeError(f"a closed polyline needs at least 3 points, got {count!r}")
    if margin_m == 0.0:
        return shape.curve_points_ned(n)
    region = _polygon(shape, KEEPOUT_POINTS).buffer(margin_m, quad_segs=32)
    if region.geom_type == "MultiPolygon":
        region = max(region.geoms, key=lambda g: g.area)
    ring = np.asarray(region.exterior.coords, dtype=np.float64)[:-1, :2]
    q = np.roll(ring, -1, axis=0)
    if float(np.sum(ring[:, 0] * q[:, 1] - q[:, 0] * ring[:, 1])) < 0.0:
        ring = ring[::-1]
    start = shape.planar_points(shape.arc_table.tau[:1])[0]
    k = int(np.argmin(np.hypot(ring[:, 0] - start[0], ring[:, 1] - start[1])))
    ring = np.roll(ring, -k, axis=0)
    return shape.lift_ned(resample_closed(ring, n))


__all__ = [
    "KEEPOUT_POINTS",
    "BoundaryError",
    "boundary_error",
    "distance_to_polyline",
    "interior_contains",
    "mean_radius",
    "offset_curve_ned",
    "resample_closed",
]

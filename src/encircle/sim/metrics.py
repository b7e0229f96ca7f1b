"""Formation metrics of a fleet snapshot (pure functions over (N, 3) NED arrays).

* angular spacing error: how far the gaps between drones consecutive in slot order,
  measured as planar bearings in the shape's plane, are from the ideal 2π/N (rad);
* nearest distance: distance (m) of each drone to its nearest other drone (3D).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from encircle.shapes import Pose, Shape
from encircle.shapes.transforms import rotate_vectors

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]


def planar_bearings(
    positions_ned: FloatArray, pose: Pose, offset_ned: FloatArray | None = None
) -> FloatArray:
    """Bearing (N,) rad of each drone in the shape's plane (the tilt undone).

    ``offset_ned`` (3,) is the shape centre relative to the original reference point (a
    moved reference); positions are (N, 3) m NED.
    """
    rel = np.asarray(positions_ned, dtype=np.float64)
    if offset_ned is not None:
        rel = rel - np.asarray(offset_ned, dtype=np.float64)
    if pose.tilt_angle_rad != 0.0:
        q = np.array(pose.quaternion, dtype=np.float64)
        q[1:] = -q[1:]
        rel = rotate_vectors(q, rel)
    return np.asarray(np.arctan2(rel[:, 1], rel[:, 0]))


def spacing_error(bearings_rad: FloatArray, slots: IntArray, fleet_size: int) -> float:
    """Max |gap - ideal gap| (rad) between drones consecutive in slot order.

    ``bearings_rad`` (M,) planar bearings, ``slots`` (M,) distinct slots of a fleet of
    ``fleet_size``; the ideal gap between slots k and k' is 2π(k' - k mod N)/N.  0 for
    fewer than two drones.
    """
    if len(slots) < 2:
        return 0.0
    order = np.argsort(slots)
    th = np.asarray(bearings_rad)[order]
    sl = np.asarray(slots)[order]
    gaps = np.mod(np.diff(np.concatenate([th, th[:1]])), 2.0 * math.pi)
    ideal = np.mod(np.diff(np.concatenate([sl, sl[:1] + fleet_size])), fleet_size)
    ideal_rad = np.where(ideal == 0, fleet_size, ideal) * (2.0 * math.pi / fleet_size)
    err = np.abs(gaps - ideal_rad)
    err = np.minimum(err, 2.0 * math.pi - err)
    return float(np.max(err))


def nearest_distances(positions_ned: FloatArray) -> FloatArray:
    """Distance (N,) m from each drone to its nearest other drone (inf when alone)."""
    p = np.asarray(positions_ned, dtype=np.float64)
    n = len(p)
    if n < 2:
        return np.full(n, np.inf)
    if n <= 48:  # the dense matrix is cheaper than a tree only for small fleets
        d = np.linalg.norm(p[:, None, :] - p[None, :, :], axis=2)
        np.fill_diagonal(d, np.inf)
        return np.asarray(d.min(axis=1))
    dist, _ = cKDTree(p).query(p, k=2)
    return np.asarray(dist[:, 1])


def close_pairs(positions_ned: FloatArray, ids: IntArray, radius_m: float) -> set[tuple[int, int]]:
    """Pairs (a, b), a < b, of drone ids closer than ``radius_m`` (m, 3D).

    ``positions_ned`` (N, 3) m, ``ids`` (N,) the drone ids of the rows.
    """
    p = np.asarray(positions_ned, dtype=np.float64)
    if len(p) < 2:
        return set()
    d = np.linalg.norm(p[:, None, :] - p[None, :, :], axis=2)
    i, j = np.nonzero(np.triu(d < radius_m, k=1))
    a, b = np.asarray(ids)[i], np.asarray(ids)[j]
    return {(int(min(x, y)), int(max(x, y))) for x, y in zip(a.tolist(), b.tolist(), strict=True)}


def slots_distinct(slots: IntArray, sizes: IntArray) -> bool:
    """True when every drone has a slot, the slots are distinct and all agree on N = M.

    ``slots``, ``sizes`` (M,) with -1 where unknown; True for an empty fleet.
    """
    s, n = np.asarray(slots), np.asarray(sizes)
    m = len(s)
    return bool(m == 0 or (np.all(s >= 0) and len(np.unique(s)) == m and np.all(n == m)))


def distance_to_curve(points_ned: FloatArray, curve_ned: FloatArray) -> FloatArray:
    """Distance (M,) m from each point (M, 3) to a densely sampled closed curve (K, 3).

    The curve is taken as its polyline (segments between consecutive samples, closed).
    """
    p = np.asarray(points_ned, dtype=np.float64).reshape(-1, 3)
    a = np.asarray(curve_ned, dtype=np.float64).reshape(-1, 3)
    b = np.roll(a, -1, axis=0)
    ab = b - a
    denom = np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-18)
    out = np.empty(len(p))
    for k in range(0, len(p), 256):  # bounded memory: (256, K, 3) at a time
        chunk = p[k : k + 256]
        ap = chunk[:, None, :] - a[None, :, :]
        u = np.clip(np.einsum("mkj,kj->mk", ap, ab) / denom, 0.0, 1.0)
        closest = a[None, :, :] + u[..., None] * ab[None, :, :]
        out[k : k + 256] = np.min(np.linalg.norm(chunk[:, None, :] - closest, axis=2), axis=1)
    return out


class FormationWindow:
    """Formation and spacing errors over the last ``horizon_s`` seconds of a run.

    Both hosts summarise a run the same way: every sample adds the per-drone formation
    errors (M,) m (inf for a drone without a target) and the angular spacing error (rad,
    NaN when the allocation is not consistent); :meth:`summary` gives the RMS and maximum
    error (inf if any sample in the window had an unknown target) and the maximum spacing
    error in degrees (inf if any sample had no consistent allocation).
    """

    def __init__(self, horizon_s: float = 10.0) -> None:
        self.horizon_s = horizon_s
        self._samples: list[tuple[float, FloatArray, float]] = []

    def add(self, time_s: float, errors_m: FloatArray, spacing_rad: float) -> None:
        """Add the sample at ``time_s`` (s) and drop those older than the horizon."""
        err = np.asarray(errors_m, dtype=np.float64)
        self._samples.append((time_s, np.where(np.isnan(err), np.inf, err), spacing_rad))
        horizon = time_s - self.horizon_s - 1e-9
        while self._samples and self._samples[0][0] < horizon:
            self._samples.pop(0)

    def summary(self, drones: int) -> dict[str, dict[str, float]]:
        """``{"formation_error_m": {"rms", "max"}, "spacing_error_deg": {"max"}}``.

        ``drones`` is the fleet size at the end (an empty window gives inf when > 0).
        """
        errs = [e for _, e, _ in self._samples]
        if errs and drones:
            stack = np.concatenate(errs)
            finite = np.isfinite(stack)
            rms = float(np.sqrt(np.mean(stack[finite] ** 2))) if np.all(finite) else math.inf
            mx = float(np.max(stack)) if len(stack) else math.inf
        else:
            rms = mx = math.inf if drones else 0.0
        spac = [s for _, _, s in self._samples]
        spacing_max = (
            math.degrees(max(spac)) if spac and not any(math.isnan(s) for s in spac) else math.inf
        )
        return {
            "formation_error_m": {"rms": rms, "max": mx},
            "spacing_error_deg": {"max": spacing_max},
        }


def path_deviation(
    positions_ned: FloatArray, shape: Shape, offset_ned: FloatArray | None = None
) -> FloatArray:
    """Relative deviation (M,) of a path from the shape: |p − M(θ_p)| / d(θ_p).

    ``positions_ned`` (M, 3) m; ``shape`` the posed :class:`~encircle.shapes.Shape`;
    θ_p is each point's planar bearing (:func:`planar_bearings`, tilt undone), so the
    deviation is measured along the ray from C, as in the paper's Figs. 17-19 (× 100 for
    percent).  ``offset_ned`` (3,): a moved C.
    """
    p = np.asarray(positions_ned, dtype=np.float64).reshape(-1, 3)
    off = np.zeros(3) if offset_ned is None else np.asarray(offset_ned, dtype=np.float64)
    theta = planar_bearings(p, shape.pose, off)
    m = shape.points_ned(theta) + off
    return np.asarray(np.linalg.norm(p - m, axis=1) / shape.distance(theta))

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

from encircle.shapes import Pose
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
    if n <= 200:
        d = np.linalg.norm(p[:, None, :] - p[None, :, :], axis=2)
        np.fill_diagonal(d, np.inf)
        return np.asarray(d.min(axis=1))
    dist, _ = cKDTree(p).query(p, k=2)
    return np.asarray(dist[:, 1])

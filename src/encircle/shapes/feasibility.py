"""Is a fleet too large for its shape?  The smallest distance between slot targets.

:func:`min_neighbour_distance_m` places the N slot targets on the posed shape and returns
the smallest distance between any two of them (3D, m), for the slots where the fleet
forms (offset 0).  Border following moves every slot along the shape; with
``offsets = K`` the pattern is also evaluated at K shifts spread over one slot period
(2π/N of bearing or L/N of arc) and the smallest of all is returned.  Any pair counts,
not only neighbours along the curve: on a shape with a narrow bay or finger two targets
facing each other across it can be closer than neighbours along it.

Below the avoidance's safety distance the formation cannot settle: the nearest guard
(radius ``AvoidanceConfig.guard_radius_m``, 2.5 m by default) pushes every pair closer
than that apart, so drones never reach targets that close (a fleet of 37 on a pear of
scale 8 m never forms).  :func:`feasibility_warning` says so, with what would fix it:
the scale that brings the distance up to the safety distance (distances scale linearly
with the pose's scale) and the largest fleet that fits at the current scale.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from encircle.errors import ShapeError
from encircle.shapes.curve import PosedCurve, Spacing
from encircle.shapes.spacing import check_spacing, fleet_points_ned

#: Shifts of the slot pattern per slot period to use for a fleet that follows the border.
FOLLOWING_OFFSETS = 8


def default_safety_distance_m() -> float:
    """The avoidance's guard radius (m) of the default controller configuration."""
    from encircle.control.config import AvoidanceConfig

    cfg = AvoidanceConfig()
    return float(cfg.guard_radius_m if cfg.guard_radius_m > 0.0 else cfg.min_threshold_m)


def _min_pair_distance(points: NDArray[np.float64]) -> float:
    if len(points) < 2:
        return math.inf
    from scipy.spatial import cKDTree

    dist, _ = cKDTree(points).query(points, k=2)
    return float(np.min(dist[:, 1]))


def min_neighbour_distance_m(
    shape: PosedCurve, drones: int, spacing: str | Spacing, *, offsets: int = 1
) -> float:
    """Smallest distance (m) between two of the N slot targets.

    ``offsets`` K >= 1: also at the K shifts j/K (j = 0..K-1) of one slot period that
    border following passes through (1: the formed pattern only).  ``inf`` for a single
    drone.  ShapeError for an unusable spacing (bearing on an
    elliptic shape) or N < 1.
    """
    n = int(drones)
    if n < 1:
        raise ShapeError(f"fleet size must be >= 1, got {drones!r}")
    sp = check_spacing(shape, spacing)
    k = int(offsets)
    if k < 1:
        raise ShapeError(f"offsets must be >= 1, got {offsets!r}")
    if n == 1:
        return math.inf
    return min(_min_pair_distance(fleet_points_ned(shape, n, sp, j / k)) for j in range(k))


def max_feasible_drones(
    shape: PosedCurve, spacing: str | Spacing, safety_distance_m: float, upper: int
) -> int:
    """Largest N <= ``upper`` whose targets keep ``safety_distance_m`` (1 if none does).

    Bisection on N (the distance falls as N grows, up to the small wobble of bearing
    spacing, so the answer is checked and stepped down until it holds).
    """
    lo, hi = 1, max(1, int(upper))
    if min_neighbour_distance_m(shape, hi, spacing) >= safety_distance_m:
        return hi
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if min_neighbour_distance_m(shape, mid, spacing) >= safety_distance_m:
            lo = mid
        else:
            hi = mid
    while lo > 1 and min_neighbour_distance_m(shape, lo, spacing) < safety_distance_m:
        lo -= 1
    return lo


def feasibility_warning(
    shape: PosedCurve, drones: int, spacing: str | Spacing, safety_distance_m: float
) -> str | None:
    """One-line warning when the slot targets come closer than the safety distance, else None.

    The text names the fleet, the distance, the safety distance and what to do:
    ``scale >= X m`` (the scale at which the smallest distance equals the safety distance)
    or ``at most M drones`` at the current scale.
    """
    if not (math.isfinite(safety_distance_m) and safety_distance_m > 0.0):
        raise ShapeError(
            f"the safety distance must be a finite number > 0, got {safety_distance_m!r}"
        )
    d = min_neighbour_distance_m(shape, drones, spacing)
    if d >= safety_distance_m:
        return None
    sp = Spacing(spacing)
    scale = shape.pose.scale
    if d > 0.0:
        need = math.ceil(scale * safety_distance_m / d * 100.0) / 100.0
        fix_scale = f"scale >= {need:g} m"
    else:
        fix_scale = "a larger scale"
    most = max_feasible_drones(shape, sp, safety_distance_m, int(drones) - 1)
    return (
        f"{int(drones)} drones with {sp.value} spacing come {d:.2f} m close on this shape "
        f"(scale {scale:g} m), below the {safety_distance_m:g} m safety distance: the "
        f"formation cannot settle; use {fix_scale}, or at most {most} drones"
    )


__all__ = [
    "FOLLOWING_OFFSETS",
    "default_safety_distance_m",
    "feasibility_warning",
    "max_feasible_drones",
    "min_neighbour_distance_m",
]

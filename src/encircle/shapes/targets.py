"""The one place that turns (slot, fleet size) into a point in space.

Every host computes its targets here: the simulator (all drones at once), the drone core
(its own slot and its neighbours' slots, N = 1 rows at a time), the fleet launcher's
metrics and ``encircle targets``.  A target is the shape's point at the slot's bearing,

    β_k = 2πk/N + φ        (φ: the border-following offset, rad, 0 when not following)
    M_k = offset + M(β_k)  (m, NED relative to the original reference point C)

optionally clamped so that it never lies below a floor (``max_down_m``: the largest NED
down coordinate allowed, e.g. home altitude + a minimum height).  With arc spacing the
same phase β_k/2π is a fraction of the curve's length from its start: slot k of N sits at
arc length kL/N + φL/2π (``spacing = "arc"``, both shape kinds; see
:mod:`encircle.shapes.spacing`).
"""

from __future__ import annotations

import math
from typing import Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]


class PointsShape(Protocol):
    """A posed shape: points at bearings and at arc fractions (both shape kinds)."""

    def points_ned(self, beta: ArrayLike) -> NDArray[np.float64]:
        """Points (M, 3) m NED relative to C at bearings ``beta`` (M,) rad."""
        ...

    def arc_points_ned(self, fractions: ArrayLike) -> NDArray[np.float64]:
        """Points (M, 3) m NED at arc-length fractions (M,) in [0, 1) from the start."""
        ...


def slot_bearings_of(slots: ArrayLike, sizes: ArrayLike, offset_rad: ArrayLike = 0.0) -> FloatArray:
    """Bearings β (M,) rad of slots ``slots`` (M,) in fleets of ``sizes`` (M,), plus ``offset_rad``.

    Rows with a negative slot or a size < 1 get NaN.
    """
    s = np.asarray(slots, dtype=np.float64).reshape(-1)
    n = np.asarray(sizes, dtype=np.float64).reshape(-1)
    off = np.broadcast_to(np.asarray(offset_rad, dtype=np.float64), s.shape)
    ok = (s >= 0) & (n >= 1) & (s < np.maximum(n, 1))
    safe_n = np.where(ok, n, 1.0)
    beta = 2.0 * math.pi * np.where(ok, s, 0.0) / safe_n + off
    return np.where(ok, beta, np.nan)


def slot_targets(
    shape: PointsShape,
    slots: ArrayLike,
    sizes: ArrayLike,
    *,
    offset_rad: ArrayLike = 0.0,
    centre_ned: ArrayLike | None = None,
    max_down_m: float | None = None,
    spacing: str = "bearing",
) -> FloatArray:
    """Targets (M, 3) m NED of slots ``slots`` (M,) of fleets ``sizes`` (M,) on ``shape``.

    Parameters
    ----------
    shape : Shape
        The posed shape (scale, rotation, tilt applied).
    slots, sizes : (M,) int arrays
        Slot k and fleet size N of each row; a row with k < 0, N < 1 or k >= N gets NaN.
    offset_rad : float or (M,) array
        Bearing offset φ (border following), rad.
    centre_ned : (3,) or (M, 3) array, optional
        Where the shape's reference point is, m NED relative to the frame's origin (a
        moved C); default the origin.
    max_down_m : float, optional
        Floor: the down coordinate of a target is at most this (NED, m).
    spacing : {"bearing", "arc"}
        Bearing 2πk/N + φ (polar shapes), or arc length (kL/N + φL/2π) along the curve.

    Returns
    -------
    (M, 3) array, NaN rows where the slot is unknown.
    """
    beta = slot_bearings_of(slots, sizes, offset_rad)
    out = np.full((len(beta), 3), np.nan)
    ok = ~np.isnan(beta)
    if np.any(ok):
        if spacing == "arc":
            out[ok] = shape.arc_points_ned(np.mod(beta[ok] / (2.0 * math.pi), 1.0))
        else:
            from encircle.shapes.spacing import check_spacing

            check_spacing(shape, spacing)  # type: ignore[arg-type]
            out[ok] = shape.points_ned(beta[ok])
    if centre_ned is not None:
        out += np.asarray(centre_ned, dtype=np.float64)
    if max_down_m is not None:
        np.minimum(out[:, 2], max_down_m, out=out[:, 2], where=ok)
    return out

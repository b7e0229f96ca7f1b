"""Where the slots sit on a shape: by bearing (the paper) or by arc length (both kinds).

* ``Spacing.BEARING``: slot k of N at bearing β_k = 2πk/N (:func:`slot_bearings`), the
  paper's meaning of "evenly spaced"; polar shapes only (an elliptic curve has no bearing
  function, and a non-star-shaped one meets some bearings more than once).
* ``Spacing.ARC``: slot k of N at arc length k·L/N + start_m from the curve's start
  (:mod:`encircle.shapes.curve`), equal distances along the border, the paper's other
  meaning (§1, §5.3).  ``start_m`` is what border following advances.

All functions are vectorised over slots: ``slots`` and ``sizes`` are (M,) arrays, so a
mixed fleet (drones that believe in different fleet sizes) is one call.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

from encircle.errors import ShapeError
from encircle.shapes.curve import PosedCurve, ShapeKind, Spacing

TWO_PI = 2.0 * math.pi


def parse_spacing(value: str | Spacing) -> Spacing:
    """``"bearing"`` / ``"arc"`` → :class:`Spacing` (ShapeError otherwise)."""
    try:
        return Spacing(value)
    except ValueError:
        raise ShapeError(f"spacing must be 'bearing' or 'arc', got {value!r}") from None


def check_spacing(shape: PosedCurve, spacing: str | Spacing) -> Spacing:
    """The spacing, refused (ShapeError) where the shape cannot use it."""
    sp = parse_spacing(spacing)
    if sp is Spacing.BEARING and shape.kind is not ShapeKind.POLAR:
        raise ShapeError(
            "bearing spacing needs a polar shape; an elliptic shape is spaced by arc length "
            "(use spacing 'arc')"
        )
    return sp


def _slots_sizes(slots: ArrayLike, sizes: ArrayLike) -> tuple[NDArray[np.float64], ...]:
    k = np.asarray(slots, dtype=np.float64).reshape(-1)
    n = np.broadcast_to(np.asarray(sizes, dtype=np.float64).reshape(-1), k.shape)
    if not (np.all(np.isfinite(k)) and np.all(np.isfinite(n))):
        raise ShapeError("slots and fleet sizes must be finite")
    if np.any(n < 1) or np.any(k < 0) or np.any(k >= n):
        raise ShapeError("each slot k must satisfy 0 <= k < N with fleet size N >= 1")
    return k, np.asarray(n, dtype=np.float64)


def arc_slot_fractions(
    shape: PosedCurve, slots: ArrayLike, sizes: ArrayLike, start_m: float = 0.0
) -> NDArray[np.float64]:
    """Arc fractions (M,) in [0, 1) of slots k (M,) of fleets of sizes N (M,)."""
    k, n = _slots_sizes(slots, sizes)
    if not math.isfinite(start_m):
        raise ShapeError("start_m must be finite")
    out: NDArray[np.float64] = np.mod(k / n + float(start_m) / shape.length_m, 1.0)
    return out


def arc_slot_points_ned(
    shape: PosedCurve, slots: ArrayLike, sizes: ArrayLike, start_m: float = 0.0
) -> NDArray[np.float64]:
    """Targets (M, 3) m NED relative to C: slot k of N at arc length k·L/N + start_m.

    slots (M,) and sizes (M,) (or a scalar size); ``start_m`` (m) moves every slot along
    the curve in the direction of increasing bearing (border following).
    """
    from encircle.shapes.targets import slot_targets

    k, n = _slots_sizes(slots, sizes)
    if not math.isfinite(start_m):
        raise ShapeError("start_m must be finite")
    phase = TWO_PI * float(start_m) / shape.length_m
    return slot_targets(shape, k, n, offset_rad=phase, spacing=Spacing.ARC.value)


def bearing_slot_points_ned(
    shape: PosedCurve, slots: ArrayLike, sizes: ArrayLike, start_rad: float = 0.0
) -> NDArray[np.float64]:
    """Targets (M, 3) m NED: slot k of N at bearing 2πk/N + start_rad (polar shapes)."""
    from encircle.shapes.targets import slot_targets

    check_spacing(shape, Spacing.BEARING)
    k, n = _slots_sizes(slots, sizes)
    return slot_targets(shape, k, n, offset_rad=float(start_rad))


def fleet_points_ned(
    shape: PosedCurve, drones: int, spacing: str | Spacing, offset: float = 0.0
) -> NDArray[np.float64]:
    """The N targets (N, 3) of a whole fleet; ``offset`` in slot periods (0 <= offset < 1).

    ``offset`` shifts every slot by that fraction of the slot spacing (2π/N of bearing or
    L/N of arc): the positions border following passes through.
    """
    n = int(drones)
    if n < 1:
        raise ShapeError(f"fleet size must be >= 1, got {drones!r}")
    sp = check_spacing(shape, spacing)
    k = np.arange(n)
    if sp is Spacing.ARC:
        return arc_slot_points_ned(shape, k, n, offset * shape.length_m / n)
    return bearing_slot_points_ned(shape, k, n, offset * TWO_PI / n)


__all__ = [
    "arc_slot_fractions",
    "arc_slot_points_ned",
    "bearing_slot_points_ned",
    "check_spacing",
    "fleet_points_ned",
    "parse_spacing",
]

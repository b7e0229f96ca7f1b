"""What every shape kind shares: the posed closed curve, its length and arc-length points.

A shape kind supplies one function, its *unit curve* p(τ) (north, east) for a parameter
τ ∈ [0, 2π) (unit scale, before the pose): the polar kind p(τ) = d₀(τ)·(cos τ, sin τ),
the elliptic kind the two Fourier series x(τ), y(τ).  This module turns it into the posed
curve, the same way for both kinds:

    planar (pre-tilt) q(τ) = s·R(θ)·p(τ),   NED  M(τ) = R_tilt·(q_n, q_e, 0),

with s the pose's scale, R(θ) the planar rotation by θ (north towards east) and R_tilt the
quaternion tilt (:mod:`encircle.shapes.transforms`).

**Arc length.**  The posed curve is sampled on a dense uniform grid of τ (``_ARC_MIN``
points at least, and 32 per highest harmonic); the chord lengths give the cumulative arc
length s(τ) and the length L (relative error ≈ h²κ²/24, far below 10⁻⁶ for the grids
used).  A point at arc length s is found by inverting s(τ) linearly between grid points
and then evaluating the curve *exactly* at that τ, so every returned point lies on the
reconstructed curve.

**The curve's start** is where the posed planar curve (before the tilt) crosses the ray
from C towards bearing 0 (north); where it crosses more than once (a non-star-shaped
curve), the outermost crossing; where the ray misses the curve (C outside it), the curve
point of smallest |bearing|.  For a polar shape this is exactly M(β = 0), slot 0 of the
paper's bearing spacing.  The start therefore stays at north when the shape is rotated,
as the bearing slots do.  Arc fractions f ∈ [0, 1) are measured from the start in the
direction of increasing bearing (the polar kind's direction; elliptic contours are
oriented the same way at analysis).
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np
from numpy.typing import ArrayLike, NDArray

from encircle.errors import ShapeError
from encircle.shapes.transforms import Pose, rotate_vectors

TWO_PI = 2.0 * math.pi

#: Smallest dense grid (points) used for the arc-length table.
_ARC_MIN = 16384
#: Grid points per harmonic number of the highest kept harmonic.
_ARC_PER_HARMONIC = 64


class ShapeKind(enum.StrEnum):
    """How a shape is described: a polar signature d(β), or elliptic Fourier descriptors."""

    POLAR = "polar"
    ELLIPTIC = "elliptic"


class Spacing(enum.StrEnum):
    """What "evenly spaced" means for the slots.

    ``BEARING``: slot k of N at bearing 2πk/N (the paper; polar shapes only).
    ``ARC``: slot k of N at arc length kL/N from the curve's start (both kinds).
    """

    BEARING = "bearing"
    ARC = "arc"


@dataclass(frozen=True, eq=False)
class ArcTable:
    """Dense arc-length table of a posed curve.

    tau : (J + 1,) rad — uniform parameter grid starting at the curve's start τ_s and
        ending at τ_s + 2π.
    s : (J + 1,) m — arc length from the start at each grid point (s[0] = 0, s[-1] = L).
    """

    tau: NDArray[np.float64]
    s: NDArray[np.float64]

    @property
    def length_m(self) -> float:
        """L, the length of the closed curve (m)."""
        return float(self.s[-1])


class PosedCurve:
    """Mixin of the posed-curve interface; a kind defines ``pose`` and ``unit_points``.

    Subclasses are frozen dataclasses; the arc table is computed once per instance.
    """

    pose: Pose

    # -- to be provided by each kind -------------------------------------------------
    @property
    def kind(self) -> ShapeKind:
        """The shape kind."""
        raise NotImplementedError

    def unit_points(self, tau: ArrayLike) -> NDArray[np.float64]:
        """Unit-scale planar curve p(τ) (M, 2) (north, east), before the pose."""
        raise NotImplementedError

    @property
    def max_harmonic(self) -> int:
        """Highest harmonic number of the description (sets the density of the table)."""
        raise NotImplementedError

    def points_ned(self, beta: ArrayLike) -> NDArray[np.float64]:
        """Targets (M, 3) m NED at slot angles β (M,) rad (a bearing for the polar kind)."""
        raise NotImplementedError

    def _start_parameter(self) -> float | None:
        """τ of the curve's start if the kind knows it exactly (None: search for it)."""
        return None

    # -- shared ----------------------------------------------------------------------
    def planar_points(self, tau: ArrayLike) -> NDArray[np.float64]:
        """Posed planar curve q(τ) = s·R(θ)·p(τ) (M, 2) in m (north, east), before tilt."""
        p = self.unit_points(tau)
        c, s = math.cos(self.pose.rotation_rad), math.sin(self.pose.rotation_rad)
        out = np.empty_like(p)
        out[:, 0] = self.pose.scale * (c * p[:, 0] - s * p[:, 1])
        out[:, 1] = self.pose.scale * (s * p[:, 0] + c * p[:, 1])
        return out

    def lift_ned(self, planar: ArrayLike) -> NDArray[np.float64]:
        """Planar points (M, 2) (north, east) of the shape's plane → NED (M, 3), tilted."""
        q = np.asarray(planar, dtype=np.float64).reshape(-1, 2)
        v = np.concatenate([q, np.zeros((len(q), 1))], axis=1)
        if self.pose.tilt_angle_rad != 0.0:
            v = rotate_vectors(self.pose.quaternion, v)
        return v

    def flatten_ned(self, points_ned: ArrayLike) -> NDArray[np.float64]:
        """NED points (M, 3) → (M, 2) coordinates in the shape's plane (tilt undone).

        The component along the plane's normal is dropped (orthogonal projection).
        """
        p = np.asarray(points_ned, dtype=np.float64).reshape(-1, 3)
        if self.pose.tilt_angle_rad != 0.0:
            p = p @ self.pose.tilt_matrix  # R^T p for each row
        out: NDArray[np.float64] = np.ascontiguousarray(p[:, :2])
        return out

    def points_at(self, tau: ArrayLike) -> NDArray[np.float64]:
        """Posed curve M(τ) (M, 3) in m, NED relative to C, at parameters τ (M,) rad."""
        return self.lift_ned(self.planar_points(tau))

    @cached_property
    def arc_table(self) -> ArcTable:
        """The dense arc-length table (computed once per shape)."""
        count = max(_ARC_MIN, _ARC_PER_HARMONIC * (self.max_harmonic + 1))
        start = self._start_parameter()
        if start is None:
            start = self._find_start(count)
        tau = start + TWO_PI * np.arange(count + 1) / count
        q = self.planar_points(tau)
        seg = np.hypot(np.diff(q[:, 0]), np.diff(q[:, 1]))
        s = np.concatenate([[0.0], np.cumsum(seg)])
        if not (np.isfinite(s[-1]) and s[-1] > 0.0):
            raise ShapeError("the shape's curve has no length")
        return ArcTable(tau, s)

    def _find_start(self, count: int) -> float:
        """τ of the outermost crossing of the bearing-0 ray (see the module docstring)."""
        tau = TWO_PI * np.arange(count + 1) / count
        q = self.planar_points(tau)
        n, e = q[:, 0], q[:, 1]
        cross = np.nonzero((np.sign(e[:-1]) != np.sign(e[1:])) | (e[:-1] == 0.0))[0]
        if cross.size:
            de = e[cross + 1] - e[cross]
            with np.errstate(divide="ignore", invalid="ignore"):
                w = np.where(de != 0.0, -e[cross] / de, 0.0)
            north = n[cross] + w * (n[cross + 1] - n[cross])
            ok = north > 0.0
            if ok.any():
                k = int(cross[ok][np.argmax(north[ok])])
                return self._refine_crossing(float(tau[k]), float(tau[k + 1]))
        bearing = np.abs(np.arctan2(e[:-1], n[:-1]))
        radius = np.hypot(n[:-1], e[:-1])
        order = np.lexsort((-radius, np.round(bearing, 12)))
        return float(tau[int(order[0])])

    def _refine_crossing(self, lo: float, hi: float) -> float:
        """Bisection of east(τ) = 0 on [lo, hi] (a sign change or a zero at lo)."""
        e_lo = float(self.planar_points(np.array([lo]))[0, 1])
        if e_lo == 0.0:
            return lo
        for _ in range(60):
            mid = 0.5 * (lo + hi)
            e_mid = float(self.planar_points(np.array([mid]))[0, 1])
            if e_mid == 0.0:
                return mid
            if (e_mid > 0.0) == (e_lo > 0.0):
                lo, e_lo = mid, e_mid
            else:
                hi = mid
            if hi - lo < 1e-15:
                break
        return 0.5 * (lo + hi)

    @property
    def length_m(self) -> float:
        """Length L of the posed closed curve (m); the tilt is a rotation, so it keeps L."""
        return self.arc_table.length_m

    def arc_parameters(self, fractions: ArrayLike) -> NDArray[np.float64]:
        """Parameters τ (M,) of the points at arc fractions f (M,) of L from the start.

        Fractions are taken modulo 1 (so f = 1 is the start again).
        """
        f = np.asarray(fractions, dtype=np.float64).reshape(-1)
        if not np.all(np.isfinite(f)):
            raise ShapeError("arc fractions must be finite")
        table = self.arc_table
        s = np.mod(f, 1.0) * table.length_m
        out: NDArray[np.float64] = np.interp(s, table.s, table.tau)
        return out

    def arc_points_ned(self, fractions: ArrayLike) -> NDArray[np.float64]:
        """Points (M, 3) m NED at arc fractions f (M,) ∈ [0, 1) of L from the curve's start."""
        return self.points_at(self.arc_parameters(fractions))

    def arc_tangents_ned(self, fractions: ArrayLike) -> NDArray[np.float64]:
        """Unit tangents (M, 3) NED of the curve at arc fractions f (M,), direction of travel.

        Central difference in τ (step 10⁻⁶ rad, error ≈ 10⁻¹² relative).
        """
        tau = self.arc_parameters(fractions)
        h = 1e-6
        d = self.points_at(tau + h) - self.points_at(tau - h)
        norm = np.linalg.norm(d, axis=1, keepdims=True)
        out: NDArray[np.float64] = d / np.maximum(norm, 1e-300)
        return out

    def arc_normals_ned(self, fractions: ArrayLike) -> NDArray[np.float64]:
        """Unit inward normals (M, 3) NED at arc fractions f (M,), in the shape's plane.

        The curve runs with the interior on its left (positive area in (north, east)), so
        the inward normal is the planar tangent turned +90°: (−t_e, t_n), then tilted.
        """
        tau = self.arc_parameters(fractions)
        h = 1e-6
        d = self.planar_points(tau + h) - self.planar_points(tau - h)
        d /= np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-300)
        return self.lift_ned(np.stack([-d[:, 1], d[:, 0]], axis=-1))

    def nearest_arc_fractions(self, points_ned: ArrayLike) -> NDArray[np.float64]:
        """Arc fraction (M,) in [0, 1) of the curve point nearest to each point (M, 3) NED.

        Planar, in the shape's plane (points projected); exact projection onto the chords
        of the arc table (error of the order of the chord sag, far below a millimetre).
        For along/across-curve errors: along = (f_target − f) wrapped, times L.
        """
        from scipy.spatial import cKDTree

        table = self.arc_table
        if "_arc_tree" not in self.__dict__:
            self.__dict__["_arc_tree"] = (
                cKDTree(self.planar_points(table.tau[:-1])),
                self.planar_points(table.tau),
            )
        tree, q = self.__dict__["_arc_tree"]
        p = self.flatten_ned(points_ned)
        _, idx = tree.query(p)
        idx = np.asarray(idx, dtype=np.int64)
        count = len(table.tau) - 1
        best_s = np.zeros(len(p))
        best_d = np.full(len(p), np.inf)
        for a in ((idx - 1) % count, idx):
            pa, ab = q[a], q[a + 1] - q[a]
            den = np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-300)
            t = np.clip(np.einsum("ij,ij->i", p - pa, ab) / den, 0.0, 1.0)
            dist = np.hypot(*(pa + t[:, None] * ab - p).T)
            s = table.s[a] + t * (table.s[a + 1] - table.s[a])
            better = dist < best_d
            best_d = np.where(better, dist, best_d)
            best_s = np.where(better, s, best_s)
        out: NDArray[np.float64] = np.mod(best_s / table.length_m, 1.0)
        return out

    def curve_points_ned(self, count: int) -> NDArray[np.float64]:
        """Dense closed polyline (count, 3) m NED: ``count`` points evenly spaced in arc
        length from the curve's start (the closing point is not repeated)."""
        n = int(count)
        if n < 3:
            raise ShapeError(f"a closed polyline needs at least 3 points, got {count!r}")
        return self.arc_points_ned(np.arange(n, dtype=np.float64) / n)

    def planar_polyline(self, count: int) -> NDArray[np.float64]:
        """The same polyline in the shape's plane (count, 2) (north, east before tilt)."""
        n = int(count)
        if n < 3:
            raise ShapeError(f"a closed polyline needs at least 3 points, got {count!r}")
        return self.planar_points(self.arc_parameters(np.arange(n, dtype=np.float64) / n))


__all__ = ["ArcTable", "PosedCurve", "ShapeKind", "Spacing"]

"""Elliptic Fourier descriptors (Kuhl & Giardina 1982) of any simple closed contour.

The contour is the closed polyline through the given points (north, east), taken as the
periodic function (x(t), y(t)) of a parameter t ∈ [0, T).  Kuhl & Giardina use the arc
length, t = s; its Fourier coefficients are then exact closed-form sums over the
segments p = 1..K (Δx_p, Δy_p, Δt_p, t_p the cumulative parameter):

    a_n = T/(2n²π²) Σ_p Δx_p/Δt_p [cos(2πn t_p/T) − cos(2πn t_{p−1}/T)]
    b_n = T/(2n²π²) Σ_p Δx_p/Δt_p [sin(2πn t_p/T) − sin(2πn t_{p−1}/T)]

and c_n, d_n likewise with Δy_p; the DC terms are the means A_0 = (1/T) ∫ x dt =
(1/T) Σ_p Δt_p (x_{p−1} + x_p)/2 and C_0 likewise.  The reconstruction with harmonics
n = 0..H−1 is, with τ = 2πt/T,

    x(τ) = Σ a_n cos nτ + b_n sin nτ,   y(τ) = Σ c_n cos nτ + d_n sin nτ   (b_0 = d_0 = 0).

Robustness, by construction rather than by luck:

* **repeated points** (consecutive duplicates, the closing duplicate) are zero-length
  segments; they are removed before the sums, so no 0/0 can occur;
* **unevenly spaced points** are what the formulas are for: each segment has its own Δt;
* **start point and orientation**: the contour is oriented so that its signed area in
  (north, east) is positive (the direction of increasing bearing, as the polar kind) and
  rolled to start where it crosses the ray from C towards north (the outermost crossing;
  where that ray misses, the vertex of smallest |bearing|).  The descriptors therefore do
  not depend on the order in which the points were given, up to rounding.

**Corner weighting.**  Instead of the plain arc length the parameter may dwell at each
vertex for μ·(L/2π)·|turn| (L the length, turn the turning angle at the vertex): the
curve then "waits" at its corners, which gives the truncated series more of its
resolution where the contour bends.  The formulas above still hold exactly (a dwell is a
segment with Δx = Δy = 0 and Δt > 0: it only shifts the times).  μ = 0 is Kuhl &
Giardina's arc length; :func:`design_elliptic` by default tries a few μ and keeps the one
with the smallest boundary error against the input (``corner_weight="auto"``).

**Uniform samples.**  The arc length is the right parameter for a polygon, but a curve
given as uniform samples of its own parameter (a polar signature sampled at uniform
bearings, a band-limited x(t), y(t) sampled at uniform t) is better served by that
parameter: ``parameter="samples"`` takes the points as the samples at τ_j = 2πj/M and
keeps the DFT's harmonics n < M/2, which reproduce a band-limited curve of degree < H
exactly (to rounding), where the arc-length series of the same curve is not band-limited.
The auto choice tries it too (when M >= 2H) and keeps it only where it fits the input
better.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from encircle.errors import ShapeError
from encircle.shapes.curve import PosedCurve, ShapeKind
from encircle.shapes.fourier import _series
from encircle.shapes.geometry import BoundaryError, boundary_error, mean_radius
from encircle.shapes.transforms import Pose

TWO_PI = 2.0 * math.pi

#: Corner weights μ tried by ``corner_weight="auto"``.
CORNER_WEIGHTS: tuple[float, ...] = (0.0, 0.01, 0.02, 0.03, 0.05, 0.1, 0.2)
#: Curve parameters: the (corner-weighted) arc length, or the points as uniform samples.
PARAMETERS: tuple[str, ...] = ("arc", "samples")
#: Default number of harmonics (n = 0..H-1), as for the polar kind.
DEFAULT_HARMONICS = 250
#: Largest number of harmonics accepted.
MAX_HARMONICS = 5000
_ROW_CHUNK = 1024
#: Points of each curve in the reported boundary error.
_FINAL_POINTS = 65536


def _frozen(a: ArrayLike, dtype: type, shape: tuple[int, ...]) -> NDArray[Any]:
    arr: NDArray[Any] = np.array(a, dtype=dtype, copy=True).reshape(shape)
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True, eq=False)
class EllipticHarmonics:
    """Kept elliptic Fourier descriptors.

    Attributes
    ----------
    index : (K,) int64, unique, >= 0, ascending — harmonic numbers n.
    coefficients : (K, 4) float64 — (a_n, b_n, c_n, d_n) per harmonic, in the unit of the
        contour (m for polygons); the DC row n = 0 holds (A_0, 0, C_0, 0).
    corner_weight : float — the μ the descriptors were computed with (informative).
    parameter : "arc" (Kuhl & Giardina, corner-weighted) or "samples" (informative).
    """

    index: NDArray[np.int64]
    coefficients: NDArray[np.float64]
    corner_weight: float = field(default=0.0)
    parameter: str = field(default="arc")

    def __post_init__(self) -> None:
        try:
            idx_f = np.asarray(self.index, dtype=np.float64).reshape(-1)
            coef = np.asarray(self.coefficients, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise ShapeError(f"elliptic descriptors must be numeric arrays ({exc})") from None
        if idx_f.size == 0:
            raise ShapeError("at least one harmonic is needed")
        if coef.size != 4 * idx_f.size:
            raise ShapeError(
                f"elliptic descriptors need 4 coefficients per harmonic: {idx_f.size} "
                f"harmonics, {coef.size} coefficients"
            )
        coef = coef.reshape(-1, 4)
        if not np.all(np.isfinite(idx_f)) or np.any(idx_f != np.round(idx_f)) or idx_f.min() < 0:
            raise ShapeError("harmonic indices must be integers >= 0")
        if not np.all(np.isfinite(coef)):
            raise ShapeError("elliptic coefficients must be finite")
        idx = idx_f.astype(np.int64)
        order = np.argsort(idx, kind="stable")
        idx, coef = idx[order], coef[order]
        if np.any(np.diff(idx) == 0):
            raise ShapeError("harmonic indices must be unique")
        dc = idx == 0
        if np.any(coef[dc][:, [1, 3]] != 0.0):
            raise ShapeError("the DC row (n = 0) must have b_0 = d_0 = 0")
        w = float(self.corner_weight)
        if not (math.isfinite(w) and w >= 0.0):
            raise ShapeError(f"corner weight must be a finite number >= 0, got {w!r}")
        if self.parameter not in PARAMETERS:
            raise ShapeError(f"parameter must be 'arc' or 'samples', got {self.parameter!r}")
        object.__setattr__(self, "index", _frozen(idx, np.int64, (-1,)))
        object.__setattr__(self, "coefficients", _frozen(coef, np.float64, (-1, 4)))
        object.__setattr__(self, "corner_weight", w)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, EllipticHarmonics):
            return NotImplemented
        return (
            np.array_equal(self.index, other.index)
            and np.array_equal(self.coefficients, other.coefficients)
            and self.corner_weight == other.corner_weight
            and self.parameter == other.parameter
        )

    __hash__ = None  # type: ignore[assignment]

    def __len__(self) -> int:
        return int(self.index.size)

    @property
    def amplitude(self) -> NDArray[np.float64]:
        """Size of each harmonic (K,): the semi-major axis of its ellipse (|(A_0, C_0)| for DC).

        The largest singular value of [[a, b], [c, d]], i.e. the largest displacement the
        term adds to the curve.
        """
        c = self.coefficients
        m = c.reshape(-1, 2, 2)
        out = np.asarray(np.linalg.svd(m, compute_uv=False)[:, 0], dtype=np.float64)
        return out

    def select(self, mask: ArrayLike) -> EllipticHarmonics:
        """Keep the harmonics where the boolean ``mask`` (K,) is true."""
        m = np.asarray(mask, dtype=bool).reshape(-1)
        if not m.any():
            raise ShapeError("no harmonic left after selection")
        return EllipticHarmonics(
            self.index[m], self.coefficients[m], self.corner_weight, self.parameter
        )

    def lowest(self, count: int) -> EllipticHarmonics:
        """Keep n = 0..count-1."""
        if count < 1:
            raise ShapeError(f"the number of harmonics must be >= 1, got {count}")
        return self.select(self.index < count)

    def lanczos(self, cutoff: int | None = None) -> EllipticHarmonics:
        """Lanczos σ factors sinc(n/m) on every coefficient, m = ``cutoff`` or max n + 1."""
        m = int(self.index.max()) + 1 if cutoff is None else int(cutoff)
        if m < 1:
            raise ShapeError("Lanczos cutoff must be >= 1")
        sigma = np.sinc(self.index / m)
        return EllipticHarmonics(
            self.index, self.coefficients * sigma[:, None], self.corner_weight, self.parameter
        )

    def points(self, tau: ArrayLike) -> NDArray[np.float64]:
        """The curve (M, 2) (x = north, y = east) at parameters τ (M,) rad."""
        t = np.asarray(tau, dtype=np.float64).reshape(-1)
        if t.size == 0:
            return np.zeros((0, 2))
        if not np.all(np.isfinite(t)):
            raise ShapeError("curve parameters must be finite")
        c = self.coefficients
        # x = Re Σ (a − i b) e^{inτ},  y = Re Σ (c − i d) e^{inτ}
        x = _series(self.index, c[:, 0] - 1j * c[:, 1], t).real
        y = _series(self.index, c[:, 2] - 1j * c[:, 3], t).real
        return np.stack([x, y], axis=-1)


# -- contour preparation -----------------------------------------------------------------


def prepare_contour(
    points: ArrayLike, where: str = "contour", insert_start: bool = True
) -> NDArray[np.float64]:
    """Canonical closed polyline (K, 2) (north, east) of a contour given in any way.

    Removes consecutive repeated points (and the closing duplicate), checks the contour
    has >= 3 distinct points and an area, orients it to a positive signed area (increasing
    bearing) and rolls it to start at its crossing with the ray from the origin C towards
    north (the outermost crossing, inserted as a vertex), or where that ray misses, at the
    vertex of smallest |bearing|.  With ``insert_start=False`` (uniform samples, whose
    spacing must be kept) it starts at the vertex that begins the crossing segment
    instead.  Raises ShapeError naming ``where``.
    """
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 2:
        raise ShapeError(f"{where}: contour points must be an (M, 2) array of (north, east)")
    if not np.all(np.isfinite(p)):
        raise ShapeError(f"{where}: contour coordinates must be finite numbers")
    keep = np.ones(len(p), dtype=bool)
    keep[1:] = np.any(p[1:] != p[:-1], axis=1)
    p = p[keep]
    while len(p) > 1 and np.array_equal(p[0], p[-1]):
        p = p[:-1]
    if len(p) < 3:
        raise ShapeError(f"{where}: a contour needs at least 3 distinct points, got {len(p)}")
    q = np.roll(p, -1, axis=0)
    area2 = float(np.sum(p[:, 0] * q[:, 1] - q[:, 0] * p[:, 1]))
    size = float(np.max(np.abs(p - p.mean(axis=0))))
    if not abs(area2) > 1e-12 * size * size:
        raise ShapeError(f"{where}: the contour has no area")
    if area2 < 0.0:
        p = p[::-1].copy()
    return _roll_to_start(p, insert_start)


def _roll_to_start(p: NDArray[np.float64], insert: bool = True) -> NDArray[np.float64]:
    q = np.roll(p, -1, axis=0)
    e0, e1 = p[:, 1], q[:, 1]
    spans = ((e0 <= 0.0) & (e1 > 0.0)) | ((e0 >= 0.0) & (e1 < 0.0))
    best: tuple[float, int, float] | None = None
    for j in np.nonzero(spans)[0]:
        de = float(e1[j] - e0[j])
        w = 0.0 if de == 0.0 else float(-e0[j] / de)
        north = float(p[j, 0] + w * (q[j, 0] - p[j, 0]))
        if north > 0.0 and (best is None or north > best[0]):
            best = (north, int(j), w)
    if best is None:
        bearing = np.abs(np.arctan2(p[:, 1], p[:, 0]))
        first = int(np.lexsort((-np.hypot(p[:, 0], p[:, 1]), bearing))[0])
        return np.roll(p, -first, axis=0)
    north, k, w = best
    if not insert:
        return np.roll(p, -k, axis=0)
    rolled = np.roll(p, -(k + 1), axis=0)  # starts at the segment's end vertex
    start = np.array([[north, 0.0]])
    if w <= 0.0:
        return np.roll(p, -k, axis=0)
    if w >= 1.0:
        return rolled
    return np.concatenate([start, rolled], axis=0)


def _parameter_steps(
    p: NDArray[np.float64], corner_weight: float
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Per-step (Δx, Δy, Δt) of the closed polyline with dwells, and vertex times (K,)."""
    d = np.roll(p, -1, axis=0) - p
    ds = np.hypot(d[:, 0], d[:, 1])
    if corner_weight > 0.0:
        heading = np.arctan2(d[:, 1], d[:, 0])
        turn = np.abs(np.angle(np.exp(1j * (heading - np.roll(heading, 1)))))
        dwell = corner_weight * float(ds.sum()) / TWO_PI * turn
    else:
        dwell = np.zeros_like(ds)
    # step 2p: dwell at vertex p; step 2p + 1: segment p (vertex p to p + 1)
    dt = np.stack([dwell, ds], axis=1).reshape(-1)
    dx = np.stack([np.zeros_like(ds), d[:, 0]], axis=1).reshape(-1)
    dy = np.stack([np.zeros_like(ds), d[:, 1]], axis=1).reshape(-1)
    t = np.concatenate([[0.0], np.cumsum(dt)])
    vertex_t = t[0:-1:2] + 0.5 * dwell
    keep = dt > 0.0
    return dx[keep], dy[keep], dt[keep], vertex_t


def analyze_contour(
    points: ArrayLike,
    harmonics: int = DEFAULT_HARMONICS,
    *,
    corner_weight: float = 0.0,
    parameter: str = "arc",
    where: str = "contour",
) -> EllipticHarmonics:
    """Elliptic Fourier descriptors n = 0..harmonics-1 of the closed polyline (M, 2).

    ``points`` are (north, east) in any unit (m for polygons), any start point, either
    orientation, possibly repeated (see :func:`prepare_contour`).  ``corner_weight`` μ >= 0
    (see the module docstring; 0 is the plain arc length).  ``parameter="samples"``
    takes the points as uniform samples (needs harmonics <= M/2; μ unused).
    """
    count = int(harmonics)
    if not 1 <= count <= MAX_HARMONICS:
        raise ShapeError(f"the number of harmonics must be in 1..{MAX_HARMONICS}, got {count}")
    if not (math.isfinite(corner_weight) and corner_weight >= 0.0):
        raise ShapeError(f"corner weight must be a finite number >= 0, got {corner_weight!r}")
    if parameter not in PARAMETERS:
        raise ShapeError(f"parameter must be 'arc' or 'samples', got {parameter!r}")
    if parameter == "samples":
        return _analyze_samples(prepare_contour(points, where, insert_start=False), count, where)
    return _analyze_prepared(prepare_contour(points, where), count, corner_weight)


def _analyze_samples(p: NDArray[np.float64], count: int, where: str) -> EllipticHarmonics:
    """DFT of the points as uniform samples τ_j = 2πj/M, harmonics n = 0..count-1 < M/2."""
    m = len(p)
    if count > m // 2:
        raise ShapeError(
            f"{where}: {count} harmonics from {m} uniform samples: at most {m // 2} (Nyquist)"
        )
    z = np.fft.fft(p[:, 0])[:count] / m
    w = np.fft.fft(p[:, 1])[:count] / m
    coef = np.zeros((count, 4))
    coef[:, 0], coef[:, 1] = 2.0 * z.real, -2.0 * z.imag
    coef[:, 2], coef[:, 3] = 2.0 * w.real, -2.0 * w.imag
    coef[0] = (z[0].real, 0.0, w[0].real, 0.0)
    return EllipticHarmonics(np.arange(count), coef, 0.0, "samples")


def _analyze_prepared(
    p: NDArray[np.float64], count: int, corner_weight: float
) -> EllipticHarmonics:
    dx, dy, dt, _ = _parameter_steps(p, corner_weight)
    t = np.concatenate([[0.0], np.cumsum(dt)])
    period = float(t[-1])
    sx, sy = dx / dt, dy / dt
    x = p[0, 0] + np.concatenate([[0.0], np.cumsum(dx)])
    y = p[0, 1] + np.concatenate([[0.0], np.cumsum(dy)])
    a0 = float(np.sum(dt * (x[:-1] + x[1:]))) / (2.0 * period)
    c0 = float(np.sum(dt * (y[:-1] + y[1:]))) / (2.0 * period)
    coef = np.zeros((count, 4))
    coef[0] = (a0, 0.0, c0, 0.0)
    if count > 1:
        n = np.arange(1, count, dtype=np.float64)
        phase = TWO_PI * t / period  # (P + 1,)
        z = np.exp(1j * np.multiply.outer(n, phase))  # (H - 1, P + 1)
        dz = z[:, 1:] - z[:, :-1]
        k = period / (2.0 * n * n * math.pi**2)
        ax = k * (dz @ sx)
        ay = k * (dz @ sy)
        coef[1:, 0], coef[1:, 1] = ax.real, ax.imag
        coef[1:, 2], coef[1:, 3] = ay.real, ay.imag
    return EllipticHarmonics(np.arange(count), coef, corner_weight)


# -- the posed shape ---------------------------------------------------------------------


@dataclass(frozen=True)
class EllipticShape(PosedCurve):
    """A closed curve described by elliptic Fourier descriptors, posed in 3D.

    harmonics : the descriptors at unit scale (the contour's own unit; pose not applied).
    pose : scale, planar rotation about C, tilt (the same as the polar kind).

    The curve parameter τ is the descriptors' own (not a bearing).  ``points_ned(beta)``
    reads a slot angle β as an arc-length phase: the target at arc fraction β/2π from
    the curve's start, so the bearings 2πk/N of the paper's slots become the arc-spaced
    slots kL/N, and a bearing that advances (border following) moves along the curve.
    """

    harmonics: EllipticHarmonics
    pose: Pose = field(default_factory=Pose)

    def __post_init__(self) -> None:
        if not isinstance(self.harmonics, EllipticHarmonics):
            raise ShapeError("EllipticShape.harmonics must be an EllipticHarmonics instance")
        if not isinstance(self.pose, Pose):
            raise ShapeError("EllipticShape.pose must be a Pose instance")

    @property
    def kind(self) -> ShapeKind:
        """Always :attr:`ShapeKind.ELLIPTIC`."""
        return ShapeKind.ELLIPTIC

    @property
    def max_harmonic(self) -> int:
        """Highest kept harmonic number."""
        return int(self.harmonics.index.max())

    def unit_points(self, tau: ArrayLike) -> NDArray[np.float64]:
        """Unit-scale planar curve (M, 2) (north, east) at parameters τ (M,)."""
        return self.harmonics.points(tau)

    def points_ned(self, beta: ArrayLike) -> NDArray[np.float64]:
        """Targets (M, 3) m NED at arc phases β (M,) rad: arc fraction β/2π from the start."""
        b = np.asarray(beta, dtype=np.float64).reshape(-1)
        return self.arc_points_ned(b / TWO_PI)

    def with_pose(self, pose: Pose) -> EllipticShape:
        """The same descriptors under another pose."""
        return EllipticShape(self.harmonics, pose)


# -- design: pruning, smoothing, error ---------------------------------------------------


Criterion = Literal["mean", "max"]
CRITERIA: tuple[str, ...] = ("mean", "max")


def reconstruct_polyline(h: EllipticHarmonics, count: int | None = None) -> NDArray[np.float64]:
    """The unit-scale reconstruction as a dense closed polyline (J, 2), evenly spaced in
    arc length (points evaluated exactly on the curve; J defaults to max(8192, 32·n_max)).

    With corner weighting the parameter slows down at corners, so points uniform in τ
    would cluster there; the arc-length spacing avoids that.
    """
    n = count if count is not None else max(8192, 32 * (int(h.index.max()) + 1))
    fine = 4 * n
    tau = TWO_PI * np.arange(fine + 1) / fine
    q = h.points(tau)
    s = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(q, axis=0).T))])
    if not s[-1] > 0.0:
        raise ShapeError("the reconstructed curve has no length")
    return h.points(np.interp(s[-1] * np.arange(n) / n, s, tau))


def prune_threshold(h: EllipticHarmonics, threshold: float) -> EllipticHarmonics:
    """Keep the harmonics whose ellipse semi-major axis is >= ``threshold`` (and DC)."""
    if not (math.isfinite(threshold) and threshold >= 0.0):
        raise ShapeError(f"threshold must be a finite number >= 0, got {threshold!r}")
    return h.select((h.amplitude >= threshold) | (h.index == 0))


def pointwise_errors(
    h: EllipticHarmonics, contour: NDArray[np.float64], order: NDArray[np.int64]
) -> NDArray[np.float64]:
    """Mean pointwise error (K,) at the contour's vertices of each prefix of ``order``.

    Prefix k keeps the harmonics ``order[:k+1]``; the error at a vertex is the distance
    between it and the reconstruction at the vertex's own parameter, averaged with the
    vertices' arc-length weights (half the two adjacent segments).
    """
    if h.parameter == "samples":
        tau = TWO_PI * np.arange(len(contour)) / len(contour)
    else:
        _, _, dt, vertex_t = _parameter_steps(contour, h.corner_weight)
        tau = TWO_PI * vertex_t / float(dt.sum())
    seg = np.hypot(*(np.roll(contour, -1, axis=0) - contour).T)
    weight = 0.5 * (seg + np.roll(seg, 1))
    weight = weight / weight.sum()
    n = h.index[order].astype(np.float64)
    c = h.coefficients[order]
    cx, cy = c[:, 0] - 1j * c[:, 1], c[:, 2] - 1j * c[:, 3]
    total = np.zeros(len(order))
    for start in range(0, tau.size, _ROW_CHUNK):
        sl = slice(start, start + _ROW_CHUNK)
        e = np.exp(1j * np.multiply.outer(tau[sl], n))
        x = np.cumsum((e * cx).real, axis=1)
        y = np.cumsum((e * cy).real, axis=1)
        dist = np.hypot(x - contour[sl, 0, None], y - contour[sl, 1, None])
        total += weight[sl] @ dist
    return total


def prune_error(
    h: EllipticHarmonics, contour: NDArray[np.float64], max_error: float, radius: float
) -> EllipticHarmonics:
    """Fewest harmonics (by decreasing size, DC first) whose mean pointwise error at the
    contour's vertices, divided by ``radius``, is <= ``max_error``."""
    if not (math.isfinite(max_error) and max_error > 0.0):
        raise ShapeError(f"the error budget must be a finite number > 0, got {max_error!r}")
    amp = np.where(h.index == 0, np.inf, h.amplitude)
    order = np.argsort(-amp, kind="stable")
    errors = pointwise_errors(h, contour, order) / radius
    ok = np.nonzero(errors <= max_error)[0]
    if ok.size == 0:
        raise ShapeError(
            f"no harmonic subset reaches a mean relative error <= {max_error:g} "
            f"(best with all {len(h)} harmonics: {errors.min():.3g}); raise the budget or "
            "--harmonics"
        )
    k = int(ok[0]) + 1
    return h.select(np.isin(h.index, h.index[order][:k]))


@dataclass(frozen=True, eq=False)
class EllipticDesign:
    """Result of :func:`design_elliptic`.

    shape : the posed elliptic shape.
    spectrum : all H analysed harmonics (before smoothing and pruning).
    error : boundary error of the kept harmonics against the input contour (unit scale:
        the contour's unit; relative errors divide by its mean radius).
    contour : (K, 2) the canonical input polyline (unit scale).
    reconstructed : (J, 2) the unit-scale reconstruction, dense.
    smoothed : whether Lanczos σ factors were applied.
    corner_weight : the μ used.
    """

    shape: EllipticShape
    spectrum: EllipticHarmonics
    error: BoundaryError
    contour: NDArray[np.float64]
    reconstructed: NDArray[np.float64]
    smoothed: bool
    corner_weight: float


def is_simple(h: EllipticHarmonics, count: int = 16384) -> bool:
    """Whether the reconstruction does not cross itself (shapely, ``count`` points uniform
    in τ: dense where the parameter dwells at corners, where small loops would form)."""
    import shapely

    ring = shapely.LinearRing(h.points(TWO_PI * np.arange(count) / count))
    return bool(ring.is_simple)


def _score(err: BoundaryError, criterion: str) -> float:
    return err.rel_mean if criterion == "mean" else err.rel_max


def design_elliptic(
    points: ArrayLike,
    *,
    harmonics: int | None = None,
    threshold: float | None = None,
    max_error: float | None = None,
    smooth: bool | Literal["auto"] = "auto",
    criterion: str = "mean",
    corner_weight: float | Literal["auto"] = "auto",
    parameter: str = "auto",
    pose: Pose | None = None,
    where: str = "contour",
    truth: ArrayLike | None = None,
) -> EllipticDesign:
    """Analyse a contour, keep harmonics, and measure the boundary error.

    ``harmonics`` H keeps n = 0..H-1 (default 250).  ``parameter``: "arc", "samples" or
    "auto" (both, "samples" only when M >= 2H); ``corner_weight`` (arc only): μ, or
    ``"auto"`` (each μ of :data:`CORNER_WEIGHTS`).  ``smooth``: Lanczos σ factors
    ``True``/``False``/``"auto"`` (both).  Of all these candidates the one with the
    smallest boundary error against the input by ``criterion`` is kept: ``"mean"`` the
    symmetric mean distance, ``"max"`` the Hausdorff distance; candidates whose
    reconstruction crosses itself (small loops where a corner-weighted series rings) come
    last, so a simple contour gets a simple curve where any candidate gives one.
    ``threshold`` (semi-major axis, unit scale) and ``max_error`` (mean pointwise error at
    the vertices over the mean radius) then prune inside those H.  ``truth`` (J, 2): where
    the true curve is known more finely than the input points (a built-in signature), the
    closed polyline the boundary errors are measured against; by default the input
    polyline itself.  The reported error uses 65 536 points per curve, and its max is an
    upper bound of the Hausdorff distance (:func:`~encircle.shapes.geometry.boundary_error`
    with ``bound``).
    """
    if smooth not in (True, False, "auto"):
        raise ShapeError(f"smoothing must be True, False or 'auto', got {smooth!r}")
    if criterion not in CRITERIA:
        raise ShapeError(f"smoothing criterion must be 'mean' or 'max', got {criterion!r}")
    if parameter not in (*PARAMETERS, "auto"):
        raise ShapeError(f"parameter must be 'arc', 'samples' or 'auto', got {parameter!r}")
    if threshold is not None and max_error is not None:
        raise ShapeError("give either a threshold or an error budget, not both")
    count = DEFAULT_HARMONICS if harmonics is None else int(harmonics)
    if not 1 <= count <= MAX_HARMONICS:
        raise ShapeError(f"the number of harmonics must be in 1..{MAX_HARMONICS}, got {count}")
    contour = prepare_contour(points, where)
    samples = prepare_contour(points, where, insert_start=False)
    reference = contour if truth is None else prepare_contour(truth, f"{where} (truth)")
    radius = mean_radius(reference)

    def measure(h: EllipticHarmonics) -> tuple[BoundaryError, NDArray[np.float64]]:
        # the reported error: dense, and its max an upper bound (see boundary_error)
        n = max(_FINAL_POINTS, 64 * (int(h.index.max()) + 1))
        rec = reconstruct_polyline(h, n)
        return boundary_error(rec, reference, radius, count=n, bound=True), rec

    def screen(h: EllipticHarmonics) -> tuple[bool, float]:
        # the choice between candidates, on half the points of the final measurement;
        # a reconstruction that crosses itself ranks after every one that does not
        rec = reconstruct_polyline(h, max(4096, 16 * (int(h.index.max()) + 1)))
        score = _score(boundary_error(rec, reference, radius, count=4096), criterion)
        return (not is_simple(h), score)

    weights: Sequence[float]
    if corner_weight == "auto":
        weights = CORNER_WEIGHTS
    else:
        w = float(corner_weight)
        if not (math.isfinite(w) and w >= 0.0):
            raise ShapeError(f"corner weight must be a finite number >= 0, got {corner_weight!r}")
        weights = (w,)
    spectra: list[EllipticHarmonics] = []
    if parameter in ("arc", "auto"):
        spectra += [_analyze_prepared(contour, count, w) for w in weights]
    if parameter == "samples" or (parameter == "auto" and count <= len(samples) // 2):
        spectra.append(_analyze_samples(samples, count, where))
    candidates: list[tuple[tuple[bool, float], EllipticHarmonics, EllipticHarmonics, bool]] = []
    for spectrum in spectra:
        options = [False, True] if smooth == "auto" else [bool(smooth)]
        for sm in options:
            h = spectrum.lanczos() if sm else spectrum
            candidates.append((screen(h), h, spectrum, sm))
    best = min(range(len(candidates)), key=lambda i: candidates[i][0])
    _, kept, spectrum, smoothed = candidates[best]
    if threshold is not None:
        kept = prune_threshold(kept, threshold)
    if max_error is not None:
        base = samples if kept.parameter == "samples" else contour
        kept = prune_error(kept, base, max_error, radius)
    error, rec = measure(kept)
    shape = EllipticShape(kept, pose or Pose())
    return EllipticDesign(shape, spectrum, error, contour, rec, smoothed, kept.corner_weight)


__all__ = [
    "CORNER_WEIGHTS",
    "CRITERIA",
    "DEFAULT_HARMONICS",
    "PARAMETERS",
    "EllipticDesign",
    "EllipticHarmonics",
    "EllipticShape",
    "analyze_contour",
    "design_elliptic",
    "is_simple",
    "pointwise_errors",
    "prepare_contour",
    "prune_error",
    "prune_threshold",
    "reconstruct_polyline",
]

"""Fourier analysis (eq. 1) and synthesis (eq. 3 and the exact real series) of signatures.

Conventions.  N samples d_t = d(β_t) on the grid β_t = 2πt/N, t = 0..N-1.  The complex
coefficients are a_n = FFT(d)_n / N (eq. 1), n = 0..⌊N/2⌋, stored as magnitude |a_n| and
phase φ_n = atan2(Im a_n, Re a_n).  Because d is real, a_{-n} = conj(a_n), so

    exact:  d(β) = a_0 + Σ_{n≥1} w_n |a_n| cos(nβ + φ_n),   w_n = 2, or 1 for n = N/2,

which equals d at every sample when all bins are kept (the Nyquist bin n = N/2 of an even
N appears once, hence its weight 1).  ``method="paper"`` is eq. (3) read literally, with
ε_0 = 1 and ε_n = 2 (the only reading that reproduces the paper's tables):

    X = Σ ε_n |a_n| cos(nβ + φ_n),  Y = Σ ε_n |a_n| sin(nβ + φ_n),  d = sqrt(X² + Y²),

i.e. d = |a_0 + 2 Σ a_n e^{inβ}|, the modulus of the one-sided ("analytic") series.  Its
real part X is the exact series; Y adds the Hilbert transform of the oscillating part, so
the modulus is biased upwards by about Y²/(2X) (see docs/shapes.md).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from encircle.errors import ShapeError

Method = Literal["exact", "paper"]
METHODS: tuple[str, ...] = ("exact", "paper")

#: Angles are evaluated in chunks of this many points (keeps the working set in cache).
_CHUNK = 8192


def _frozen(a: ArrayLike, dtype: type) -> NDArray[Any]:
    arr: NDArray[Any] = np.array(a, dtype=dtype, copy=True).reshape(-1)
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True, eq=False)
class Harmonics:
    """A set of kept Fourier harmonics of a signature.

    Attributes
    ----------
    index : (K,) int64, unique, >= 0 — harmonic numbers n (sorted ascending).
    magnitude : (K,) float64 >= 0 — |a_n|, a_n = FFT/N (same unit as the signature).
    phase : (K,) float64 rad — φ_n, so a_n = magnitude * exp(1j*phase).
    sample_count : int — N of the analysis (0 if unknown); only used to give the Nyquist
        bin n = N/2 its weight 1 in the exact series.
    """

    index: NDArray[np.int64]
    magnitude: NDArray[np.float64]
    phase: NDArray[np.float64]
    sample_count: int = field(default=0)

    def __post_init__(self) -> None:
        try:
            idx_f = np.asarray(self.index, dtype=np.float64).reshape(-1)
            mag = _frozen(self.magnitude, np.float64)
            ph = _frozen(self.phase, np.float64)
        except (TypeError, ValueError) as exc:
            raise ShapeError(f"harmonics must be numeric arrays ({exc})") from None
        if not (idx_f.size == mag.size == ph.size):
            raise ShapeError(
                f"harmonics arrays differ in length: index {idx_f.size}, "
                f"magnitude {mag.size}, phase {ph.size}"
            )
        if idx_f.size == 0:
            raise ShapeError("at least one harmonic is needed")
        if not np.all(np.isfinite(idx_f)) or np.any(idx_f != np.round(idx_f)) or idx_f.min() < 0:
            raise ShapeError("harmonic indices must be integers >= 0")
        if not (np.all(np.isfinite(mag)) and np.all(np.isfinite(ph))):
            raise ShapeError("harmonic magnitudes and phases must be finite")
        if np.any(mag < 0):
            raise ShapeError("harmonic magnitudes must be >= 0")
        idx = idx_f.astype(np.int64)
        order = np.argsort(idx, kind="stable")
        if np.any(np.diff(idx[order]) == 0):
            raise ShapeError("harmonic indices must be unique")
        n_samples = int(self.sample_count)
        if n_samples < 0:
            raise ShapeError("sample_count must be >= 0")
        if n_samples and int(idx.max()) > n_samples // 2:
            raise ShapeError(
                f"harmonic {int(idx.max())} exceeds the Nyquist limit {n_samples // 2} "
                f"of {n_samples} samples"
            )
        object.__setattr__(self, "index", _frozen(idx[order], np.int64))
        object.__setattr__(self, "magnitude", _frozen(mag[order], np.float64))
        object.__setattr__(self, "phase", _frozen(ph[order], np.float64))
        object.__setattr__(self, "sample_count", n_samples)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Harmonics):
            return NotImplemented
        return (
            self.sample_count == other.sample_count
            and np.array_equal(self.index, other.index)
            and np.array_equal(self.magnitude, other.magnitude)
            and np.array_equal(self.phase, other.phase)
        )

    __hash__ = None  # type: ignore[assignment]

    def __len__(self) -> int:
        return int(self.index.size)

    @property
    def coefficients(self) -> NDArray[np.complex128]:
        """Complex a_n = magnitude·exp(i·phase), shape (K,)."""
        out: NDArray[np.complex128] = self.magnitude * np.exp(1j * self.phase)
        return out

    @property
    def weights(self) -> NDArray[np.float64]:
        """Exact-series weights w_n (K,): 1 for n = 0 and the Nyquist bin, else 2."""
        w = np.where(self.index == 0, 1.0, 2.0)
        if self.sample_count and self.sample_count % 2 == 0:
            w = np.where(self.index == self.sample_count // 2, 1.0, w)
        return w

    @property
    def amplitude(self) -> NDArray[np.float64]:
        """Cosine amplitudes w_n·|a_n| (K,): the size of each term of the real series."""
        out: NDArray[np.float64] = self.weights * self.magnitude
        return out

    @classmethod
    def from_coefficients(
        cls, index: ArrayLike, coefficients: ArrayLike, sample_count: int = 0
    ) -> Harmonics:
        """Build from complex a_n (K,) at harmonic numbers ``index`` (K,)."""
        c = np.asarray(coefficients, dtype=np.complex128).reshape(-1)
        return cls(np.asarray(index), np.abs(c), np.angle(c), sample_count)

    def select(self, mask: ArrayLike) -> Harmonics:
        """Keep the harmonics where the boolean ``mask`` (K,) is true."""
        m = np.asarray(mask, dtype=bool)
        if not m.any():
            raise ShapeError("no harmonic left after selection")
        return Harmonics(self.index[m], self.magnitude[m], self.phase[m], self.sample_count)

    def scaled(self, scale: float) -> Harmonics:
        """Magnitudes multiplied by ``scale`` (> 0): the shape resized about C."""
        if not (math.isfinite(scale) and scale > 0):
            raise ShapeError(f"scale must be a finite number > 0, got {scale!r}")
        return Harmonics(self.index, self.magnitude * scale, self.phase, self.sample_count)

    def rotated(self, rotation_rad: float) -> Harmonics:
        """Planar rotation of the shape by ``rotation_rad`` (north towards east).

        d'(β) = d(β - θ): phases shift by -n·θ (no new DFT).
        """
        if not math.isfinite(rotation_rad):
            raise ShapeError("rotation must be finite")
        ph = np.angle(np.exp(1j * (self.phase - self.index * rotation_rad)))
        # keep DC (and any zero-magnitude term) phase untouched: exp/angle is exact there
        ph = np.where(self.index == 0, self.phase, ph)
        return Harmonics(self.index, self.magnitude, ph, self.sample_count)


def analyze(distance: ArrayLike) -> Harmonics:
    """DFT of N uniform samples d(2πt/N), t = 0..N-1 (eq. 1, a_n = FFT/N).

    Returns every non-redundant harmonic n = 0..⌊N/2⌋ (the Nyquist bin included for even N;
    the pruning functions decide what to keep).  Raises ShapeError for fewer than 3
    samples or non-finite values.
    """
    d = np.asarray(distance, dtype=np.float64).reshape(-1)
    if d.size < 3:
        raise ShapeError(f"at least 3 samples are needed, got {d.size}")
    if not np.all(np.isfinite(d)):
        raise ShapeError("samples must be finite")
    a = np.fft.rfft(d) / d.size
    return Harmonics.from_coefficients(np.arange(a.size), a, sample_count=d.size)


def nyquist_limit(sample_count: int) -> int:
    """Largest number of harmonics N samples support: ⌊N/2⌋ (eq. 2, f_max < f_e/2)."""
    return sample_count // 2


def lowest(harmonics: Harmonics, count: int) -> Harmonics:
    """Keep the ``count`` lowest-frequency harmonics n = 0..count-1 (the paper's Table A3).

    Raises ShapeError if ``count`` < 1 or exceeds the Nyquist limit of the analysis.
    """
    if count < 1:
        raise ShapeError(f"the number of harmonics must be >= 1, got {count}")
    n_samples = harmonics.sample_count
    if n_samples and count > nyquist_limit(n_samples):
        raise ShapeError(
            f"{count} harmonics requested but {n_samples} samples allow at most "
            f"{nyquist_limit(n_samples)} (Nyquist, eq. 2: f_max < f_e/2)"
        )
    return harmonics.select(harmonics.index < count)


def lanczos(harmonics: Harmonics, cutoff: int | None = None) -> Harmonics:
    """Lanczos σ smoothing: |a_n| × sinc(n / m), m = ``cutoff`` or max(index) + 1.

    Damps the Gibbs overshoot of discontinuous signatures (square, shell).
    """
    m = int(harmonics.index.max()) + 1 if cutoff is None else int(cutoff)
    if m < 1:
        raise ShapeError("Lanczos cutoff must be >= 1")
    sigma = np.sinc(harmonics.index / m)
    return Harmonics(
        harmonics.index, harmonics.magnitude * sigma, harmonics.phase, harmonics.sample_count
    )


def _series(
    index: NDArray[np.int64], coeffs: NDArray[np.complex128], beta: NDArray[np.float64]
) -> NDArray[np.complex128]:
    """p(β) = Σ_k coeffs_k · exp(i·index_k·β) for beta (M,) -> (M,) complex.

    Dense index sets use Horner's scheme in z = e^{iβ} (one complex multiply-add per
    harmonic number up to max(index), |z| = 1 so it is stable); sparse sets use direct
    evaluation.  Both work in chunks of angles.
    """
    out = np.empty(beta.shape, dtype=np.complex128)
    nmax = int(index.max())
    dense = index.size * 4 >= nmax + 1
    if dense:
        c = np.zeros(nmax + 1, dtype=np.complex128)
        c[index] = coeffs
        rev = c[::-1]
    for start in range(0, beta.size, _CHUNK):
        b = beta[start : start + _CHUNK]
        if dense:
            z = np.exp(1j * b)
            p = np.full(b.shape, rev[0], dtype=np.complex128)
            for ck in rev[1:]:
                p *= z
                p += ck
        else:
            p = np.exp(1j * np.multiply.outer(b, index.astype(np.float64))) @ coeffs
        out[start : start + b.size] = p
    return out


def synthesize(harmonics: Harmonics, beta: ArrayLike, method: str = "exact") -> NDArray[np.float64]:
    """Distance d(β) from the harmonics at bearings ``beta`` (rad), same shape as beta.

    ``method="exact"``: a_0 + Σ w_n |a_n| cos(nβ + φ_n) (the real Fourier series);
    ``method="paper"``: eq. (3), sqrt(X² + Y²) with ε_0 = 1, ε_n = 2.
    10⁶ angles × 250 harmonics take about 0.2 s on one core.
    """
    if method not in METHODS:
        raise ShapeError(f"unknown method {method!r}; use one of {', '.join(METHODS)}")
    b = np.asarray(beta, dtype=np.float64)
    shape = b.shape
    flat = b.reshape(-1)
    if flat.size == 0:
        return np.zeros(shape)
    if not np.all(np.isfinite(flat)):
        raise ShapeError("bearings must be finite")
    if method == "exact":
        c = harmonics.weights * harmonics.coefficients
        res = _series(harmonics.index, c, flat).real
    else:
        eps = np.where(harmonics.index == 0, 1.0, 2.0)
        res = np.abs(_series(harmonics.index, eps * harmonics.coefficients, flat))
    out: NDArray[np.float64] = np.ascontiguousarray(res, dtype=np.float64).reshape(shape)
    return out

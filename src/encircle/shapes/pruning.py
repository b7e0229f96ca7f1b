"""Choosing which harmonics to keep: by count, by amplitude threshold, by error budget.

* :func:`prune_count` — the H lowest-frequency harmonics n = 0..H-1 (the paper's
  "number of harmonics", Table A3; the only reading that reproduces it).
* :func:`prune_threshold` — drop every harmonic whose cosine amplitude w_n·|a_n| (the
  size of its term in the real series: |a_0| for n = 0, 2|a_n| otherwise) is below a
  threshold, on the unit-scale signature.  With the paper's 1e-3 among the 250 lowest
  harmonics this reproduces all five kept counts of Table 1 (63, 18, 32, 250, 2).
  The DC term is always kept.
* :func:`prune_error` — the fewest harmonics, taken in order of decreasing amplitude,
  whose mean relative error at the sample angles is at most a target.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from encircle.errors import ShapeError
from encircle.shapes.fourier import METHODS, Harmonics, lowest

_ROW_CHUNK = 2048


def prune_count(harmonics: Harmonics, count: int) -> Harmonics:
    """Keep n = 0..count-1 (Nyquist enforced: ShapeError beyond N/2)."""
    return lowest(harmonics, count)


def prune_threshold(harmonics: Harmonics, threshold: float) -> Harmonics:
    """Keep the harmonics whose cosine amplitude w_n·|a_n| is >= ``threshold`` (and DC)."""
    if not (np.isfinite(threshold) and threshold >= 0):
        raise ShapeError(f"threshold must be a finite number >= 0, got {threshold!r}")
    keep = (harmonics.amplitude >= threshold) | (harmonics.index == 0)
    return harmonics.select(keep)


def _cumulative_errors(
    index: NDArray[np.int64],
    coeffs: NDArray[np.complex128],
    beta: NDArray[np.float64],
    d: NDArray[np.float64],
    method: str,
) -> NDArray[np.float64]:
    """Mean relative error (K,) of the partial sums of the first k = 1..K weighted terms.

    ``coeffs`` are the weighted coefficients (w_n·a_n for "exact", ε_n·a_n for "paper") in
    the order harmonics are added; beta, d: (M,) sample angles and true distances.
    """
    total = np.zeros(index.size)
    n = index.astype(np.float64)
    for start in range(0, beta.size, _ROW_CHUNK):
        sl = slice(start, start + _ROW_CHUNK)
        cum = np.cumsum(np.exp(1j * np.multiply.outer(beta[sl], n)) * coeffs, axis=1)
        rec = cum.real if method == "exact" else np.abs(cum)
        total += np.sum(np.abs(rec - d[sl, None]) / d[sl, None], axis=0)
    out: NDArray[np.float64] = total / beta.size
    return out


def prune_error(
    harmonics: Harmonics,
    beta: ArrayLike,
    true_distance: ArrayLike,
    max_error: float,
    method: str = "exact",
) -> Harmonics:
    """Fewest harmonics (by decreasing amplitude, DC first) with mean rel. error <= target.

    beta (M,) rad and true_distance (M,) (> 0) are the sample angles and distances the
    error is measured on.  Raises ShapeError when even all the given harmonics miss the
    target.
    """
    if method not in METHODS:
        raise ShapeError(f"unknown method {method!r}; use one of {', '.join(METHODS)}")
    if not (np.isfinite(max_error) and max_error > 0):
        raise ShapeError(f"the error budget must be a finite number > 0, got {max_error!r}")
    b = np.asarray(beta, dtype=np.float64).reshape(-1)
    d = np.asarray(true_distance, dtype=np.float64).reshape(-1)
    if b.shape != d.shape or not np.all(d > 0):
        raise ShapeError("the error budget needs matching sample angles and distances > 0")
    amp = np.where(harmonics.index == 0, np.inf, harmonics.amplitude)
    order = np.argsort(-amp, kind="stable")
    eps = np.where(harmonics.index == 0, 1.0, 2.0)
    w = harmonics.weights if method == "exact" else eps
    coeffs = (w * harmonics.coefficients)[order]
    errors = _cumulative_errors(harmonics.index[order], coeffs, b, d, method)
    ok = np.nonzero(errors <= max_error)[0]
    if ok.size == 0:
        raise ShapeError(
            f"no harmonic subset reaches a mean relative error <= {max_error:g} "
            f"(best with all {len(harmonics)} harmonics: {errors.min():.3g}); "
            "raise the budget, the number of samples or --harmonics"
        )
    k = int(ok[0]) + 1
    return harmonics.select(np.isin(harmonics.index, harmonics.index[order][:k]))

"""From a sampled signature to a posed Shape: analysis, pruning, smoothing, error report."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from encircle.errors import ShapeError
from encircle.shapes.fourier import METHODS, Harmonics, lanczos, synthesize
from encircle.shapes.metrics import RetrievalError, retrieval_error
from encircle.shapes.pruning import prune_count, prune_error, prune_threshold
from encircle.shapes.samples import SampledSignature
from encircle.shapes.shape import PAPER_HARMONICS, Shape
from encircle.shapes.transforms import Pose


@dataclass(frozen=True, eq=False)
class Design:
    """Result of :func:`design_shape`.

    shape : the posed shape (unit-scale harmonics + pose + method).
    spectrum : every harmonic of the analysis (before pruning), for plots.
    error : retrieval errors at the sample angles, at unit scale (relative errors are
        scale-free; absolute ones are in signature units — multiply by the scale for m).
    retrieved : (M,) unit-scale retrieved distances at the sample angles.
    signature : the sampled signature the design was made from.
    smoothed : whether Lanczos σ factors were applied to the kept magnitudes.
    """

    shape: Shape
    spectrum: Harmonics
    error: RetrievalError
    retrieved: NDArray[np.float64]
    signature: SampledSignature
    smoothed: bool = False


def design_shape(
    signature: SampledSignature,
    *,
    harmonics: int | None = None,
    threshold: float | None = None,
    max_error: float | None = None,
    method: str = "exact",
    smooth: bool | Literal["auto"] = "auto",
    pose: Pose | None = None,
    criterion: str = "mean",
) -> Design:
    """Analyse ``signature``, keep harmonics, and measure the retrieval error.

    ``harmonics`` H: keep n = 0..H-1 (default min(250, Nyquist limit)); more than the
    Nyquist limit of the signature's samples raises ShapeError (eq. 2).  ``threshold``
    and ``max_error`` then prune inside those H (amplitude threshold on the unit-scale
    signature; error budget on the mean relative error at the sample angles).  ``smooth``
    applies Lanczos σ factors before pruning: ``True`` always, ``False`` never, ``"auto"``
    (the default) when they lower the mean relative error at the sample angles — which
    happens for signatures with jumps (square, shell: Gibbs ringing) and never for
    band-limited ones, whose truncated series is already exact.  ``criterion`` is what
    "auto" compares: ``"mean"`` (default) the mean relative error, ``"max"`` the maximum
    relative error.  Errors are measured at the sample angles.
    """
    if criterion not in ("mean", "max"):
        raise ShapeError(f"smoothing criterion must be 'mean' or 'max', got {criterion!r}")
    if smooth not in (True, False, "auto"):
        raise ShapeError(f"smoothing must be True, False or 'auto', got {smooth!r}")
    if method not in METHODS:
        raise ShapeError(f"unknown method {method!r}; use one of {', '.join(METHODS)}")
    if threshold is not None and max_error is not None:
        raise ShapeError("give either a threshold or an error budget, not both")
    limit = signature.max_harmonics
    if harmonics is None:
        count = min(PAPER_HARMONICS, limit)
    else:
        count = int(harmonics)
        if count > limit:
            raise ShapeError(
                f"{count} harmonics requested but {signature.sample_beta.size} samples allow "
                f"at most {limit} (Nyquist, eq. 2: f_max < f_e/2)"
            )
    spectrum = signature.harmonics()
    kept = prune_count(spectrum, count)
    if smooth == "auto":

        def score(h: Harmonics) -> float:
            e = retrieval_error(
                signature.sample_distance, synthesize(h, signature.sample_beta, method)
            )
            return e.rel_mean if criterion == "mean" else e.rel_max

        smooth = bool(score(lanczos(kept)) < score(kept))
    if smooth:
        kept = lanczos(kept)
    if threshold is not None:
        kept = prune_threshold(kept, threshold)
    if max_error is not None:
        kept = prune_error(
            kept, signature.sample_beta, signature.sample_distance, max_error, method
        )
    retrieved = synthesize(kept, signature.sample_beta, method)
    error = retrieval_error(signature.sample_distance, retrieved)
    shape = Shape(kept, pose or Pose(), method)
    return Design(shape, spectrum, error, retrieved, signature, bool(smooth))

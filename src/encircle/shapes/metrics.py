"""Retrieval error metrics as in the paper's tables (evaluated at the sample angles).

For true distances d_t and retrieved distances d̂_t at the M sample angles:

    abs error e_t = |d̂_t − d_t| (m, or signature units),  rel error r_t = e_t / d_t.

``*_mean``, ``*_max`` are the mean and maximum; ``*_var`` is the population variance
(numpy ``var``, ddof = 0: the samples are the whole evaluation grid, not a draw from it).
The paper's "Var." column is not this variance: its values match the mean *square*
error, mean(e²) = var + mean² (see docs/shapes.md), exposed here as ``*_ms``.
``percent`` = 100·rel_mean (the tables' "%").
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
from numpy.typing import ArrayLike

from encircle.errors import ShapeError


@dataclass(frozen=True)
class RetrievalError:
    """Distance retrieval errors over the sample angles (see module docstring)."""

    abs_mean: float
    abs_max: float
    abs_var: float
    rel_mean: float
    rel_max: float
    rel_var: float
    abs_ms: float
    rel_ms: float

    @property
    def percent(self) -> float:
        """100 × rel_mean, the paper's "%" column."""
        return 100.0 * self.rel_mean

    def as_dict(self, with_ms: bool = False) -> dict[str, float]:
        """The six metrics of the CLI's JSON (plus the mean squares when ``with_ms``)."""
        d = asdict(self)
        if not with_ms:
            d.pop("abs_ms")
            d.pop("rel_ms")
        return d


def retrieval_error(true_distance: ArrayLike, retrieved: ArrayLike) -> RetrievalError:
    """Errors of ``retrieved`` (M,) against ``true_distance`` (M,) (must be > 0)."""
    d = np.asarray(true_distance, dtype=np.float64).reshape(-1)
    r = np.asarray(retrieved, dtype=np.float64).reshape(-1)
    if d.shape != r.shape or d.size == 0:
        raise ShapeError(f"error metrics need two equal non-empty arrays, got {d.size}, {r.size}")
    if not np.all(d > 0):
        raise ShapeError("error metrics need true distances > 0")
    e = np.abs(r - d)
    rel = e / d
    return RetrievalError(
        abs_mean=float(e.mean()),
        abs_max=float(e.max()),
        abs_var=float(e.var()),
        rel_mean=float(rel.mean()),
        rel_max=float(rel.max()),
        rel_var=float(rel.var()),
        abs_ms=float(np.mean(e * e)),
        rel_ms=float(np.mean(rel * rel)),
    )

"""The saturation function f of the paper's eq. (15).

The printed formula is garbled ("if -lim ε ≤ lim ε ≤ lim ε ≤ 1im").  We read it, as the
text of §4.1 and the slopes of §4.1.3 describe it, as a linear ramp of slope ``max/lim``
through ``offset`` that saturates at ``±max`` around the offset::

    f(ε, max, lim, offset) = max/lim · ε + offset      if |ε| <= lim
                           = sign(ε) · max + offset     otherwise
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray


def saturate(
    error: ArrayLike, maximum: ArrayLike, limit: ArrayLike, offset: ArrayLike = 0.0
) -> NDArray[np.float64]:
    """Apply eq. (15) element-wise.

    Parameters
    ----------
    error : array_like
        ε, any shape (a weighted sum of errors, in the unit of ``limit``).
    maximum : array_like
        The output reached at and beyond ``|ε| = limit`` (> 0, output unit), broadcast.
    limit : array_like
        The error at which the output saturates (> 0, unit of ``error``), broadcast.
    offset : array_like
        Added to the result (output unit), e.g. g for the vertical acceleration of eq. (9).

    Returns
    -------
    numpy.ndarray
        ``clip(maximum/limit · ε, -maximum, maximum) + offset``, broadcast shape, float64.
        The input is never modified.
    """
    eps = np.asarray(error, dtype=np.float64)
    top = np.asarray(maximum, dtype=np.float64)
    lim = np.asarray(limit, dtype=np.float64)
    # np.minimum/np.maximum: same values as np.clip, without its dispatch overhead
    ramp = np.minimum(np.maximum(eps * (top / lim), -top), top)
    return np.asarray(ramp + np.asarray(offset, dtype=np.float64), dtype=np.float64)


def in_linear_region(error: ArrayLike, limit: ArrayLike) -> NDArray[np.bool_]:
    """True where ``|error| <= limit`` (the region where f is the linear ramp)."""
    return np.asarray(np.abs(np.asarray(error, dtype=np.float64)) <= np.asarray(limit))

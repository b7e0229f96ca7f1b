"""Take-off layouts: where each drone starts on the ground (shared by both hosts).

The simulator's world and the real-process fleet launcher place drones with the same
:func:`takeoff_positions`, so one scenario file puts the drones at the same spots in both.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


def takeoff_positions(
    pattern: str,
    count: int,
    spacing_m: float,
    *,
    start: int = 0,
    first_batch: int | None = None,
    origin_m: tuple[float, float] = (0.0, 0.0),
    explicit: tuple[tuple[float, float], ...] = (),
    seed: int = 0,
) -> FloatArray:
    """Ground positions (count, 2) north/east (m, relative to C) of drones ``start..``.

    The pattern is laid out for the ``first_batch`` drones (default ``start + count``)
    and continued for later ones (joiners), so a joiner never spawns on a drone still on
    the ground.  ``line``: along east, centred on the origin; ``grid``: rows of
    ``ceil(sqrt(first_batch))``, further rows to the south; ``random``: that grid
    jittered by up to 0.2·spacing per axis (drones stay at least 0.6·spacing apart);
    ``explicit``: the given positions, then a line 3·spacing north of them for drones
    beyond the list.
    """
    idx = np.arange(start, start + count)
    width = max(first_batch if first_batch is not None else start + count, 1)
    o = np.asarray(origin_m, dtype=np.float64)
    if pattern == "explicit":
        pts = np.zeros((count, 2))
        base = np.asarray(explicit, dtype=np.float64).reshape(-1, 2)
        inside = idx < len(base)
        pts[inside] = base[idx[inside]]
        extra = idx[~inside] - len(base)
        if len(extra):
            top = base[:, 0].max() if len(base) else 0.0
            pts[~inside, 0] = top + 3.0 * spacing_m
            pts[~inside, 1] = extra * spacing_m
        return pts
    if pattern == "line":
        line: FloatArray = np.stack([np.zeros(count), (idx - (width - 1) / 2.0) * spacing_m], 1)
        return line + o
    cols = max(1, math.ceil(math.sqrt(width)))
    rows_, cols_ = idx // cols, idx % cols
    pts = np.stack([-rows_ * spacing_m, (cols_ - (cols - 1) / 2.0) * spacing_m], axis=1)
    pts[:, 0] += (math.ceil(width / cols) - 1) * spacing_m / 2.0
    if pattern == "random":
        rng = np.random.default_rng(seed + 7919 * (start + 1))
        pts += rng.uniform(-0.2 * spacing_m, 0.2 * spacing_m, pts.shape)
    return np.asarray(pts + o)

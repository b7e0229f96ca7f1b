"""The simulator's neighbour list: candidate pairs for avoidance, the guard and metrics.

Small fleets (at most ``kdtree_above`` drones) need no list: the pair kernels search all
pairs.  Above that a Verlet list is kept: candidate pairs within the avoidance threshold
plus a skin (m), searched again as soon as any drone has moved more than skin/2 since the
last search (so no pair can come within the threshold unseen, whatever the speeds), and at
the latest every ``every`` steps; the exact distances are recomputed every step.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from encircle.control import AvoidanceConfig, candidate_pairs, pair_offsets

FloatArray = NDArray[np.float64]
#: Candidate pairs (P, 2) stored as the transpose of a C-contiguous (2, P) intp array, so
#: that each column is a contiguous index array the pair kernels use without a copy
PairArray = NDArray[np.intp]

#: Pairs closer than this (m) are checked every step for the exact minimum separation
#: (and the nearest guard); farther ones at the 10 Hz metric samples / once a second.
NEAR_RADIUS_M = 3.0


def moved_apart(now_ned: FloatArray, then_ned: FloatArray, skin_m: float) -> bool:
    """True when a Verlet list built at ``then_ned`` (N, 3) m with a skin of ``skin_m`` may
    have missed a pair at ``now_ned`` (N, 3) m (same rows): some drone has moved more than
    ``skin_m / 2`` *relative to the fleet's mean displacement* u.

    Any pair's distance changes by at most ``|d_i - d_j| = |(d_i - u) - (d_j - u)| <=
    2 max_k |d_k - u|`` (d the displacements), so a list of the pairs within R + skin
    still holds every pair within R while that bound is at most the skin.  Taking u out
    means a fleet that climbs or cruises together (a take-off grid) never searches again.
    """
    if now_ned.shape[0] == 0:
        return False
    moved = now_ned - then_ned
    moved -= moved.mean(axis=0)
    return float(np.max(np.einsum("ij,ij->i", moved, moved))) > (0.5 * skin_m) ** 2


class VerletList:
    """Candidate pairs of a fleet, rebuilt on displacement (see the module docstring)."""

    def __init__(self, config: AvoidanceConfig, skin_m: float = 3.0, every: int = 10) -> None:
        self.config = config
        self.skin = skin_m
        self.every = max(1, int(every))
        self.pairs_all: PairArray | None = None
        self.near_pairs: PairArray = np.zeros((2, 0), dtype=np.intp).T
        self._age = 0
        self._at: FloatArray = np.zeros((0, 3))

    def invalidate(self) -> None:
        """The fleet changed (rows added or removed): search again at the next step."""
        self.pairs_all = None

    @property
    def active(self) -> bool:
        """True when a list is kept (a large fleet)."""
        return self.pairs_all is not None

    def pairs(self, known: FloatArray) -> tuple[PairArray | None, PairArray | None]:
        """(avoidance pairs, guard pairs) for positions ``known`` (N, 3); (None, None) for a
        small fleet (the kernels then search themselves)."""
        cfg = self.config
        n = len(known)
        if n <= cfg.kdtree_above:
            self.pairs_all = None
            return None, None
        stale = self.pairs_all is None or self._age >= self.every
        if not stale:
            moved = known - self._at
            stale = float(np.max(np.einsum("ij,ij->i", moved, moved))) > (0.5 * self.skin) ** 2
        if stale:
            self._at = known.copy()
            found = candidate_pairs(known, cfg.threshold_m + self.skin, cfg)
            ij = np.ascontiguousarray(found.T, dtype=np.intp)  # (2, P)
            self.pairs_all = ij.T
            self._age = 0
            # the close subset (guard and exact minimum separation): pairs within
            # NEAR_RADIUS_M + skin now are all the pairs that can come within
            # NEAR_RADIUS_M before the next rebuild (closing speed <= skin / 0.2 s)
            cols = (known[:, 0].copy(), known[:, 1].copy(), known[:, 2].copy())
            _, _, _, d = pair_offsets(cols, ij[0], ij[1])
            near = max(NEAR_RADIUS_M, cfg.guard_radius_m) + self.skin
            self.near_pairs = np.ascontiguousarray(ij[:, d < near]).T
        self._age += 1
        return self.pairs_all, self.near_pairs

    def _listed(self, n: int) -> bool:
        """True when :meth:`metric_pairs` of ``n`` drones answers from the kept list."""
        return self.pairs_all is not None and n > self.config.kdtree_above

    def metric_pairs(self, positions: FloatArray) -> NDArray[np.integer[Any]]:
        """Pairs that can be closer than the threshold now (for the exact minimum)."""
        cfg = self.config
        if self._listed(len(positions)):
            return self.near_pairs
        return candidate_pairs(positions, cfg.threshold_m + self.skin, cfg)

    def metric_radius_m(self, n: int) -> float:
        """The distance (m) below which :meth:`metric_pairs` of ``n`` drones holds every
        pair: a minimum separation below it is exact from those pairs alone."""
        return NEAR_RADIUS_M if self._listed(n) else self.config.threshold_m + self.skin

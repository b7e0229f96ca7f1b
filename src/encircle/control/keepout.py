"""Keep-out interior: route drones around the shape, along an offset of its curve.

Over a fire the shape's interior is the one place not to fly.  With a keep-out, a
drone whose straight way to its reference would cross the interior (less a margin) is
given a "carrot" instead: a point on the curve pushed outward by the margin, a
look-ahead distance further along it, in the direction that reaches the reference's
side of the curve first.  A drone found inside is sent to the nearest point of the offset
curve.  Vectorised over drones; :func:`encircle.control.formation_step` applies it, so the
simulator and a real drone route the same way.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

#: Samples along each drone's straight way to its carrot tested against the interior
#: (the carrot is at most the look-ahead away); the way to the reference is sampled every
#: :data:`SAMPLE_SPACING_M` metres instead (at most :data:`MAX_SAMPLES` samples).
SEGMENT_SAMPLES = 9
SAMPLE_SPACING_M = 0.5
MAX_SAMPLES = 400


@dataclass(frozen=True)
class KeepOut:
    """A keep-out region and the path around it.

    ``shape``: the posed shape (its interior, less ``margin_m``, is forbidden);
    ``offset_ned`` (K, 3): the curve pushed outward by ``margin_m`` + ``clearance_m``,
    evenly spaced, oriented with increasing bearing (m NED relative to C, in the same frame
    as the shape: add ``centre_ned`` for a moved C); ``lookahead_m``: how far along the
    offset curve the carrot runs ahead of the drone.
    """

    shape: Any
    margin_m: float
    offset_ned: FloatArray
    lookahead_m: float = 6.0
    centre_ned: FloatArray = field(default_factory=lambda: np.zeros(3))

    @staticmethod
    def around(
        shape: Any,
        margin_m: float = 2.0,
        clearance_m: float = 2.0,
        count: int = 720,
        centre_ned: FloatArray | None = None,
    ) -> KeepOut:
        """The keep-out of ``shape``: forbidden within its curve less ``margin_m``; the
        detour runs ``clearance_m`` outside the curve."""
        from encircle.shapes.geometry import offset_curve_ned

        path = offset_curve_ned(shape, margin_m + clearance_m, count)
        c = np.zeros(3) if centre_ned is None else np.asarray(centre_ned, dtype=np.float64)
        return KeepOut(shape, margin_m, np.asarray(path, dtype=np.float64), centre_ned=c)

    def inside(self, points_ned: NDArray[np.float64]) -> BoolArray:
        """Which points (M, 3) lie inside the interior less the margin."""
        from encircle.shapes.geometry import interior_contains

        p = np.asarray(points_ned, dtype=np.float64).reshape(-1, 3) - self.centre_ned
        return interior_contains(self.shape, p, self.margin_m)


def route_around(
    keep_out: KeepOut, positions_ned: NDArray[np.float64], references_ned: NDArray[np.float64]
) -> FloatArray:
    """References (N, 3) that never lead across the interior (see the module docstring).

    ``positions_ned``, ``references_ned``: (N, 3) m NED.  Rows whose straight way is clear
    keep their reference; the others get the carrot on the offset curve.  Inputs are not
    modified.
    """
    p = np.asarray(positions_ned, dtype=np.float64)
    ref = np.asarray(references_ned, dtype=np.float64)
    n = len(p)
    out = ref.copy()
    if n == 0:
        return out
    longest = float(np.nanmax(np.linalg.norm((ref - p)[:, :2], axis=1))) if n else 0.0
    count = int(min(MAX_SAMPLES, max(SEGMENT_SAMPLES, np.ceil(longest / SAMPLE_SPACING_M) + 1)))
    t = np.linspace(0.0, 1.0, count)
    pts = p[:, None, :] + t[None, :, None] * (ref - p)[:, None, :]  # (N, S, 3)
    hit = keep_out.inside(pts.reshape(-1, 3)).reshape(n, count)
    s = np.linspace(0.0, 1.0, SEGMENT_SAMPLES)
    blocked = np.any(hit, axis=1)
    if not np.any(blocked):
        return out
    path = keep_out.offset_ned + keep_out.centre_ned  # (K, 3)
    k = len(path)
    seg = np.linalg.norm(np.diff(path, axis=0, append=path[:1]), axis=1)
    step = float(np.mean(seg)) if k else 1.0
    rows = np.flatnonzero(blocked)
    pb, rb = p[rows], ref[rows]
    # nearest offset-curve index of the drone and of its reference (planar distance)
    dp = np.linalg.norm(pb[:, None, :2] - path[None, :, :2], axis=2)
    dr = np.linalg.norm(rb[:, None, :2] - path[None, :, :2], axis=2)
    ip, ir = np.argmin(dp, axis=1), np.argmin(dr, axis=1)
    forward = np.mod(ir - ip, k)
    direction = np.where(forward <= k - forward, 1, -1)
    gap = np.minimum(forward, k - forward)
    most = max(1, round(keep_out.lookahead_m / max(step, 1e-9)))
    # the farthest point ahead (up to the look-ahead) whose straight way is clear: a chord
    # round a convex corner of the offset curve (a finger's tip) may cut the interior
    steps = np.arange(1, most + 1)
    cand = np.mod(ip[:, None] + direction[:, None] * np.minimum(steps[None, :], gap[:, None]), k)
    cp = path[cand]  # (B, L, 3)
    seg = pb[:, None, None, :] + s[None, None, :, None] * (cp - pb[:, None, :])[:, :, None, :]
    bad = keep_out.inside(seg.reshape(-1, 3)).reshape(len(rows), most, SEGMENT_SAMPLES)
    clear = ~np.any(bad[:, :, 1:], axis=2)  # the start may be inside: that is the exit
    last_clear = np.where(np.any(clear, axis=1), most - 1 - np.argmax(clear[:, ::-1], axis=1), 0)
    carrot = cp[np.arange(len(rows)), last_clear]
    inside_now = hit[rows, 0]
    # a drone inside the interior goes straight out to the nearest offset point
    carrot = np.where(inside_now[:, None], path[ip], carrot)
    # fly at the reference's height while going round (the carrot's plane is the shape's)
    carrot[:, 2] = rb[:, 2]
    out[rows] = carrot
    return out

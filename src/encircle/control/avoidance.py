"""Repulsive collision avoidance of eq. (16)–(18), vectorised over pairs of drones.

For drones i and j at distance ``D_ij`` (3D, eq. 17) below the threshold ``D̄``, drone i is
pushed away from j with the speed of eq. (18)::

    |V_ij| = V̄ cos(π D_ij / (2 D̄))      if D_ij < D̄,  0 otherwise

along the unit vector from j to i.  Eq. (16) writes that vector in the drone's yaw frame
with the bearing β_ij and altitude angle γ_ij of j seen from i
(``cos(β_ij - ψ_i) cos γ_ij``, ``sin(β_ij - ψ_i) cos γ_ij``, ``sin γ_ij``); in NED it is
simply ``-(p_j - p_i)/D_ij``, which is what is computed here (the yaw rotation is applied
by the velocity loop).  The pair terms are antisymmetric: ``v_ij = -v_ji``.

Deviations (see docs/flight.md):

* ``swirl``: a sideways term ``swirl · |V_ij| · (u_ij turned 90° right, horizontal)``; it is
  antisymmetric too and breaks the head-on deadlock of two drones on one line.
* ``target_aware``: when both drones of a pair are within ``settled_radius_m`` of their
  targets, the threshold of the pair is ``clip(target_fraction · |M_i - M_j|,
  min_threshold, D̄)``.  Two drones whose slots on the shape are 3 m apart then do not push
  each other off their slots forever (the paper's Fig. 20 only shows transit), while
  drones crossing each other still see the full D̄.  Each drone knows its neighbours'
  slots from their state broadcasts, so this stays decentralized.
* ``lookahead_s``: with the neighbours' velocities (their state broadcasts carry them), a
  pair closing at speed c is repelled as if it were ``lookahead_s · c`` closer; the
  term is still symmetric.  Without velocities eq. (18) applies as printed.
* Static obstacles (position + radius): the distance is to the obstacle's surface.

Neighbour search is the dense distance matrix up to ``kdtree_above`` drones and
``scipy.spatial.cKDTree.query_pairs`` beyond.
"""

from __future__ import annotations

import functools
from typing import Any

import numpy as np
from numpy.typing import NDArray

from encircle.control.config import AvoidanceConfig

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
#: Candidate pairs (P, 2), i < j, of any integer dtype (contiguous intp columns avoid copies)
PairArray = NDArray[np.integer[Any]]
AnyArray = NDArray[Any]


def repulsion_speed(
    distance_m: NDArray[np.float64], threshold_m: NDArray[np.float64] | float, max_speed_ms: float
) -> FloatArray:
    """Eq. (18): ``V̄ cos(π D / (2 D̄))`` below the threshold, 0 at and beyond it (m/s)."""
    d = np.asarray(distance_m, dtype=np.float64)
    t = np.asarray(threshold_m, dtype=np.float64)
    inside = d < t
    ratio = np.minimum(np.maximum(d / t, 0.0), 1.0)  # np.clip's values, less overhead
    return np.where(inside, max_speed_ms * np.cos(0.5 * np.pi * ratio), 0.0)


#: Largest closing speed (m/s) the default neighbour search radius allows for.
MAX_CLOSING_MS = 10.0


def extrapolated(
    positions_ned: FloatArray,
    velocities_ned: FloatArray,
    age_s: FloatArray,
    max_s: float,
    out: FloatArray | None = None,
) -> FloatArray:
    """Dead-reckoned neighbour positions (K, 3) m: ``p + v · clip(age, 0, max_s)``.

    ``positions_ned``/``velocities_ned`` (K, 3) as a neighbour last reported them (m, m/s),
    ``age_s`` (K,) the time since they were received (s; NaN or negative: 0, +inf:
    ``max_s``).  With ``max_s`` = 0 the positions are returned as they are.  Written into
    ``out`` (K, 3) when given (it must not be one of the inputs), else a new array.  The
    runtime's drone core and the simulator's heard rows both avoid these.
    """
    p = np.asarray(positions_ned, dtype=np.float64)
    if out is None:
        out = np.empty(p.shape)
    if max_s <= 0.0 or p.size == 0:
        out[...] = p
        return out
    # fmax drops NaN (-> 0) and -inf, fmin caps +inf: no separate NaN pass
    a = np.fmax(np.asarray(age_s, dtype=np.float64), 0.0)
    np.fmin(a, max_s, out=a)
    np.multiply(np.asarray(velocities_ned, dtype=np.float64), a[:, None], out=out)
    out += p
    return out


def search_radius(config: AvoidanceConfig, with_velocities: bool = True) -> float:
    """Neighbour search radius (m): D̄, plus ``lookahead_s · MAX_CLOSING_MS`` with
    velocities."""
    extra = config.lookahead_s * MAX_CLOSING_MS if with_velocities else 0.0
    return config.threshold_m + extra


@functools.lru_cache(maxsize=128)
def _upper_pairs(n: int) -> tuple[IntArray, IntArray]:
    """``np.triu_indices(n, 1)`` (read-only, memoised: a drone asks for the same n at
    every control step)."""
    i, j = np.triu_indices(n, k=1)
    i.setflags(write=False)
    j.setflags(write=False)
    return i, j


def candidate_pairs(
    positions_ned: NDArray[np.float64], radius_m: float, config: AvoidanceConfig | None = None
) -> IntArray:
    """Index pairs (P, 2) with i < j of drones closer than ``radius_m`` (3D, m).

    Uses the dense distance matrix for at most ``kdtree_above`` drones, else a cKDTree.
    """
    cfg = config if config is not None else AvoidanceConfig()
    p = np.asarray(positions_ned, dtype=np.float64)
    n = len(p)
    if n < 2:
        return np.zeros((0, 2), dtype=np.int64)
    if n <= cfg.kdtree_above:
        i, j = _upper_pairs(n)
        d = np.linalg.norm(p[i] - p[j], axis=1)
        keep = d < radius_m
        return np.stack([i[keep], j[keep]], axis=1).astype(np.int64)
    from scipy.spatial import cKDTree  # lazy: scipy costs ~0.3 s at every process start

    pairs = cKDTree(p).query_pairs(radius_m, output_type="ndarray")
    return np.asarray(pairs, dtype=np.int64).reshape(-1, 2)


def shrunk_thresholds(
    gap_m: FloatArray, settled_both: NDArray[np.bool_], config: AvoidanceConfig
) -> FloatArray:
    """Thresholds (P,) m: ``clip(target_fraction·gap, min_threshold, D̄)`` for pairs whose
    two drones are both within ``settled_radius_m`` of their targets, D̄ otherwise."""
    lower = min(config.min_threshold_m, config.threshold_m)
    # clip(fraction·gap, lower, D̄) with an unknown (NaN) gap counting as infinite: np.fmin
    # returns D̄ where np.maximum propagated the NaN
    shrunk = np.fmin(np.maximum(config.target_fraction * gap_m, lower), config.threshold_m)
    return np.asarray(np.where(settled_both, shrunk, config.threshold_m))


def pair_thresholds(
    pairs: IntArray,
    targets_ned: NDArray[np.float64] | None,
    config: AvoidanceConfig,
    positions_ned: NDArray[np.float64] | None = None,
) -> FloatArray:
    """The threshold D̄ of each pair (P,), m (see :func:`shrunk_thresholds`).

    Without ``positions_ned`` both drones of every pair count as settled.
    """
    full = np.full(len(pairs), config.threshold_m)
    if targets_ned is None or not config.target_aware or len(pairs) == 0:
        return full
    t = np.asarray(targets_ned, dtype=np.float64)
    diff = t[pairs[:, 0]] - t[pairs[:, 1]]
    gap = np.sqrt(np.einsum("ij,ij->i", diff, diff))
    if positions_ned is None:
        settled = np.ones(len(pairs), dtype=bool)
    else:
        near = np.linalg.norm(np.asarray(positions_ned) - t, axis=1) < config.settled_radius_m
        settled = near[pairs[:, 0]] & near[pairs[:, 1]]
    return shrunk_thresholds(gap, settled, config)


def _pair_vectors(
    offset_ij: FloatArray,
    distance: FloatArray,
    threshold: FloatArray,
    cfg: AvoidanceConfig,
    effective: FloatArray | None = None,
) -> FloatArray:
    """Repulsive velocity (P, 3) on i from j, given ``p_j - p_i`` (P, 3) and D_ij (P,);
    ``effective`` is the look-ahead distance used in eq. (18) (default D_ij)."""
    speed = repulsion_speed(
        distance if effective is None else effective, threshold, cfg.max_repulsion_ms
    )
    safe = np.maximum(distance, 1e-9)
    u = offset_ij / safe[:, None]
    # coincident drones: push along a fixed horizontal direction (antisymmetric by index)
    coincident = distance < 1e-9
    if np.any(coincident):
        u = np.where(coincident[:, None], np.array([1.0, 0.0, 0.0]), u)
    v = -speed[:, None] * u
    if cfg.swirl > 0.0:
        right = np.stack([-u[:, 1], u[:, 0], np.zeros(len(u))], axis=1)
        v = v - cfg.swirl * speed[:, None] * right
    if cfg.vertical_weight != 1.0:
        v[:, 2] *= cfg.vertical_weight
    return np.asarray(v)


def repulsion_velocity(
    positions_ned: NDArray[np.float64],
    config: AvoidanceConfig | None = None,
    *,
    targets_ned: NDArray[np.float64] | None = None,
    obstacles_ned: NDArray[np.float64] | None = None,
    obstacle_radii_m: NDArray[np.float64] | None = None,
    pairs: PairArray | None = None,
    velocities_ned: NDArray[np.float64] | None = None,
    near_out: list[PairArray] | None = None,
    rows: int | None = None,
) -> FloatArray:
    """The repulsive velocities (N, 3) m/s NED of a whole fleet (eq. 16–18).

    Parameters
    ----------
    positions_ned : (N, 3) array
        Positions as the drones know them (their own GPS and their neighbours' state
        broadcasts), m, NED relative to C.
    config : AvoidanceConfig, optional
    targets_ned : (N, 3) array, optional
        Each drone's target; enables the target-aware thresholds.
    obstacles_ned : (K, 3) array, optional
        Centres of static obstacles (vertical cylinders are not modelled: spheres), m.
    obstacle_radii_m : (K,) array, optional
        Their radii (m); the distance used in eq. (18) is to the surface.
    pairs : (P, 2) int array, optional
        Precomputed candidate pairs (i < j), e.g. a Verlet list from
        :func:`candidate_pairs` with a larger radius; exact distances are recomputed.
        Any integer dtype; contiguous intp columns (e.g. the transpose of a C-contiguous
        (2, P) intp array) are used without a copy.
    velocities_ned : (N, 3) array, optional
        Velocities (m/s NED, from the state broadcasts); with ``lookahead_s > 0`` a pair
        closing at speed c is treated as if ``lookahead_s · c`` metres closer.
    near_out : list, optional
        If given, the candidate pairs (P', 2) closer than ``threshold_m`` (+ 1 mm, for the
        float32 distances of large fleets) as measured here are appended to it, for
        :func:`approach_cap` (which need not measure the other candidates again).
    rows : int, optional
        Only the first ``rows`` drones' repulsions are wanted (the other rows are
        neighbours as heard, which take no setpoint): the result has ``rows`` rows, the
        first of the whole fleet's, and the other rows' sums are not formed.

    Returns
    -------
    (N, 3) array (or (rows, 3))
        Sum over neighbours (and obstacles) of the pair terms; zero for a drone with no
        neighbour closer than its thresholds.  Inputs are not modified.
    """
    cfg = config if config is not None else AvoidanceConfig()
    p = np.asarray(positions_ned, dtype=np.float64)
    n = len(p) if rows is None else min(max(int(rows), 0), len(p))
    if pairs is None:
        pairs = candidate_pairs(p, search_radius(cfg, velocities_ned is not None), cfg)
    pairs = np.asarray(pairs)
    if pairs.dtype.kind not in "iu":
        pairs = np.asarray(pairs, dtype=np.int64)
    # _fleet_pairs returns a new array (zero + terms, exactly as summing into zeros)
    out = (
        _fleet_pairs(p, pairs, targets_ned, cfg, velocities_ned, near_out, n)
        if len(pairs)
        else None
    )
    if out is None:
        out = np.zeros((n, 3))
    if obstacles_ned is not None and len(obstacles_ned):
        out += obstacle_repulsion(p[:n], obstacles_ned, obstacle_radii_m, cfg)
    return out


def pair_offsets(
    columns: tuple[AnyArray, AnyArray, AnyArray], i: AnyArray, j: AnyArray
) -> tuple[AnyArray, AnyArray, AnyArray, AnyArray]:
    """``p_j - p_i`` per axis and the distance for pairs (i, j), from per-axis columns.

    ``take`` on contiguous 1-D columns is an order of magnitude faster than fancy
    indexing of (N, 3) rows for 10⁵ pairs, hence this layout (the method, not
    ``np.take``: the wrapper costs more than the gather of a few thousand pairs).
    """
    dx = columns[0].take(j) - columns[0].take(i)
    dy = columns[1].take(j) - columns[1].take(i)
    dz = columns[2].take(j) - columns[2].take(i)
    return dx, dy, dz, np.sqrt(dx * dx + dy * dy + dz * dz)


def _columns(a: NDArray[np.float64], work: type[np.floating[Any]]) -> AnyArray:
    """The columns of an (N, 3) array as the rows of one C-contiguous (3, N) ``work`` array."""
    return np.ascontiguousarray(np.asarray(a, dtype=np.float64).T, dtype=work)


def _fleet_pairs(
    p: FloatArray,
    pairs: PairArray,
    targets_ned: NDArray[np.float64] | None,
    cfg: AvoidanceConfig,
    velocities_ned: NDArray[np.float64] | None = None,
    near_out: list[PairArray] | None = None,
    rows: int | None = None,
) -> FloatArray:
    """Sum of the pair terms (R, 3) of the first R = ``rows`` (default N) drones for
    candidate pairs (P, 2); a new array (``near_out``: see :func:`repulsion_velocity`)."""
    n = len(p) if rows is None else rows
    out = np.zeros((n, 3))
    # large fleets: pair arithmetic in float32 (millimetre precision at kilometres, half
    # the memory traffic of the gathers); small fleets stay in float64
    work = np.float32 if len(p) > cfg.kdtree_above else np.float64
    pc = _columns(p, work)
    cols = (pc[0], pc[1], pc[2])
    # np.take works on intp indices (others are converted at every call); no copy when the
    # pairs already have contiguous intp columns
    i: AnyArray = np.ascontiguousarray(pairs[:, 0], dtype=np.intp)
    j: AnyArray = np.ascontiguousarray(pairs[:, 1], dtype=np.intp)
    dx, dy, dz, dist = pair_offsets(cols, i, j)
    if velocities_ned is not None and cfg.lookahead_s > 0.0:
        vc = _columns(velocities_ned, work)
        # v_j - v_i per axis (pair_offsets without the norm, which is not needed here)
        closing = vc[0].take(j) - vc[0].take(i)
        closing *= dx
        dv = vc[1].take(j) - vc[1].take(i)
        dv *= dy
        closing += dv
        dv = vc[2].take(j) - vc[2].take(i)
        dv *= dz
        closing += dv
        np.negative(closing, out=closing)
        closing /= np.maximum(dist, 1e-9)
        np.maximum(closing, 0.0, out=closing)
        closing *= cfg.lookahead_s
        dist_eff = np.maximum(np.subtract(dist, closing, out=closing), 0.0)
    else:
        dist_eff = dist
    near = dist_eff < cfg.threshold_m
    if near_out is not None:
        # 1 mm beyond the threshold for the float32 distances of large fleets: a superset
        # of the pairs closer than threshold_m in float64
        wide = np.flatnonzero(dist < cfg.threshold_m + 1e-3)
        near_out.append(np.column_stack((i.take(wide), j.take(wide))))
    if not near.all():
        idx = np.flatnonzero(near)
        i, j = i.take(idx), j.take(idx)
        dx, dy, dz, dist, dist_eff = (a.take(idx) for a in (dx, dy, dz, dist, dist_eff))
    if len(i) == 0:
        return out
    if targets_ned is not None and cfg.target_aware:
        t = np.asarray(targets_ned, dtype=np.float64)
        off = p - t
        near_target = np.sqrt(
            off[:, 0] * off[:, 0] + off[:, 1] * off[:, 1] + off[:, 2] * off[:, 2]
        ) < (cfg.settled_radius_m)
        # D̄ in the pair arithmetic's precision, as shrunk_thresholds returns it
        thr = np.full(len(i), cfg.threshold_m, dtype=work)
        if near_target.any():
            sidx = np.flatnonzero(near_target.take(i) & near_target.take(j))
            if len(sidx):
                # the target gap is only needed for the pairs of two settled drones
                tc = _columns(t, work)
                _, _, _, gap = pair_offsets((tc[0], tc[1], tc[2]), i.take(sidx), j.take(sidx))
                thr[sidx] = shrunk_thresholds(gap, np.ones(len(sidx), dtype=bool), cfg)
                inside = dist_eff < thr
                if not inside.all():
                    idx = np.flatnonzero(inside)
                    i, j = i.take(idx), j.take(idx)
                    dx, dy, dz, dist, dist_eff, thr = (
                        a.take(idx) for a in (dx, dy, dz, dist, dist_eff, thr)
                    )
                if len(i) == 0:
                    return out
        ratio = np.asarray(dist_eff, dtype=np.float64) / np.asarray(thr, dtype=np.float64)
    else:
        ratio = np.asarray(dist_eff, dtype=np.float64) / cfg.threshold_m
    # eq. (18) as in repulsion_speed: every pair left has 0 <= D_eff < D̄, so the ratio is
    # in [0, 1) and needs neither the clip nor the mask
    ratio *= 0.5 * np.pi
    speed = np.cos(ratio, out=ratio)
    speed *= cfg.max_repulsion_ms
    coincident = dist < 1e-9
    any_coincident = bool(coincident.any())
    inv = speed / np.maximum(dist, 1e-9)
    if any_coincident:
        inv = np.where(coincident, 0.0, inv)
    vx = -inv * dx
    vy = -inv * dy
    vz = -inv * dz
    if cfg.vertical_weight != 1.0:
        vz = vz * cfg.vertical_weight
    if any_coincident:
        vx = np.where(coincident, -speed, vx)
    if cfg.swirl > 0.0:
        # right of the unit vector u = (ux, uy): (-uy, ux); the term is -swirl·|V|·right
        sw = cfg.swirl * inv
        vx = vx + sw * dy
        vy = vy - sw * dx
    if n < len(p):  # only the first n sums: the pairs' ends among them, in their order
        mi, mj = np.flatnonzero(i < n), np.flatnonzero(j < n)
        if len(mi) < len(i):
            i, vi = i.take(mi), tuple(v.take(mi) for v in (vx, vy, vz))
        else:
            vi = (vx, vy, vz)
        j, vj = j.take(mj), tuple(v.take(mj) for v in (vx, vy, vz))
    else:
        vi = vj = (vx, vy, vz)
    for axis in range(3):
        out[:, axis] = np.bincount(i, weights=vi[axis], minlength=n) - np.bincount(
            j, weights=vj[axis], minlength=n
        )
    return out


def obstacle_repulsion(
    positions_ned: NDArray[np.float64],
    obstacles_ned: NDArray[np.float64],
    radii_m: NDArray[np.float64] | None,
    config: AvoidanceConfig | None = None,
    *,
    vertical: bool = True,
) -> FloatArray:
    """Repulsion (N, 3) from K static obstacles (centres (K, 3), radii (K,), m).

    With ``vertical`` (default) an obstacle is a vertical cylinder of infinite height
    through its centre (a pole, a tree, a mast: the paper's examples) and the repulsion
    is horizontal; otherwise a sphere.  The distance of eq. (18) is from the drone to the
    obstacle's surface, the threshold is the full D̄ (obstacles have no slot).  Vectorised
    over N × K (K is small).
    """
    cfg = config if config is not None else AvoidanceConfig()
    p = np.asarray(positions_ned, dtype=np.float64)
    o = np.asarray(obstacles_ned, dtype=np.float64).reshape(-1, 3)
    r = np.zeros(len(o)) if radii_m is None else np.asarray(radii_m, dtype=np.float64)
    offset = o[None, :, :] - p[:, None, :]  # (N, K, 3) from drone to obstacle centre
    if vertical:
        offset[:, :, 2] = 0.0
    centre_d = np.linalg.norm(offset, axis=2)
    surface_d = np.maximum(centre_d - r[None, :], 0.0)
    speed = repulsion_speed(surface_d, cfg.threshold_m, cfg.max_repulsion_ms)
    u = offset / np.maximum(centre_d, 1e-9)[:, :, None]
    v = -speed[:, :, None] * u
    if cfg.swirl > 0.0:
        right = np.stack([-u[..., 1], u[..., 0], np.zeros(u.shape[:2])], axis=2)
        v = v - cfg.swirl * speed[:, :, None] * right
    return np.asarray(v.sum(axis=1))


def approach_speed_limit(
    distance_m: NDArray[np.float64], config: AvoidanceConfig, latency_s: float
) -> FloatArray:
    """The fastest a drone may approach a neighbour ``distance_m`` (P,) m away (m/s, >= 0).

    Each drone of a pair keeps half of the gap beyond ``safety_radius_m`` to stop its own
    approach in: after ``latency_s`` (the time until its next setpoint, plus the vehicle's
    response) it brakes at ``approach_decel_ms2``, so ``v·τ + v²/(2a) = (D - d_s)/2``, i.e.
    ``v = a·(√(τ² + (D - d_s)/a) - τ)``.  The two halves add up: a pair that both keep it
    stops apart, whatever the other drones push.
    """
    a = config.approach_decel_ms2
    tau = max(latency_s, 0.0)
    room = np.maximum(np.asarray(distance_m, dtype=np.float64) - config.safety_radius_m, 0.0)
    return np.asarray(a * (np.sqrt(tau * tau + room / a) - tau))


def _setpoints(v: NDArray[np.float64], rows: AnyArray) -> NDArray[np.float64]:
    """``v``'s rows ``rows`` (R, 3), zero for the rows at or beyond ``len(v)`` (no
    setpoint)."""
    k = len(v)
    if not len(rows) or int(rows.max()) < k:
        return v.take(rows, axis=0)
    out = v.take(np.minimum(rows, k - 1), axis=0)
    out[rows >= k] = 0.0
    return out


def approach_cap(
    velocity_ned: NDArray[np.float64],
    positions_ned: NDArray[np.float64],
    config: AvoidanceConfig | None = None,
    *,
    latency_s: float = 0.0,
    pairs: PairArray | None = None,
) -> FloatArray:
    """Speed and separation monitoring on velocity setpoints (N, 3) m/s NED.

    For every pair of drones (``positions_ned`` (N, 3) m) closer than ``threshold_m``,
    each drone's setpoint component toward the other is cut to
    :func:`approach_speed_limit` of their distance.  The repulsions of eq. (16) from a
    crowd can cancel and let the position loop drive a drone into its nearest neighbour
    (fast, after a take-off); this cap cannot be cancelled.  A setpoint that moves away,
    or approaches slowly enough, is unchanged; the corrections of several neighbours add
    up, and a drone they still leave too fast toward one of them is slowed as a whole, so
    that every pair meets its limit.  Each drone's result depends on its own setpoint
    only (and the positions), so a drone that caps itself alone gets what the whole fleet
    capped together gives it.  ``pairs`` (i < j) are optional candidate pairs covering
    ``threshold_m``.  ``approach_decel_ms2 = 0`` turns it off.  Returns a new array.
    The formation step applies it to the position loop's attraction only
    (:func:`encircle.control.formation.formation_step`).

    ``velocity_ned`` may hold fewer rows K than the positions: rows K.. of
    ``positions_ned`` (e.g. neighbours as heard) then have no setpoint (zero velocity:
    they are obstacles that move by themselves) and the result has K rows, the first K
    of what zero setpoints for them would give.
    """
    cfg = config if config is not None else AvoidanceConfig()
    v = np.array(velocity_ned, dtype=np.float64)
    p = np.asarray(positions_ned, dtype=np.float64)
    n, k = len(p), len(v)
    if cfg.approach_decel_ms2 <= 0.0 or n < 2 or k == 0:
        return v
    radius = cfg.threshold_m
    if pairs is None:
        pairs = candidate_pairs(p, radius, cfg)
    if len(pairs) == 0:
        return v
    i: AnyArray = np.ascontiguousarray(pairs[:, 0], dtype=np.intp)
    j: AnyArray = np.ascontiguousarray(pairs[:, 1], dtype=np.intp)
    off = p.take(j, axis=0) - p.take(i, axis=0)  # from i toward j
    dist = np.sqrt(np.einsum("ij,ij->i", off, off))
    near = np.flatnonzero((dist < radius) & (dist > 1e-9))
    if len(near) == 0:
        return v
    i, j, off, dist = i.take(near), j.take(near), off.take(near, axis=0), dist.take(near)
    u = off / dist[:, None]
    limit = approach_speed_limit(dist, cfg, latency_s)
    # i's speed toward j, and j's toward i, beyond the limit (a row without a setpoint
    # does not move: it is over no limit and gets no correction)
    over_i = np.maximum(np.einsum("ij,ij->i", _setpoints(v, i), u) - limit, 0.0)
    over_j = np.maximum(-np.einsum("ij,ij->i", _setpoints(v, j), u) - limit, 0.0)
    if not (over_i.any() or over_j.any()):
        return v
    for axis in range(3):
        v[:, axis] -= np.bincount(i, weights=over_i * u[:, axis], minlength=k)[:k]
        v[:, axis] += np.bincount(j, weights=over_j * u[:, axis], minlength=k)[:k]
    # Summed corrections can leave a drone with neighbours on several sides still too
    # fast toward one of them (cutting its approach to one moves it toward another).
    # Stopping meets every limit (all >= 0), so scaling such a drone's setpoint down by
    # the smallest limit / approach ratio meets them all.
    app_i = np.einsum("ij,ij->i", _setpoints(v, i), u)
    app_j = -np.einsum("ij,ij->i", _setpoints(v, j), u)
    bad_i = app_i > limit + 1e-12
    bad_j = app_j > limit + 1e-12
    if bad_i.any() or bad_j.any():
        scale = np.ones(k)
        np.minimum.at(scale, i[bad_i], limit[bad_i] / app_i[bad_i])
        np.minimum.at(scale, j[bad_j], limit[bad_j] / app_j[bad_j])
        v *= scale[:, None]
    return v


def nearest_guard(
    velocity_ned: NDArray[np.float64],
    positions_ned: NDArray[np.float64],
    config: AvoidanceConfig | None = None,
    *,
    pairs: PairArray | None = None,
) -> FloatArray:
    """A last safety filter on velocity setpoints (N, 3): never close in on the nearest drone.

    For a drone whose nearest neighbour (3D, from ``positions_ned`` (N, 3) m) is closer
    than ``guard_radius_m``, the component of its setpoint away from that neighbour is
    raised to at least ``max_repulsion_ms · (1 - D / guard_radius_m)``.  In a dense crowd
    the repulsions of eq. (16) from all sides cancel and a pair can be squeezed together;
    this term cannot be cancelled.  It does not change a setpoint that already moves away
    fast enough, and is symmetric for a pair that are each other's nearest neighbour.
    ``pairs`` are optional candidate pairs (i < j) covering the guard radius.  Returns a
    new array.  ``velocity_ned`` may hold fewer rows K than the positions: rows K.. of
    ``positions_ned`` are only neighbours (they count as nearest drones, get no setpoint)
    and the result has K rows, the first K of the whole fleet's.
    """
    cfg = config if config is not None else AvoidanceConfig()
    v = np.array(velocity_ned, dtype=np.float64)
    p = np.asarray(positions_ned, dtype=np.float64)
    radius = cfg.guard_radius_m
    if radius <= 0.0 or len(p) < 2 or len(v) == 0:
        return v
    if pairs is None:
        pairs = candidate_pairs(p, radius, cfg)
    if len(pairs) == 0:
        return v
    work = np.float32 if len(p) > cfg.kdtree_above else np.float64
    i: AnyArray = np.ascontiguousarray(pairs[:, 0], dtype=np.intp)
    j: AnyArray = np.ascontiguousarray(pairs[:, 1], dtype=np.intp)
    pc = _columns(p, work)
    _, _, _, dist32 = pair_offsets((pc[0], pc[1], pc[2]), i, j)
    dist = np.asarray(dist32, dtype=np.float64)
    close = np.flatnonzero(dist < radius)
    if len(close) == 0:
        return v
    ic, jc, dc = i.take(close), j.take(close), dist.take(close)
    me = np.concatenate([ic, jc])
    other = np.concatenate([jc, ic])
    d = np.concatenate([dc, dc])
    order = np.lexsort((d, me))  # by drone, nearest first
    me, other, d = me.take(order), other.take(order), d.take(order)
    first = np.ones(len(me), dtype=bool)
    first[1:] = me[1:] != me[:-1]
    first &= me < len(v)  # the rows with a setpoint
    me, other, d = me[first], other[first], d[first]
    away = p[me] - p[other]
    coincident = d < 1e-9
    if coincident.any():
        away = np.where(
            coincident[:, None],
            np.array([1.0, 0.0, 0.0]) * np.where(me > other, 1.0, -1.0)[:, None],
            away / np.maximum(d, 1e-9)[:, None],
        )
    else:
        away /= np.maximum(d, 1e-9)[:, None]
    need = cfg.max_repulsion_ms * (1.0 - d / radius)
    have = np.einsum("ij,ij->i", v[me], away)
    v[me] += np.maximum(need - have, 0.0)[:, None] * away
    return v

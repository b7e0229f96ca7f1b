"""Compiled loops of the simulator's state channel (numba, compiled on first use and cached).

The neighbour state datagrams of ``[network] state = "medium"`` are about 550 000 copies
per simulated second at 1000 drones (every drone sends at 10 Hz to the ~55 drones within
the state reach).  Each copy is drawn, filed, delivered and tested against its receiver's
avoidance radius; as numpy passes that was some 200 ns per copy, most of it in masks,
fancy-index gathers and scatters of 8-column rows.  These loops do the same per copy in
one pass each.

Every kernel computes *exactly* what the numpy code it replaced computed, in the same
order: the same float expressions (``(x·x + y·y) + z·z``, the same association of the
radii's sums), and the same draws: no kernel draws, the callers draw with numpy's
``rng.random(n)`` as before and hand the draws in.  ``tests/flight/test_kernels.py`` checks each
against a numpy reference, and the seeded flights give the same outcome to the last
digit (docs/flight.md).  ``NUMBA_DISABLE_JIT=1`` runs them as plain Python (slow; for
debugging).

These are the simulator's medium and its bookkeeping only: nothing here runs on a drone.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from encircle._numba import jit as _jit

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.intp]


@_jit
def _within(
    sel: IntArray, s: IntArray, r: IntArray, tc: FloatArray, reach2: float
) -> tuple[IntArray, IntArray]:
    n = sel.size
    out_sel = np.empty(n, dtype=np.intp)
    out_s = np.empty(n, dtype=np.intp)
    k = 0
    for i in range(n):
        a = s[i]
        b = r[i]
        x = tc[0, a] - tc[0, b]
        dd = x * x
        x = tc[1, a] - tc[1, b]
        dd += x * x
        x = tc[2, a] - tc[2, b]
        dd += x * x
        if dd <= reach2:
            out_sel[k] = sel[i]
            out_s[k] = a
            k += 1
    return out_sel[:k], out_s[:k]


@_jit
def _kept(sel: IntArray, s: IntArray, u: FloatArray, loss: float) -> tuple[IntArray, IntArray]:
    n = sel.size
    out_sel = np.empty(n, dtype=np.intp)
    out_s = np.empty(n, dtype=np.intp)
    k = 0
    for i in range(n):
        if u[i] >= loss:
            out_sel[k] = sel[i]
            out_s[k] = s[i]
            k += 1
    return out_sel[:k], out_s[:k]


def within_kept(
    sel: IntArray,
    s: IntArray,
    r: IntArray,
    tc: FloatArray,
    reach_m: float,
    loss: float,
    rng: np.random.Generator,
) -> tuple[IntArray, IntArray, int]:
    """The copies of one send that are within reach and not lost.

    ``sel`` (K,) pair rows, ``s``/``r`` (K,) their sender and receiver rows, ``tc``
    (3, N) true positions (m, NED, one row per axis), ``reach_m`` the reach (m).  The W
    pairs within reach draw ``rng.random(W)`` (none when ``loss`` is 0); a pair is lost
    when its draw is below ``loss``.  Returns the kept pair rows, their sender rows and
    W."""
    w_sel, w_s = _within(sel, s, r, tc, reach_m * reach_m)
    within = int(w_sel.size)
    if loss > 0.0 and within:
        w_sel, w_s = _kept(w_sel, w_s, rng.random(within), loss)
    return w_sel, w_s, within


@_jit
def _deliver(
    tv: FloatArray,
    th: FloatArray,
    idx: IntArray,
    t: FloatArray,
    state: FloatArray,
    s: IntArray,
    out: IntArray,
    k: int,
) -> int:
    cols = tv.shape[1]
    for i in range(idx.size):
        j = idx[i]
        if j < 0 or not t[i] >= th[j]:
            continue
        th[j] = t[i]
        a = s[i]
        for c in range(cols):
            tv[j, c] = state[a, c]
        out[k] = j
        k += 1
    return k


def deliver(
    tv: FloatArray,
    th: FloatArray,
    parts: list[tuple[IntArray, FloatArray, FloatArray, IntArray]],
) -> IntArray:
    """File delivered copies into the table, in place: each part's copies ``(table rows
    (K,) (-1: not listed, skipped), arrival times (K,) s, the send's state rows (N, C),
    each copy's row in them (K,))`` write ``tv[row] = state[s]`` and ``th[row] = t`` when
    they arrive at or after what the row holds.  No table row may occur twice among the
    parts.  Returns the rows written, in order."""
    out = np.empty(sum(p[0].size for p in parts), dtype=np.intp)
    k = 0
    for idx, t, state, s in parts:
        k = int(_deliver(tv, th, idx, t, state, s, out, k))
    return out[:k]


@_jit
def _reach(
    ox: float, oy: float, oz: float, vx: float, vy: float, vz: float, c: FloatArray
) -> tuple[bool, bool]:
    # c: radius R, guard radius, margin, extrapolate_s (HeardRows._reach's expressions)
    dd = ox * ox
    dd += oy * oy
    dd += oz * oz
    drift = c[2]
    if c[3] > 0.0:
        vv = vx * vx
        vv += vy * vy
        vv += vz * vz
        drift = drift + c[3] * np.sqrt(vv)
    reach = c[0] + drift
    guard = c[1] + drift
    return dd <= reach * reach, dd <= guard * guard


#: the candidate set's buffers :func:`arrivals` updates in place: heard positions (C, 3),
#: velocities (n + C, 3), heard times (C,), expiry times (C,), guard flags, slots, sizes
_Buffers = tuple[
    FloatArray,
    FloatArray,
    FloatArray,
    FloatArray,
    NDArray[np.bool_],
    NDArray[np.int64],
    NDArray[np.int64],
]


@_jit
def _arrivals(
    w: IntArray,
    pos_of: IntArray,
    tv: FloatArray,
    th: FloatArray,
    r: IntArray,
    own: FloatArray,
    n: int,
    buffers: _Buffers,
    c: FloatArray,
    timeout_s: float,
) -> tuple[IntArray, IntArray, NDArray[np.bool_]]:
    hpos, vel, heard_t, expiry, guard, slots, sizes = buffers
    moved = np.empty(w.size, dtype=np.intp)
    join = np.empty(w.size, dtype=np.intp)
    join_guard = np.empty(w.size, dtype=np.bool_)
    nm = 0
    nj = 0
    for i in range(w.size):
        row = w[i]
        k = pos_of[row]
        rr = r[row]
        near_r, near_g = _reach(
            tv[row, 0] - own[rr, 0],
            tv[row, 1] - own[rr, 1],
            tv[row, 2] - own[rr, 2],
            tv[row, 3],
            tv[row, 4],
            tv[row, 5],
            c,
        )
        if k >= 0:
            for a in range(3):
                hpos[k, a] = tv[row, a]
                vel[n + k, a] = tv[row, 3 + a]
            heard_t[k] = th[row]
            expiry[k] = th[row] + timeout_s
            guard[k] = near_g
            slot = np.int64(tv[row, 6])
            size = np.int64(tv[row, 7])
            if slot != slots[k] or size != sizes[k]:
                slots[k] = slot
                sizes[k] = size
                moved[nm] = k
                nm += 1
        elif near_r:
            join[nj] = i
            join_guard[nj] = near_g
            nj += 1
    return moved[:nm], join[:nj], join_guard[:nj]


def arrivals(
    w: IntArray,
    pos_of: IntArray,
    tv: FloatArray,
    th: FloatArray,
    r: IntArray,
    own: FloatArray,
    n: int,
    buffers: _Buffers,
    radii: tuple[float, float, float, float],
    timeout_s: float,
) -> tuple[IntArray, IntArray, NDArray[np.bool_]]:
    """The heard rows' update for the table rows ``w`` (W,) a receive just wrote
    (:meth:`encircle.sim.heard.HeardRows._take_arrivals`).

    ``pos_of`` (M,) each listed table row's entry in the candidate set (-1: none);
    ``tv`` (M, 8), ``th`` (M,), ``r`` (M,) the state table's values, arrival times and
    receiver rows; ``own`` (N, 3) the receivers' positions (m); ``buffers`` the set's
    heard positions (C, 3), velocities (n + C, 3) (own rows first), heard times, expiry
    times, guard flags, slots and fleet sizes, updated in place for the entries hit;
    ``radii`` R, the guard radius, the margin (m) and the dead-reckoning bound (s).

    Returns the entries whose slot or fleet size changed (their targets are void), and
    for the rows not in the set that are within R + margin + drift of their receiver
    (they join it): their positions in ``w`` and whether each is a guard candidate."""
    c = np.array(radii, dtype=np.float64)
    return _arrivals(w, pos_of, tv, th, r, own, n, buffers, c, timeout_s)


@_jit
def _max_speed2(t: FloatArray) -> float:
    best = 0.0
    for j in range(t.shape[0]):
        vv = t[j, 3] * t[j, 3]
        vv += t[j, 4] * t[j, 4]
        vv += t[j, 5] * t[j, 5]
        best = max(best, vv)
    return best


@_jit
def _near_rows(
    t: FloatArray,
    h: FloatArray,
    r: IntArray,
    first: int,
    own: FloatArray,
    oldest: float,
    c: FloatArray,
    drift: float,
    out: tuple[IntArray, IntArray, NDArray[np.bool_], FloatArray, FloatArray],
    k: int,
) -> int:
    rows, recv, guard, vals, times = out
    radius = c[0] + c[2] + drift
    inner = c[1] + c[2] + drift
    r2 = radius * radius
    i2 = inner * inner
    cols = t.shape[1]
    for j in range(h.size):
        if not h[j] >= oldest:
            continue
        rr = r[j]
        ox = t[j, 0] - own[rr, 0]
        oy = t[j, 1] - own[rr, 1]
        oz = t[j, 2] - own[rr, 2]
        dd = ox * ox
        dd += oy * oy
        dd += oz * oz
        if not dd <= r2:
            continue
        g_ok = dd <= i2
        if drift > 0.0:  # each entry's own reach: R + margin + its drift
            near_r, g_ok = _reach(ox, oy, oz, t[j, 3], t[j, 4], t[j, 5], c)
            if not near_r:
                continue
        rows[k] = first + j
        recv[k] = rr
        guard[k] = g_ok
        for a in range(cols):
            vals[k, a] = t[j, a]
        times[k] = h[j]
        k += 1
    return k


@_jit
def _near(
    tv: FloatArray,
    th: FloatArray,
    r: IntArray,
    gv: FloatArray,
    gh: FloatArray,
    gr: IntArray,
    own: FloatArray,
    oldest: float,
    c: FloatArray,
    out: tuple[IntArray, IntArray, NDArray[np.bool_], FloatArray, FloatArray],
) -> int:
    # c: radius R, guard radius, margin, extrapolate_s; out: room for every entry
    m = th.size
    # the largest speed of any entry (the set's common reach)
    drift = 0.0
    if c[3] > 0.0:
        drift = c[3] * np.sqrt(max(_max_speed2(tv), _max_speed2(gv)))
    k = _near_rows(tv, th, r, 0, own, oldest, c, drift, out, 0)
    return _near_rows(gv, gh, gr, m, own, oldest, c, drift, out, k)


#: The results of :func:`near`: table rows, receiver rows, guard flags, values, times
NearOut = tuple[IntArray, IntArray, NDArray[np.bool_], FloatArray, FloatArray]


def near_buffers(size: int, cols: int) -> NearOut:
    """Room for ``size`` entries of ``cols`` values: the ``out`` of :func:`near`."""
    return (
        np.empty(size, dtype=np.intp),
        np.empty(size, dtype=np.intp),
        np.empty(size, dtype=np.bool_),
        np.empty((size, cols)),
        np.empty(size),
    )


def near(
    table: tuple[FloatArray, FloatArray, IntArray],
    ghosts: tuple[FloatArray, FloatArray, IntArray],
    own: FloatArray,
    oldest_s: float,
    radii: tuple[float, float, float, float],
    out: NearOut | None = None,
) -> NearOut:
    """The heard rows' candidate set at a refresh
    (:meth:`encircle.sim.heard.HeardRows._refresh`).

    ``table`` and ``ghosts``: values (M, 8) / (G, 8), arrival times and receiver rows of
    the listed entries and of the ghosts; ``own`` (N, 3) the receivers' positions (m);
    ``oldest_s`` the oldest arrival still fresh (s); ``radii`` R, the guard radius, the
    margin (m) and the dead-reckoning bound e (s).  An entry is in the set when heard at
    or after ``oldest_s`` and within R + margin + e·v_max of its receiver (v_max the
    largest speed of any entry), and, when e·v_max > 0, within R + margin + e·|v| (its own
    drift); a guard candidate when within the guard radius + margin + the same drift.

    Returns the entries' table rows (ghost rows numbered from M, listed rows first, both
    ascending), receiver rows, guard flags, values (P, 8) and arrival times (P,) s.  With
    ``out`` (:func:`near_buffers`) that has room for M + G entries of 8 values they are
    the first P of its arrays, valid until it is used again; otherwise (no ``out``, or
    one too small) new arrays."""
    c = np.array(radii, dtype=np.float64)
    flat = np.ascontiguousarray
    (tv, th, r), (gv, gh, gr) = table, ghosts
    size = th.size + gh.size
    if out is None or out[0].size < size or out[3].shape[1] != tv.shape[1]:
        out = near_buffers(size, tv.shape[1])
    k = _near(flat(tv), flat(th), flat(r), flat(gv), flat(gh), flat(gr), own, oldest_s, c, out)
    rows, recv, guard, vals, times = out
    return rows[:k], recv[:k], guard[:k], vals[:k], times[:k]


@_jit
def _carry(
    old_key: NDArray[np.int64],
    old_tv: FloatArray,
    old_th: FloatArray,
    new_key: NDArray[np.int64],
    new_tv: FloatArray,
    new_th: FloatArray,
) -> IntArray:
    lost = np.empty(old_key.size, dtype=np.intp)
    nl = 0
    j = 0
    m = new_key.size
    cols = old_tv.shape[1]
    for i in range(old_key.size):
        if not old_th[i] > -np.inf:
            continue
        k = old_key[i]
        while j < m and new_key[j] < k:
            j += 1
        if j < m and new_key[j] == k:
            for c in range(cols):
                new_tv[j, c] = old_tv[i, c]
            new_th[j] = old_th[i]
        else:
            lost[nl] = i
            nl += 1
    return lost[:nl]


def carry(
    old: tuple[NDArray[np.int64], FloatArray, FloatArray],
    new: tuple[NDArray[np.int64], FloatArray, FloatArray],
) -> IntArray:
    """What a new Verlet list keeps of the old one's heard entries: ``old`` and ``new``
    are (pair keys (M,) ascending, values (M, 8), arrival times (M,) s, -inf: nothing
    heard).  Each old entry heard goes to the new row of its key, in place; returns the
    old rows heard whose pair is no longer listed (they become ghosts), ascending."""
    return _carry(*old, *new)


@_jit
def _round_pairs(
    live: NDArray[np.bool_], rows: NDArray[np.int64]
) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    m = rows.size
    out_m = np.empty(m * live.size, dtype=np.int64)
    out_r = np.empty(m * live.size, dtype=np.int64)
    k = 0
    for q in range(m):
        s = rows[q]
        for c in range(live.size):
            if live[c] and c != s:
                out_m[k] = q
                out_r[k] = c
                k += 1
    return out_m[:k], out_r[:k]


@_jit
def fifo_times(
    fifo: FloatArray,
    rows: NDArray[np.int64],
    msg: NDArray[np.int64],
    recv: NDArray[np.int64],
    times: FloatArray,
) -> None:
    """Each copy (datagram ``msg``, receiver ``recv``; sender ``rows[msg]``) arrives no
    earlier than the last copy of its (sender, receiver) pair: ``times`` (K,) s raised to
    ``fifo[sender, receiver]`` and written back there, in place.  One copy per pair.
    (Compiled itself: a wrapper would only repeat its signature.)"""
    for k in range(msg.size):
        s = rows[msg[k]]
        c = recv[k]
        t = times[k]
        if fifo[s, c] > t:
            t = fifo[s, c]
        fifo[s, c] = t
        times[k] = t


def round_copies(
    live: NDArray[np.bool_],
    rows: NDArray[np.int64],
    loss: float,
    rng: np.random.Generator,
) -> tuple[NDArray[np.int64], NDArray[np.int64], int]:
    """The copies of one broadcast round on the seeded medium (no partition, no radio
    range): every live node but the sender hears each datagram of the senders ``rows``
    (M,), datagram-major, receivers in row order; the N copies draw ``rng.random(N)`` (none
    when ``loss`` is 0) and a copy is lost when its draw is below ``loss``.  Returns the
    kept copies' datagram indices and receiver rows, and N."""
    msg, recv = _round_pairs(live, rows)
    n = int(msg.size)
    if loss > 0.0 and n:
        msg, recv = _kept(msg, recv, rng.random(n), loss)
    return msg, recv, n


@_jit
def _closest(
    pc: NDArray[Any], i: IntArray, j: IntArray, safety: np.floating[Any]
) -> tuple[int, NDArray[Any], IntArray]:
    m = i.size
    dist = np.empty(1, dtype=pc.dtype)
    bad = np.empty(m, dtype=np.intp)
    nb = 0
    k = 0
    best = pc[0, 0]
    nan = False
    for q in range(m):
        a = i[q]
        b = j[q]
        x = pc[0, b] - pc[0, a]
        y = pc[1, b] - pc[1, a]
        z = pc[2, b] - pc[2, a]
        d = np.sqrt(x * x + y * y + z * z)
        if q == 0 or (not nan and (d < best or d != d)):
            k = q
            best = d
            nan = d != d
        if d < safety:
            bad[nb] = q
            nb += 1
    dist[0] = best
    return k, dist, bad[:nb]


def closest_pair(
    pc: NDArray[Any], i: IntArray, j: IntArray, safety_m: float
) -> tuple[int, np.floating[Any], IntArray]:
    """The closest of P pairs and those closer than ``safety_m`` (m), in one pass.

    ``pc`` (3, N) positions (m, one row per axis; float32 or float64, the precision the
    distances are computed in, as :func:`encircle.control.avoidance.pair_offsets`
    computes them from the same columns), ``i``/``j`` (P,) the pairs' rows, P >= 1.
    Returns the row of the closest pair (``np.argmin`` of the distances: the first of
    the smallest, or the first NaN), its distance (m, a scalar of that precision, which
    compares with a Python float as numpy's distances did) and the rows (ascending)
    whose distance is below ``safety_m`` (compared in that precision too, as numpy
    compares an array with a Python float)."""
    k, dist, bad = _closest(pc, i, j, pc.dtype.type(safety_m))
    return int(k), dist[0], bad


def warm() -> None:
    """Load (or, on a machine's first run, compile) every kernel now, on tiny inputs of
    the types the simulator passes, so that a flight's first step does not pay for it.
    Compiled code is cached beside this module (numba's cache): about 0.1 s to load, some
    seconds to compile."""
    i = np.zeros(1, dtype=np.intp)
    f = np.zeros(1)
    rows = np.zeros((1, 8))
    own = np.zeros((1, 3))
    tc = np.zeros((3, 1))
    _within(i, i, i, tc, 1.0)
    _kept(i, i, f, 0.5)
    _deliver(rows.copy(), np.full(1, -np.inf), i, f, rows, i, np.empty(1, dtype=np.intp), 0)
    radii = np.array([1.0, 1.0, 1.0, 0.5])
    _near(rows, f, i, rows, f, i, own, 0.0, radii, near_buffers(2, 8))
    key = np.zeros(1, dtype=np.int64)
    _carry(key, rows, f, key, rows.copy(), f.copy())
    b = np.zeros(1, dtype=np.bool_)
    _round_pairs(b, key)
    _kept(key, key, f, 0.5)
    fifo_times(np.zeros((1, 1)), key, key, key, f.copy())
    n = np.zeros(1, dtype=np.int64)
    buffers = (own.copy(), np.zeros((1, 3)), f.copy(), f.copy(), b, n, n.copy())
    _arrivals(i, i, rows, f, i, own, 0, buffers, radii, 1.0)
    for work in (np.float32, np.float64):
        closest_pair(np.zeros((3, 2), dtype=work), i, i, 1.0)


__all__ = [
    "arrivals",
    "carry",
    "closest_pair",
    "deliver",
    "fifo_times",
    "near",
    "near_buffers",
    "round_copies",
    "warm",
    "within_kept",
]

"""The bulk BEAT board's per-copy loop, compiled (numba; the simulator's host only).

:meth:`encircle.protocol.gossip_rank.BeatBoard.apply` records what accepted BEAT copies do
to their receivers: the heartbeat counter maxima, the "heard directly" bits, the ORs of
the senders' alive bitsets and relayed levels and the largest join sequence of an older
fleet.  As numpy that was about twenty array operations per call (``ufunc.at``, a sort
by receiver, ``reduceat``); this is one pass over the copies and one over the rows they
touched, with exactly the same result (every effect is a maximum or an OR, so their
order does not matter; the flags that decide which effects apply are read as they were
before the call).  ``tests/protocol/test_protocol_board_kernel.py`` checks it against the
numpy code.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from encircle._numba import jit

_ONES = np.uint64(0xFFFFFFFFFFFFFFFF)
_REC = 1 << 14  # the board's ring of BEAT records (gossip_rank._REC_CAP)


@jit
def _full_word(count: int, k: int) -> np.uint64:
    left = count - 64 * k
    if left >= 64:
        return _ONES
    if left <= 0:
        return np.uint64(0)
    return ~(_ONES << np.uint64(left))


@jit
def beat_apply(
    r: NDArray[np.int64],
    i: NDArray[np.int64],
    times: NDArray[np.float64],
    beats: NDArray[np.int64],
    rec: tuple[
        NDArray[np.int64],
        NDArray[np.int64],
        NDArray[np.int64],
        NDArray[np.float64],
        NDArray[np.int64],
        NDArray[np.uint64],
    ],
    rows: tuple[
        NDArray[np.bool_],
        NDArray[np.int64],
        NDArray[np.float64],
        NDArray[np.float64],
    ],
    pending: tuple[
        NDArray[np.bool_],
        NDArray[np.bool_],
        NDArray[np.uint64],
        NDArray[np.uint64],
        NDArray[np.bool_],
        NDArray[np.bool_],
        NDArray[np.int64],
    ],
    levels: int,
) -> None:
    """Apply the copies (receiver rows ``r`` (K,), record slots ``i`` (K,), arrival times
    (K,) s) in place; ``rec`` the records' sender rows, beats, ranks, settled ages, join
    sequence maxima and alive levels (REC, L, W); ``rows`` each row's beating flag, view
    count, boot time and slack; ``pending`` the board's has-beats and has-bits flags,
    heard-directly bits (rows, W), alive levels (rows, L, W), full and whole flags and
    join sequence maxima; ``levels`` the relayed levels in use (0: none)."""
    rec_sender, rec_beat, rec_rank, rec_age, rec_top, rec_alive = rec
    beating, count, boot, slack = rows
    has_beats, has_bits, direct, alive, full, whole, gmax = pending
    n_rows = full.shape[0]
    w = direct.shape[1]
    depth = alive.shape[1]
    # rows whose alive bits (1) / relayed levels (2) this call ORed into
    touched = np.zeros(n_rows, dtype=np.int8)
    for k in range(r.size):
        row = r[k]
        j = i[k]
        if rec_beat[j] > beats[row, rec_sender[j]]:
            beats[row, rec_sender[j]] = rec_beat[j]
        has_beats[row] = True
        if beating[row]:
            rank = rec_rank[j]
            direct[row, rank >> 6] |= np.uint64(1) << np.uint64(rank & 63)
            has_bits[row] = True
            if not full[row]:  # the flags as before the call: they change after the pass
                for c in range(w):
                    alive[row, 0, c] |= rec_alive[j, 0, c]
                touched[row] |= 1
                if levels and not whole[row]:
                    for lv in range(1, depth):
                        for c in range(w):
                            alive[row, lv, c] |= rec_alive[j, lv, c]
                    touched[row] |= 2
        older = rec_age[j] > (times[k] - boot[row]) + slack[row]
        if older and rec_top[j] > gmax[row]:
            gmax[row] = rec_top[j]
    for row in range(n_rows):
        t = touched[row]
        if t == 0:
            continue
        is_full = True
        is_whole = True
        for c in range(w):
            word = _full_word(count[row], c)
            if alive[row, 0, c] != word:
                is_full = False
            if t & 2 and alive[row, 1, c] != word:
                is_whole = False
        full[row] = is_full
        if t & 2:
            whole[row] = is_whole


@jit
def beat_eligible(
    r: NDArray[np.int64],
    g: NDArray[np.int64],
    times: NDArray[np.float64],
    cap: int,
    rec: tuple[
        NDArray[np.int64],
        NDArray[np.uint64],
        NDArray[np.int64],
        NDArray[np.uint64],
        NDArray[np.float64],
    ],
    rows: tuple[
        NDArray[np.bool_],
        NDArray[np.uint64],
        NDArray[np.int64],
        NDArray[np.uint64],
        NDArray[np.float64],
        NDArray[np.float64],
        NDArray[np.bool_],
    ],
) -> NDArray[np.bool_]:
    """(K,) which copies (receiver rows ``r``, tags ``g``, arrival times s) the board may
    take (:meth:`~encircle.protocol.gossip_rank.BeatBoard.eligible`): ``rec`` the records'
    ids, digests, counts, tokens and settled ages; ``rows`` each row's ready flag, view
    digest, count and token, boot time, slack and blind flag; ``cap`` the rows."""
    rec_id, rec_digest, rec_count, rec_token, rec_age = rec
    ready, digest, count, token, boot, slack, blind = rows
    out = np.zeros(r.size, dtype=np.bool_)
    for k in range(r.size):
        row = r[k]
        tag = g[k]
        if tag < 0 or row >= cap:
            continue
        j = tag % _REC
        if rec_id[j] != tag or not ready[row]:
            continue
        if digest[row] != rec_digest[j] or count[row] != rec_count[j]:
            continue
        if token[row] == rec_token[j]:
            continue
        if blind[row] and rec_age[j] > (times[k] - boot[row]) + slack[row]:
            continue
        out[k] = True
    return out


def warm() -> None:
    """Load (or, on a machine's first run, compile) :func:`beat_apply` now, on the types
    :class:`~encircle.protocol.gossip_rank.BeatBoard` passes."""
    i = np.zeros(1, dtype=np.int64)
    f = np.zeros(1)
    b = np.zeros(1, dtype=np.bool_)
    u = np.zeros((1, 1), dtype=np.uint64)
    beat_apply(
        i,
        i,
        f,
        np.zeros((1, 1), dtype=np.int64),
        (i, i, i, f, i, np.zeros((1, 1, 1), dtype=np.uint64)),
        (b, i, f, f),
        (b, b.copy(), u, np.zeros((1, 1, 1), dtype=np.uint64), b.copy(), b.copy(), i.copy()),
        0,
    )
    u64 = np.zeros(1, dtype=np.uint64)
    beat_eligible(i, i, f, 1, (i, u64, i, u64, f), (b, u64, i, u64, f, f, b))


__all__ = ["beat_apply", "beat_eligible", "warm"]

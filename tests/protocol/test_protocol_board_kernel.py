"""The bulk BEAT board's compiled apply (encircle.protocol._board) leaves the board in
exactly the state the numpy passes it replaced left it in."""

from __future__ import annotations

import copy

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.typing import NDArray

from encircle.protocol.gossip_rank import _REC_CAP, BeatBoard


def _full_words(counts: NDArray[np.int64], words: int) -> NDArray[np.uint64]:
    """(K, words) the bitsets with the low ``counts[k]`` bits set (64-bit words, little
    endian): the numpy code the board's apply used before it was compiled."""
    left = np.clip(counts[:, None] - 64 * np.arange(words)[None, :], 0, 64).astype(np.uint64)
    ones = np.uint64(0xFFFFFFFFFFFFFFFF)
    # a shift by 64 is undefined: full words apart, the complement of ones << left
    return np.where(left >= 64, ones, ~(ones << np.minimum(left, np.uint64(63))))


_FIELDS = ("_beats", "_has_beats", "_has_bits", "_direct", "_alive", "_full", "_whole", "_gmax")


def _numpy_apply(
    b: BeatBoard, receivers: NDArray[np.int64], tags: NDArray[np.int64], times: NDArray[np.float64]
) -> None:
    """BeatBoard.apply as numpy passes (the code the kernel replaced)."""
    r = receivers
    i = tags % _REC_CAP
    np.maximum.at(b._beats.reshape(-1), r * b._cap + b._rec_sender[i], b._rec_beat[i])
    b._has_beats[r] = True
    beating = b.beating[r]
    if beating.any():
        rb, ib = r[beating], i[beating]
        rank = b._rec_rank[ib]
        bit = np.left_shift(np.uint64(1), (rank & 63).astype(np.uint64))
        np.bitwise_or.at(b._direct.reshape(-1), rb * b._w + (rank >> 6), bit)
        b._has_bits[rb] = True
        more = ~b._full[rb]
        if more.any():
            rb, ib = rb[more], ib[more]
            order = np.argsort(rb, kind="stable")
            rs = rb[order]
            starts = np.flatnonzero(np.concatenate([[True], rs[1:] != rs[:-1]]))
            picked = ib[order]
            rows = rs[starts]
            full = _full_words(b.count[rows], b._w)
            words = np.bitwise_or.reduceat(b._rec_alive[picked, 0], starts, axis=0)
            alive = b._alive[rows, 0] | words
            b._alive[rows, 0] = alive
            b._full[rows] = np.all(alive == full, axis=1)
            if b._lv:
                deep = ~b._whole[rows]
                if deep.any():
                    first = ~b._whole[rs]
                    rs2 = rs[first]
                    starts2 = np.flatnonzero(np.concatenate([[True], rs2[1:] != rs2[:-1]]))
                    rows2, deep_picked = rs2[starts2], picked[first]
                    words2 = np.bitwise_or.reduceat(b._rec_alive[deep_picked, 1:], starts2, axis=0)
                    lv = b._alive[rows2, 1:] | words2
                    b._alive[rows2, 1:] = lv
                    b._whole[rows2] = np.all(lv[:, 0] == full[deep], axis=1)
    older = b._rec_age[i] > (times - b.boot[r]) + b.slack[r]
    if older.any():
        np.maximum.at(b._gmax, r[older], b._rec_top[i[older]])


def _board(rng: np.random.Generator, rows: int, count: int, levels: int) -> BeatBoard:
    b = BeatBoard()
    b._grow(rows)
    b._widen(count)
    b._deepen(levels)
    n, w = b._cap, b._w
    b.beating[:] = rng.random(n) < 0.8
    b.count[:] = rng.integers(0, 64 * w + 1, n)
    b.boot[:] = rng.uniform(0, 5, n)
    b.slack[:] = rng.uniform(0, 1, n)
    b._full[:] = rng.random(n) < 0.3
    b._whole[:] = rng.random(n) < 0.3
    b._gmax[:] = rng.integers(-1, 5, n)
    b._beats[:] = rng.integers(0, 6, b._beats.shape)
    full = _full_words(b.count[:n], w)
    # pending bits: often nearly the whole view, so that an OR completes it
    drop = rng.integers(0, 2, (n, b._alive.shape[1], w)).astype(np.uint64) << np.uint64(3)
    b._alive[:] = full[:, None, :] & ~drop
    b._direct[:] = rng.integers(0, 2**62, (n, w)).astype(np.uint64)
    k = 64  # the records used
    b._rec_sender[:k] = rng.integers(0, n, k)
    b._rec_beat[:k] = rng.integers(0, 8, k)
    b._rec_rank[:k] = rng.integers(0, 64 * w, k)
    b._rec_age[:k] = rng.uniform(0, 8, k)
    b._rec_top[:k] = rng.integers(0, 9, k)
    src = rng.integers(0, n, k)
    b._rec_alive[:k] = np.where(rng.random((k, 1, 1)) < 0.5, full[src][:, None, :], drop[src])
    return b


@settings(max_examples=60, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    rows=st.integers(1, 12),
    count=st.integers(1, 200),
    levels=st.integers(0, 3),
    copies=st.integers(1, 80),
)
def test_beat_apply_is_the_numpy_apply(
    seed: int, rows: int, count: int, levels: int, copies: int
) -> None:
    rng = np.random.default_rng(seed)
    board = _board(rng, rows, count, levels)
    other = copy.deepcopy(board)
    r = rng.integers(0, board._cap, copies).astype(np.int64)
    tags = rng.integers(0, 64, copies).astype(np.int64) + _REC_CAP * rng.integers(0, 3, copies)
    times = rng.uniform(0, 10, copies)
    board.apply(r, tags, times)
    _numpy_apply(other, r, tags, times)
    for name in _FIELDS:
        assert np.array_equal(getattr(board, name), getattr(other, name)), name
    assert board.bulk_delivered == copies


def _numpy_eligible(
    b: BeatBoard, r: NDArray[np.int64], g: NDArray[np.int64], times: NDArray[np.float64]
) -> NDArray[np.bool_]:
    """BeatBoard.eligible as numpy passes (the code the kernel replaced)."""
    ok = (g >= 0) & (r < b._cap)
    if not ok.any():
        return ok
    i = g % _REC_CAP
    rr = np.where(ok, r, 0)
    ok &= b._rec_id[i] == g
    ok &= b.ready[rr]
    ok &= b.digest[rr] == b._rec_digest[i]
    ok &= b.count[rr] == b._rec_count[i]
    ok &= b.token[rr] != b._rec_token[i]
    older = b._rec_age[i] > (times - b.boot[rr]) + b.slack[rr]
    ok &= ~(older & b.blind[rr])
    return ok


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), rows=st.integers(1, 12), copies=st.integers(1, 80))
def test_beat_eligible_is_the_numpy_test(seed: int, rows: int, copies: int) -> None:
    rng = np.random.default_rng(seed)
    b = _board(rng, rows, 100, 1)
    n, k = b._cap, 64
    # views and records drawn from few values, so that many copies match
    b.ready[:] = rng.random(n) < 0.8
    b.blind[:] = rng.random(n) < 0.5
    b.digest[:] = rng.integers(0, 3, n).astype(np.uint64)
    b.count[:] = rng.integers(4, 7, n)
    b.token[:] = rng.integers(0, 4, n).astype(np.uint64)
    b._rec_id[:k] = np.arange(k) + _REC_CAP * rng.integers(0, 2, k)
    b._rec_digest[:k] = rng.integers(0, 3, k).astype(np.uint64)
    b._rec_count[:k] = rng.integers(4, 7, k)
    b._rec_token[:k] = rng.integers(0, 4, k).astype(np.uint64)
    b._dirty.clear()  # no agents to re-read
    r = rng.integers(0, n + 2, copies).astype(np.int64)  # a few rows beyond the board
    g = rng.integers(-2, k, copies).astype(np.int64) + _REC_CAP * rng.integers(0, 2, copies)
    times = rng.uniform(0, 10, copies)
    assert np.array_equal(b.eligible(r, g, times), _numpy_eligible(b, r, g, times))


def test_the_compiled_board_has_the_boards_ring_size() -> None:
    from encircle.protocol import _board

    assert _board._REC == _REC_CAP

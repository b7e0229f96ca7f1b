"""The state channel's compiled loops (encircle.sim.kernels) give exactly what the numpy
passes they replaced gave: the same rows, the same floats, the same random draws."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.typing import NDArray

from encircle.sim import kernels

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.intp]


def _dd(offset: FloatArray) -> FloatArray:
    """Squared norms (K,) of (K, 3) offsets, as the numpy code summed them."""
    return np.asarray(np.einsum("ij,ij->i", offset, offset))


def _reach(
    offset: FloatArray, velocity: FloatArray, radii: tuple[float, float, float, float]
) -> tuple[NDArray[np.bool_], NDArray[np.bool_]]:
    """The numpy HeardRows._reach: within R + margin + e·|v|, within guard + margin + e·|v|."""
    big_r, guard_r, margin, e = radii
    dd = _dd(offset)
    drift: float | FloatArray = margin
    if e > 0.0:
        drift = drift + e * np.sqrt(_dd(velocity))
    reach = big_r + drift
    guard = guard_r + drift
    return dd <= reach * reach, dd <= guard * guard


def _world(seed: int, n: int, m: int) -> tuple[np.random.Generator, FloatArray, IntArray]:
    rng = np.random.default_rng(seed)
    # whole metres, so that many distances land exactly on the reach
    pos = rng.integers(-3, 4, (n, 3)).astype(np.float64)
    return rng, pos, rng.integers(0, n, m).astype(np.intp)


@settings(max_examples=60, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    n=st.integers(1, 12),
    m=st.integers(0, 60),
    reach=st.sampled_from([1.0, 2.0, 3.0, 6.0]),
    loss=st.sampled_from([0.0, 0.2, 0.9]),
)
def test_within_kept_is_the_numpy_selection_and_draws(
    seed: int, n: int, m: int, reach: float, loss: float
) -> None:
    rng, pos, s = _world(seed, n, m)
    r = rng.integers(0, n, m).astype(np.intp)
    sel = np.sort(rng.choice(1000, m, replace=False)).astype(np.intp)
    tc = np.ascontiguousarray(pos.T)
    # numpy: within reach column by column, then one draw per pair within reach
    dd = tc[0].take(s) - tc[0].take(r)
    dd *= dd
    for axis in (1, 2):
        x = tc[axis].take(s) - tc[axis].take(r)
        x *= x
        dd += x
    within = dd <= reach * reach
    want_sel, want_s = sel[within], s[within]
    a, b = np.random.default_rng([seed, 1]), np.random.default_rng([seed, 1])
    if loss > 0.0 and want_sel.size:
        keep = a.random(want_sel.size) >= loss
        want_sel, want_s = want_sel[keep], want_s[keep]
    got_sel, got_s, got_within = kernels.within_kept(sel, s, r, tc, reach, loss, b)
    assert got_within == int(within.sum())
    assert np.array_equal(got_sel, want_sel) and np.array_equal(got_s, want_s)
    assert a.random() == b.random()  # the stream is left where numpy left it


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), rows=st.integers(1, 30), parts=st.integers(1, 3))
def test_deliver_writes_what_the_numpy_scatter_wrote(seed: int, rows: int, parts: int) -> None:
    rng = np.random.default_rng(seed)
    tv = rng.normal(size=(rows, 8))
    th = np.where(rng.random(rows) < 0.3, -np.inf, rng.integers(0, 4, rows) * 0.5)
    want_tv, want_th = tv.copy(), th.copy()
    # every table row at most once among the parts (-1: not listed)
    order = rng.permutation(rows).astype(np.intp)
    cuts = np.sort(rng.integers(0, rows + 1, parts - 1))
    chunks = []
    written = []
    for idx in np.split(order, cuts):
        idx = np.where(rng.random(idx.size) < 0.2, -1, idx).astype(np.intp)
        senders = int(rng.integers(1, 5))
        state = rng.normal(size=(senders, 8))
        s = rng.integers(0, senders, idx.size).astype(np.intp)
        t = rng.integers(0, 4, idx.size) * 0.5  # ties with the rows' times
        chunks.append((idx, t, state, s))
        listed = idx >= 0
        i, tt, vv = idx[listed], t[listed], state.take(s[listed], axis=0)
        later = tt >= want_th[i]
        want_tv[i[later]] = vv[later]
        want_th[i[later]] = tt[later]
        written.append(i[later])
    got = kernels.deliver(tv, th, chunks)
    assert np.array_equal(got, np.concatenate(written))
    assert np.array_equal(tv, want_tv) and np.array_equal(th, want_th)


def _table(rng: np.random.Generator, m: int, n: int) -> tuple[FloatArray, FloatArray, IntArray]:
    tv = np.zeros((m, 8))
    tv[:, :3] = rng.integers(-24, 25, (m, 3)) * 0.5
    tv[:, 3:6] = rng.integers(-6, 7, (m, 3)) * 0.5
    tv[:, 6] = rng.integers(-1, 5, m)
    tv[:, 7] = rng.integers(1, 6, m)
    th = np.where(rng.random(m) < 0.2, -np.inf, rng.integers(0, 8, m) * 0.25)
    return tv, th, rng.integers(0, n, m).astype(np.intp)


RADII = st.tuples(
    st.sampled_from([3.0, 5.5, 11.0]),
    st.sampled_from([1.0, 2.5]),
    st.sampled_from([0.0, 2.0]),
    st.sampled_from([0.0, 0.5]),
)


@settings(max_examples=80, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    n=st.integers(1, 8),
    m=st.integers(0, 50),
    g=st.integers(0, 10),
    radii=RADII,
)
def test_near_is_the_numpy_candidate_set(
    seed: int, n: int, m: int, g: int, radii: tuple[float, float, float, float]
) -> None:
    rng = np.random.default_rng(seed)
    own = rng.integers(-10, 11, (n, 3)) * 0.5
    tv, th, r = _table(rng, m, n)
    gv, gh, gr = _table(rng, g, n)
    oldest = 0.5
    big_r, guard_r, margin, e = radii
    # numpy: the common reach (R + margin + e·v_max), then each entry's own
    best = max([float(np.max(_dd(v[:, 3:6]))) for v in (tv, gv) if len(v)], default=0.0)
    drift = e * float(np.sqrt(best)) if e > 0.0 else 0.0
    radius, inner_r = big_r + margin + drift, guard_r + margin + drift
    rows, recv, flags, vals, times = [], [], [], [], []
    for first, (v, h, rr) in ((0, (tv, th, r)), (m, (gv, gh, gr))):
        off = v[:, :3] - own[rr]
        dd = _dd(off)
        ok = (dd <= radius * radius) & (h >= oldest)
        inner = dd <= inner_r * inner_r
        if drift > 0.0:
            near_r, inner = _reach(off, v[:, 3:6], radii)
            ok &= near_r
        k = np.flatnonzero(ok)
        rows.append(first + k)
        recv.append(rr[k])
        flags.append(inner[k])
        vals.append(v[k])
        times.append(h[k])
    got = kernels.near((tv, th, r), (gv, gh, gr), own, oldest, radii)
    for a, b in zip(got, (rows, recv, flags, vals, times), strict=True):
        assert np.array_equal(a, np.concatenate(b))
    # the same into a reused workspace that holds another call's results (and room to spare)
    work = kernels.near_buffers(m + g + 7, 8)
    for buf in work:
        buf[...] = 1 if buf.dtype == np.bool_ else 99
    again = kernels.near((tv, th, r), (gv, gh, gr), own, oldest, radii, work)
    for a, b in zip(again, (rows, recv, flags, vals, times), strict=True):
        assert np.array_equal(a, np.concatenate(b))
    assert all(a.base is b for a, b in zip(again, work, strict=True))


@settings(max_examples=80, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(1, 8), m=st.integers(1, 50), radii=RADII)
def test_arrivals_update_the_set_as_the_numpy_passes_did(
    seed: int, n: int, m: int, radii: tuple[float, float, float, float]
) -> None:
    rng = np.random.default_rng(seed)
    own = rng.integers(-10, 11, (n, 3)) * 0.5
    tv, th, r = _table(rng, m, n)
    w = rng.permutation(m)[: int(rng.integers(1, m + 1))].astype(np.intp)
    c = int(rng.integers(0, m + 1))  # entries in the set: the first c table rows
    pos_of = np.full(m, -1, dtype=np.intp)
    pos_of[rng.permutation(m)[:c]] = np.arange(c)
    cap = c + 3
    buffers = (
        rng.normal(size=(cap, 3)),
        rng.normal(size=(n + cap, 3)),
        rng.normal(size=cap),
        rng.normal(size=cap),
        rng.random(cap) < 0.5,
        rng.integers(-1, 5, cap),
        rng.integers(1, 6, cap),
    )
    want = tuple(b.copy() for b in buffers)
    timeout = 0.6
    # numpy
    hpos, vel, heard_t, expiry, guard, slots, sizes = want
    k = pos_of[w]
    hit = k >= 0
    values = tv[w]
    near_r, near_g = _reach(values[:, :3] - own[r[w]], values[:, 3:6], radii)
    kh, vh = k[hit], values[hit]
    hpos[kh] = vh[:, :3]
    vel[n + kh] = vh[:, 3:6]
    heard_t[kh] = th[w][hit]
    expiry[kh] = th[w][hit] + timeout
    guard[kh] = near_g[hit]
    slot, size = vh[:, 6].astype(np.int64), vh[:, 7].astype(np.int64)
    moved = (slot != slots[kh]) | (size != sizes[kh])
    slots[kh[moved]], sizes[kh[moved]] = slot[moved], size[moved]
    join = np.flatnonzero(~hit & near_r)
    got_moved, got_join, got_guard = kernels.arrivals(
        w, pos_of, tv, th, r, own, n, buffers, radii, timeout
    )
    assert np.array_equal(got_moved, kh[moved])
    assert np.array_equal(got_join, join) and np.array_equal(got_guard, near_g[join])
    for a, b in zip(buffers, want, strict=True):
        assert np.array_equal(a, b)


@settings(max_examples=80, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), m_old=st.integers(0, 40), m_new=st.integers(0, 40))
def test_carry_moves_what_was_heard_as_the_numpy_search_did(
    seed: int, m_old: int, m_new: int
) -> None:
    rng = np.random.default_rng(seed)
    universe = np.arange(60, dtype=np.int64) * 7 + (3 << 32)
    old_key = np.sort(rng.choice(universe, m_old, replace=False))
    new_key = np.sort(rng.choice(universe, m_new, replace=False))
    old_tv = rng.normal(size=(m_old, 8))
    old_th = np.where(rng.random(m_old) < 0.3, -np.inf, rng.random(m_old))
    # numpy: each heard entry searched in the new keys
    want_tv, want_th = np.zeros((m_new, 8)), np.full(m_new, -np.inf)
    heard = np.flatnonzero(old_th > -np.inf)
    listed = np.zeros(heard.size, dtype=bool)
    if heard.size and m_new:
        at = np.minimum(np.searchsorted(new_key, old_key[heard]), m_new - 1)
        listed = new_key[at] == old_key[heard]
        want_tv[at[listed]] = old_tv[heard[listed]]
        want_th[at[listed]] = old_th[heard[listed]]
    tv, th = np.zeros((m_new, 8)), np.full(m_new, -np.inf)
    lost = kernels.carry((old_key, old_tv, old_th), (new_key, tv, th))
    assert np.array_equal(lost, heard[~listed])
    assert np.array_equal(tv, want_tv) and np.array_equal(th, want_th)


@settings(max_examples=40, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    nodes=st.integers(1, 9),
    loss=st.sampled_from([0.0, 0.3, 1.0]),
    delay=st.sampled_from([(0.001, 0.02), (0.005, 0.005)]),
    reorder=st.booleans(),
    total_order=st.booleans(),
    rounds=st.integers(1, 12),
)
def test_a_compiled_medium_round_is_the_numpy_round(
    seed: int,
    nodes: int,
    loss: float,
    delay: tuple[float, float],
    reorder: bool,
    total_order: bool,
    rounds: int,
) -> None:
    """The medium's rounds drawn by the compiled loops and by numpy alone: the same
    copies at the same times, the same counters, the random stream left in one place."""
    from encircle.sim.network import BatchedMedium, NetworkConfig

    cfg = NetworkConfig(loss=loss, delay_s=delay, reorder=reorder, total_order=total_order)
    media = [BatchedMedium(cfg, seed), BatchedMedium(cfg, seed)]
    media[1]._compiled = False
    for m in media:
        for node in range(nodes):
            m.add_node(node)
    plan = np.random.default_rng(seed)
    now = 0.0
    for step in range(rounds):
        now += 0.01
        if step == 3 and nodes > 2:
            for m in media:
                m.crash(1)
        senders = plan.integers(0, nodes, int(plan.integers(1, 4))).tolist()
        sends = [(s, bytes([s, step]), step) for s in senders]
        got = []
        for m in media:
            m.broadcast_many(sends, now)
            got.append([(d.time, d.receiver, d.payload) for d in m.pop_due(now + 0.005)])
        assert got[0] == got[1]
    rest = [[(d.time, d.receiver, d.payload) for d in m.pop_due(now + 10.0)] for m in media]
    assert rest[0] == rest[1]
    assert media[0].stats == media[1].stats
    assert media[0]._rng.random() == media[1]._rng.random()


@settings(max_examples=60, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    n=st.integers(2, 30),
    m=st.integers(1, 80),
    work=st.sampled_from([np.float32, np.float64]),
    nan=st.booleans(),
)
def test_closest_pair_is_the_numpy_minimum_and_collisions(
    seed: int, n: int, m: int, work: type[np.floating[Any]], nan: bool
) -> None:
    """The world's minimum separation and collision pairs: what pair_offsets' distances,
    np.argmin and ``dist < safety`` gave, in float32 and float64 (whole and half metres,
    so that ties and distances exactly at the safety radius occur; a NaN position gives
    argmin's first NaN)."""
    from encircle.control.avoidance import pair_offsets

    rng = np.random.default_rng(seed)
    pos = rng.integers(-4, 5, (n, 3)) * 0.5
    if nan:
        pos[rng.integers(n)] = np.nan
    pc = np.ascontiguousarray(pos.T, dtype=work)
    i = rng.integers(0, n, m).astype(np.intp)
    j = rng.integers(0, n, m).astype(np.intp)
    safety = float(rng.choice([0.5, 1.0, 1.1, 1.5]))
    k, closest, bad = kernels.closest_pair(pc, i, j, safety)
    _, _, _, dist = pair_offsets((pc[0], pc[1], pc[2]), i, j)
    assert k == int(np.argmin(dist))
    assert closest.dtype == dist.dtype
    assert np.array_equal(closest, dist[k], equal_nan=True)
    for before in (0.5, 1.1, 2.0, float(dist[k]), math.inf):  # compared as numpy compared
        assert bool(closest < before) == bool(dist[k] < before)
    assert np.array_equal(bad, np.flatnonzero(dist < safety))


_FLIGHT = """
import json, sys
from encircle.protocol import _board
from encircle.sim import kernels
from encircle.sim.library import bench_document
from encircle.sim.scenario import parse_scenario
from encircle.sim.world import World
from encircle.vehicle import _kernels

doc = bench_document(30, 3.0)
doc["network"] = {"loss": 0.2, "state": sys.argv[1]}
doc["wind"] = {"mean_ms": [4.0, 1.0], "gust_std_ms": 1.0}
world = World(parse_scenario(doc, origin="test"), record=False)
modules = (kernels, _board, _kernels)
compiled = [f for m in modules for f in vars(m).values() if hasattr(f, "signatures")]
before = {f.__name__: len(f.signatures) for f in compiled}
messages = world.run().summary["messages"]
after = {f.__name__: len(f.signatures) for f in compiled}
print(json.dumps({"jit": bool(compiled), "messages": messages, "before": before, "after": after}))
"""


@pytest.mark.parametrize("state", ["medium", "direct"])
def test_warm_compiles_every_signature_a_flight_uses(state: str) -> None:
    """A lossy protocol flight in gusty wind, the state on the medium or direct, calls each
    kernel with the types the world's build compiled (its media's and the vehicles'
    ``warm()``): nothing is compiled in flight (where it would cost a first run seconds,
    and count in the instructions).  In a fresh interpreter, so that no other test has
    compiled anything first."""
    import json
    import subprocess
    import sys

    out = subprocess.run(
        [sys.executable, "-c", _FLIGHT, state],
        capture_output=True,
        text=True,
        timeout=120,
        check=True,
    )
    got = json.loads(out.stdout.strip().splitlines()[-1])
    if not got["jit"]:
        pytest.skip("NUMBA_DISABLE_JIT: nothing is compiled")
    assert got["messages"] > 0
    assert got["after"] == got["before"]


_NO_CACHE = """
import sys
import numba.core.caching as caching

caching.CacheImpl._locator_classes = []  # nowhere to cache, as for a read-only install
from encircle.protocol import _board
from encircle.sim import kernels
from encircle.sim.library import bench_document
from encircle.sim.scenario import parse_scenario
from encircle.sim.world import World

doc = bench_document(12, 2.0)
doc["network"] = {"loss": 0.2, "state": "medium"}
s = World(parse_scenario(doc, origin="test"), record=False).run().summary
compiled = [f for m in (kernels, _board) for f in vars(m).values() if hasattr(f, "signatures")]
print(s["messages"], s["collisions"], len(compiled))
"""


def test_kernels_compile_without_a_cache_when_there_is_nowhere_to_keep_one() -> None:
    """With no cache directory numba refuses ``cache=True``; the loops are compiled in
    the process instead and a flight runs (it raised a traceback before)."""
    import subprocess
    import sys

    out = subprocess.run(
        [sys.executable, "-c", _NO_CACHE], capture_output=True, text=True, timeout=180
    )
    assert out.returncode == 0, out.stderr[-2000:]
    messages, collisions, count = out.stdout.split()
    assert int(messages) > 0 and collisions == "0" and int(count) > 5

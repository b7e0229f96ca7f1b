"""Relayed liveness in gossip-rank: hop levels on the wire, their merge, the lease rule,
and a multi-hop ring (each drone hears only its near neighbours) that converges, stays
converged and expires a crash."""

from __future__ import annotations

import itertools
import math
import random

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from encircle.errors import ProtocolError
from encircle.protocol.gossip_rank import (
    GAP_HOPS,
    GossipRankAgent,
    hold_mask,
    or_levels,
    union_levels,
)
from encircle.protocol.messages import BeatMessage, decode, encode
from encircle.sim.allocation import AllocationHost
from encircle.sim.network import BroadcastMedium, NetworkConfig

INF = 10**9

# ----------------------------------------------------------------------- the merge


def _dist(levels: list[int] | tuple[int, ...], r: int) -> int:
    """Hops at which member ``r`` is held (a level beyond the last equals the last)."""
    for k, level in enumerate(levels, start=1):
        if (level >> r) & 1:
            return k
    return INF


def _levels(dists: list[int]) -> list[int]:
    """Canonical cumulative levels of per-member hop counts (INF: not held)."""
    top = max((d for d in dists if d < INF), default=0)
    out = [sum(1 << r for r, d in enumerate(dists) if d <= k) for k in range(1, top + 1)]
    while len(out) > 1 and out[-1] == out[-2]:
        out.pop()
    return out


_dists = st.lists(st.sampled_from([1, 2, 3, 4, 5, 7, 12, INF]), min_size=1, max_size=12)


@given(_dists, _dists, st.integers(1, 14))
def test_or_levels_is_the_per_member_minimum_hop_count(
    a: list[int], b: list[int], cap: int
) -> None:
    n = max(len(a), len(b))
    a, b = a + [INF] * (n - len(a)), b + [INF] * (n - len(b))
    acc: list[int] = []
    or_levels(acc, _levels(a), cap)  # as agents hold them: at most cap levels
    or_levels(acc, _levels(b), cap)
    want = [m if m <= cap else INF for m in map(min, a, b)]
    assert [_dist(acc, r) for r in range(n)] == want
    assert len(acc) <= cap and (len(acc) < 2 or acc[-1] != acc[-2])
    assert all(lo & ~hi == 0 for lo, hi in itertools.pairwise(acc))  # cumulative
    other: list[int] = []
    or_levels(other, _levels(b), cap)
    or_levels(other, _levels(a), cap)
    assert other == acc  # commutative, one canonical form


@given(st.lists(_dists, max_size=8))
def test_union_of_windows_is_the_fold_of_or_levels(windows: list[list[int]]) -> None:
    levels = [tuple(_levels(d)) for d in windows]
    acc: list[int] = []
    for w in levels:
        or_levels(acc, w, 32)
    assert union_levels(w for w in levels if w) == acc


@given(_dists)
def test_hold_mask_rules(d: list[int]) -> None:
    union = _levels(d)
    kept = hold_mask(union, 32, 0)
    n = len(d)
    layer = {k: [r for r in range(n) if d[r] == k] for k in range(1, 33)}
    spread = bool(layer[1]) and bool(layer[2])
    for r in range(n):
        if d[r] <= 2:
            assert (kept >> r) & 1  # within two hops: always kept
        elif not spread:
            assert not (kept >> r) & 1  # everybody within two hops: nothing beyond
        else:
            run, longest = 0, 0
            for k in range(1, min(d[r], 33)):
                run = 0 if layer[k] else run + 1
                longest = max(longest, run)
            assert bool((kept >> r) & 1) == (d[r] < INF and longest <= GAP_HOPS)
    capped = hold_mask(union, 3, 0)
    assert all(d[r] <= 3 for r in range(n) if (capped >> r) & 1)  # never beyond relay_hops


def test_a_fleet_within_two_hops_keeps_what_heard_directly_or_vouched_keeps() -> None:
    # the rule before relaying: the union of "heard directly" and "vouched for" windows
    direct, vouched, own = 0b0110, 0b1110, 0b0001
    assert hold_mask([direct, vouched], 32, own) == vouched
    # a member only three hops away when nobody is exactly two hops away: not kept
    assert hold_mask([direct, direct, direct | 0b10000], 32, own) == direct


# ----------------------------------------------------------------------- the wire


def test_beat_with_relayed_levels_round_trips_and_is_checked() -> None:
    alive = 0b011
    beat = BeatMessage(7, 0, 3, 1.5, 99, 5, 0, alive, (0b0111, 0b11111))
    data = encode(beat)
    assert len(data) == 3 + 33 + 3 * 1  # header, fixed part, alive + two levels
    assert decode(data) == beat
    for bad in (
        (0b0101,),  # not a superset of alive
        (0b0111, 0b0111),  # trailing duplicate
        (0b011,),  # equal to alive
        (1 << 5 | 0b111,),  # a bit beyond count
    ):
        with pytest.raises(ProtocolError):
            encode(BeatMessage(7, 0, 3, 1.5, 99, 5, 0, alive, bad))
    # the same checks on decode: the last level replaced by a duplicate of the one below
    forged = data[:-1] + bytes([0b0111])
    with pytest.raises(ProtocolError):
        decode(forged)


def test_relay_hops_is_checked() -> None:
    for bad in (1, 2.5, 300):
        with pytest.raises(ValueError):
            GossipRankAgent(rng=random.Random(0), relay_hops=bad)  # type: ignore[arg-type]


# ----------------------------------------------------------------------- a ring


def _ring(
    n: int, seed: int, crash_at: float | None, t_end: float, **options: int
) -> tuple[AllocationHost, list[tuple[float, bool, set[int | None]]], int | None]:
    """``n`` drones still on a circle, each hearing its two nearest neighbours on each
    side (range 2.5 spacings), 20 % loss; samples (t, consensus, sizes) every 0.5 s."""
    radius = 100.0
    spacing = 2.0 * radius * math.sin(math.pi / n)
    cfg = NetworkConfig(loss=0.2, range_m=2.5 * spacing, delay_s=(0.001, 0.03))
    med = BroadcastMedium(cfg, seed=seed)
    host = AllocationHost("gossip-rank", med, seed=seed, agent_options=dict(options))
    for _ in range(n):
        host.add_drone(0.0)
    ang = 2.0 * math.pi * np.arange(n) / n
    pos = np.stack([radius * np.cos(ang), radius * np.sin(ang), np.zeros(n)], axis=1)
    med.set_positions(med.index_of(list(range(n))), pos)
    log: list[tuple[float, bool, set[int | None]]] = []
    crashed: int | None = None
    t = 0.0
    while t < t_end:
        t += 0.5
        if crash_at is not None and crashed is None and t >= crash_at:
            crashed = host.agents[0].token  # type: ignore[attr-defined]
            host.crash(0, t)
        host.advance(t)
        log.append((t, host.in_consensus, {host.agents[i].fleet_size for i in host.live}))
    return host, log, crashed


@pytest.mark.parametrize("seed", [1, 2])
def test_a_ring_beyond_two_hops_converges_and_stays_converged(seed: int) -> None:
    host, log, _ = _ring(32, seed, None, 40.0)  # 8 hops across
    first = next(t for t, ok, _ in log if ok)
    assert first <= 15.0
    assert all(ok and sizes == {32} for t, ok, sizes in log if t >= first)
    # the liveness of the far side came over several hops
    agent = host.agents[0]
    assert isinstance(agent, GossipRankAgent)
    assert any(len(w) > 3 for w in agent._windows)
    assert host.sent_by_kind["BeatMessage"] > 0


def test_a_ring_with_direct_and_vouched_liveness_only_splits() -> None:
    """The rule before relaying (relay_hops = 2) on the same ring: far members expire."""
    _, log, _ = _ring(32, 1, None, 40.0, relay_hops=2)
    assert not all(ok for t, ok, _ in log if t >= 20.0)


def test_a_crash_in_the_ring_is_expired_by_everybody_within_the_bound() -> None:
    host, log, token = _ring(32, 3, 20.0, 60.0)
    assert all(ok for t, ok, _ in log if 15.0 <= t < 20.0)
    agents = [host.agents[i] for i in host.live]
    assert token is not None and all(isinstance(a, GossipRankAgent) for a in agents)
    # every live drone dropped it, and the fleet agrees again on 31 with distinct slots
    assert all(token not in a._members for a in agents)  # type: ignore[attr-defined]
    expired_by = next(t for t, ok, sizes in log if t > 20.0 and ok and sizes == {31})
    # bound (docs/protocol.md): lease + 2 windows per hop up to relay_hops beyond it
    lease = 8 * 1.1 * 0.5
    assert expired_by - 20.0 <= lease + 2 * 1.1 * 0.5 * 32
    assert all(ok and sizes == {31} for t, ok, sizes in log if t >= expired_by)

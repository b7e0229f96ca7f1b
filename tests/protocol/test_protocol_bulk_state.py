"""Bulk reception leaves every gossip-rank agent in the per-datagram path's state.

The simulator's bulk paths (:class:`~encircle.protocol.gossip_rank.BeatBoard`: BEATs that
change nothing, the heartbeat counters of FULL entries, pending alive bits) defer some
effects until an agent reads them.  Once flushed, each agent's whole state - view,
counters, tombstones, lease windows, timers and its random stream - must be the one the
per-datagram path gives it, at every checkpoint of a lossy run with joins, leaves and
crashes.
"""

from __future__ import annotations

import random
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from encircle.protocol._board import _full_word
from encircle.protocol._order import stable_argsort_float, stable_argsort_int
from encircle.protocol.gossip_rank import BeatBoard, GossipRankAgent
from encircle.protocol.messages import (
    FullMessage,
    bitset_to_int,
    full_parts,
    int_to_bitset,
    packed_bits,
)
from encircle.sim.network import BatchedMedium, NetworkConfig
from encircle.sim.scenario import parse_scenario
from encircle.sim.world import World


def _doc(drones: int, seed: int, range_m: float | None = None) -> dict[str, Any]:
    network: dict[str, Any] = {"loss": 0.3, "duplicate": 0.05}
    if range_m is not None:
        network["range_m"] = range_m
    return {
        "shape": {"kind": "circle", "harmonics": 4, "scale_m": 40.0},
        "fleet": {"drones": drones, "takeoff": "grid", "spacing_m": 3.0},
        "network": network,
        "events": [
            {"t_s": 3.0, "leave": 2, "silent": True},
            {"t_s": 3.5, "leave": 1},
            {"t_s": 4.0, "join": 3},
        ],
        "run": {"duration_s": 7.0, "dt_s": 0.02, "seed": seed, "log_rate_hz": 0.0},
    }


def _state(a: GossipRankAgent) -> tuple[Any, ...]:
    board = a._board
    if board is not None:  # what the agent's next event would apply first
        board.flush(a)
        board.flush_beats(a)
    return (
        a._token,
        a._seq,
        a._beat,
        sorted(a._members.items()),
        sorted(a._seqs.items()),
        list(a._keys),
        a._digest,
        sorted(a._dead.items()),
        list(a._relay_cur),  # copies: the agent changes its own lists in place
        list(a._relay_prev),
        (a._since, a._held, a._deep),
        a._direct_cur,
        a._direct_prev,
        list(a._windows),
        a._group_max,
        a._repair_from,
        a._repair_u,
        a._last_change,
        a._first_settled,
        a._heard_equal,
        a._settled,
        a._next_beat,
        dict(a.sent),
        a._rng.getstate(),
    )


def _fleet_state(w: World) -> dict[int, tuple[Any, ...]]:
    return {d: _state(a) for d, a in sorted(w.agents.items()) if isinstance(a, GossipRankAgent)}


def _states_at(
    doc: dict[str, Any], checkpoints: tuple[float, ...], *, bulk: bool
) -> tuple[list[dict[int, tuple[Any, ...]]], World]:
    """Fly ``doc`` (``bulk``: with the bulk paths, else per datagram); every agent's
    state at each checkpoint (s), and the world."""
    w = World(parse_scenario(doc, origin="t"), record=False, bulk=bulk)
    out = []
    for t in checkpoints:
        w.run(until_s=t)
        out.append(_fleet_state(w))
    return out, w


def _bulk_world_after_checkpoints(doc: dict[str, Any], checkpoints: tuple[float, ...]) -> World:
    """Fly ``doc`` with the bulk paths and with the per-datagram path; assert every
    agent's state is the same at each checkpoint (s); the bulk world."""
    fast, world = _states_at(doc, checkpoints, bulk=True)
    slow, _ = _states_at(doc, checkpoints, bulk=False)
    for t, a, b in zip(checkpoints, fast, slow, strict=True):
        assert a == b, f"agents differ at t = {t} s"
    return world


@pytest.mark.parametrize(("seed", "range_m"), [(3, None), (11, None), (5, 9.0)])
def test_bulk_agents_match_per_datagram_agents_at_every_checkpoint(
    seed: int, range_m: float | None
) -> None:
    """With a radio range of 9 m the 3 m grid is two hops across and the fleet spreads
    beyond it as it flies out: BEATs relay hop levels."""
    world = _bulk_world_after_checkpoints(
        _doc(24, seed, range_m), (0.3, 0.6, 1.0, 1.5, 2.5, 3.6, 4.5, 7.0)
    )
    board = world._board
    assert board is not None and board.bulk_delivered > (1000 if range_m is None else 500)
    claims = world._claims  # the boot's CLAIMs went through the claim board
    assert claims is not None and claims.bulk_delivered > 150
    if range_m is not None:
        assert board._lv >= 2  # relayed levels went through the bulk path
        agents = [a for a in world.agents.values() if isinstance(a, GossipRankAgent)]
        assert any(len(w) > 2 for a in agents for w in a._windows)


@pytest.mark.parametrize(("seed", "range_m"), [(4, None), (6, 9.0)])
def test_full_parts_in_bulk_and_at_once_match_one_by_one(
    seed: int, range_m: float | None, monkeypatch: pytest.MonkeyPatch
) -> None:
    """FULLs in parts (here of at most 230 bytes: 24 members in 3 parts): the bulk world,
    whose agents take a run of parts at once (:meth:`GossipRankAgent._equal_part` for the
    later parts to an equal view), leaves every agent in the state of the per-datagram
    world whose agents take every part through ``_on_message``."""
    import encircle.protocol.gossip_rank as gr

    monkeypatch.setattr(gr, "full_parts", lambda msg: full_parts(msg, limit=230))
    doc = _doc(24, seed, range_m)
    cps = (0.3, 0.6, 1.0, 1.5, 2.5, 3.6, 4.5, 7.0)
    taken = 0
    original = GossipRankAgent._equal_part

    def counted(self: GossipRankAgent, msg: FullMessage, now: float) -> bool:
        nonlocal taken
        ok = original(self, msg, now)
        taken += ok
        return ok

    monkeypatch.setattr(GossipRankAgent, "_equal_part", counted)
    fast, world = _states_at(doc, cps, bulk=True)
    assert taken > 50 and world._board is not None and world._board.bulk_delivered > 500
    monkeypatch.setattr(GossipRankAgent, "_equal_part", lambda self, msg, now: False)
    slow, _ = _states_at(doc, cps, bulk=False)
    for t, a, b in zip(cps, fast, slow, strict=True):
        assert a == b, f"agents differ at t = {t} s"


@settings(max_examples=12, deadline=None)
@given(
    st.integers(0, 2**16),
    st.integers(3, 30),
    st.sampled_from([0.0, 0.2, 0.5]),
    st.sampled_from([0.0, 0.15]),
    st.sampled_from([None, 0.1, 0.3, 0.6]),
)
def test_claim_board_boot_matches_per_datagram_boot(
    seed: int, drones: int, loss: float, duplicate: float, event_s: float | None
) -> None:
    """The initial cohort's CLAIMs in bulk (:class:`ClaimBoard`) leave every agent in the
    per-datagram state through the boot, with joiners and a leave and a crash while the
    cohort is still claiming (their messages end a receiver's claim mode)."""
    doc = _doc(drones, seed)
    doc["network"] = {"loss": loss, "duplicate": duplicate, "delay_ms": [1.0, 40.0]}
    doc["events"] = (
        []
        if event_s is None
        else [
            {"t_s": event_s, "join": 2},
            {"t_s": event_s + 0.05, "leave": 1},
            {"t_s": event_s + 0.1, "leave": 1, "silent": True},
        ]
    )
    doc["run"]["duration_s"] = 2.5
    world = _bulk_world_after_checkpoints(doc, (0.1, 0.25, 0.4, 0.55, 0.7, 1.0, 1.6, 2.5))
    claims = world._claims
    assert claims is not None and (claims.bulk_delivered > 0 or drones < 10)


@settings(max_examples=100, deadline=None)
@given(st.integers(0, 2**32), st.integers(0, 3000), st.sampled_from([3, 300, 65_000, 70_000]))
def test_radix_argsort_is_the_stable_argsort(seed: int, size: int, span: int) -> None:
    a = np.random.default_rng(seed).integers(-5, span, size)
    assert stable_argsort_int(a).tolist() == np.argsort(a, kind="stable").tolist()


@settings(max_examples=100, deadline=None)
@given(st.integers(0, 2**32), st.integers(0, 3000), st.booleans())
def test_fast_float_argsort_is_the_stable_argsort(seed: int, size: int, ties: bool) -> None:
    rng = np.random.default_rng(seed)
    a = rng.integers(0, 40, size) / 8.0 if ties else rng.random(size)
    assert stable_argsort_float(a).tolist() == np.argsort(a, kind="stable").tolist()


@given(st.integers(0, 300))
def test_full_words_are_the_packed_full_bitset(count: int) -> None:
    words = (count + 63) // 64 + 1
    full = (1 << count) - 1
    want = [(full >> (64 * k)) & 0xFFFFFFFFFFFFFFFF for k in range(words)]
    assert [int(_full_word(count, k)) for k in range(words)] == want


@settings(max_examples=300, deadline=None)
@given(st.integers(0, 2**1100), st.integers(0, 1030))
def test_bitset_round_trip_matches_the_bitwise_definition(value: int, count: int) -> None:
    bits = int_to_bitset(value, count)
    assert bits == tuple(bool((value >> i) & 1) for i in range(count))
    assert all(type(b) is bool for b in bits)
    assert bitset_to_int(bits) == packed_bits(bits) == value & ((1 << count) - 1)
    assert packed_bits(tuple(bits)) == packed_bits(bits)  # a copy: not memoised


def _drain(ordered: bool, seed: int) -> tuple[list[tuple[float, int, int]], tuple[int, ...]]:
    cfg = NetworkConfig(loss=0.2, duplicate=0.1, delay_s=(0.001, 0.03))
    med = BatchedMedium(cfg, seed=seed, bucket_s=0.02)
    for node in range(12):
        med.add_node(node)
    rng = np.random.default_rng(seed)
    got: list[tuple[float, int, int]] = []
    for step in range(1, 60):
        now = 0.02 * step
        if step == 30:
            med.crash(3)
        while True:
            w = med.peek(now, ordered=ordered)
            if not len(w):
                break
            order = stable_argsort_float(w.times)
            got += [  # copies to a crashed node are dropped (not always in a window)
                (float(w.times[k]), int(w.receivers[k]), int(w.batches[k]))
                for k in order.tolist()
                if w.live[k]
            ]
            med.consume(len(w))
        senders = rng.choice(12, size=int(rng.integers(0, 5)), replace=False).tolist()
        med.broadcast_many([(s, bytes([s, step]), s) for s in senders], now)
    st_ = med.stats
    return got, (st_.sent, st_.delivered, st_.dropped, st_.bytes_delivered, med.pending)


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_unordered_whole_bucket_windows_hold_the_ordered_copies(seed: int) -> None:
    assert _drain(False, seed) == _drain(True, seed)


def test_full_counters_in_bulk_equal_learning_each_entry() -> None:
    board = BeatBoard()
    others = [GossipRankAgent(rng=random.Random(100 + k)) for k in range(4)]
    a, ref = (GossipRankAgent(rng=random.Random(7)) for _ in range(2))
    board.attach(a, 0)
    for k, o in enumerate(others):
        board.attach(o, k + 1)
    for agent in (a, ref):
        agent.tick(1.0)  # its claim
    assert a._seq == 0 and _state(a) == _state(ref)
    t0, t1, t2, t3 = (o.token for o in others)
    fulls = [
        FullMessage(t0, 0, 3, 0.0, 123, ((t0, 0, 3), (t1, 0, 5), (999, 0, 2)), ()),
        # a token named twice: learnt entry by entry; a tombstone of a member
        FullMessage(
            t1, 0, 6, 0.0, 456, ((t1, 0, 6), (t2, 0, 1), (t2, 0, 9), (t3, 1, 4)), ((t0, 2),)
        ),
        # counters of known members (and of the receiver itself) only, then a tombstone
        # newer than a pending counter
        FullMessage(t2, 0, 7, 0.0, 789, ((t0, 0, 8), (t3, 1, 2), (a.token, 0, 50)), ((t1, 10),)),
        FullMessage(t3, 1, 9, 0.0, 321, ((t0, 0, 12), (t2, 0, 11), (t3, 1, 9)), ((t2, 11),)),
        # a counter left pending by one FULL outdates the next one's tombstone
        FullMessage(t0, 0, 13, 0.0, 654, ((t0, 0, 13), (t3, 1, 20)), ()),
        FullMessage(t0, 0, 14, 0.0, 987, ((t0, 0, 14),), ((t3, 15),)),
    ]
    for k, msg in enumerate(fulls):
        now = 1.1 + 0.1 * k
        assert a.receive(msg, now) == ref.receive(msg, now)
        # the view, without applying the pending counters (the agent applies them)
        views = [(list(x._keys), x._digest, sorted(x._dead.items())) for x in (a, ref)]
        assert views[0] == views[1], f"after FULL {k}"
    assert _state(a) == _state(ref)
    assert t1 not in a._members and t2 not in a._members
    assert a._members[t0] == 14 and a._members[t3] == 20

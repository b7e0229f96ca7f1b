"""Every message a drone sends fits one datagram, in both hosts.

The runtime seals each message into at most 1400 bytes (``MAX_PAYLOAD`` = 1354 before its
header and tag) and refuses a larger one; the simulator's medium drops it the same way.
A FULL of more than 82 members does not fit: it travels in parts (kind FULL_PART).  A BEAT
carries as many relayed levels as fit.  A fleet whose smallest messages cannot fit is
refused by every host.
"""

from __future__ import annotations

import struct

import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

import encircle.protocol.gossip_rank as gossip_rank
from encircle.errors import ProtocolError, ScenarioError
from encircle.protocol import MAX_PAYLOAD, PROTOCOLS, Kind
from encircle.protocol.messages import (
    BeatMessage,
    FullMessage,
    StaticMessage,
    beat_levels_fit,
    decode,
    encode,
    full_parts,
    largest_fleet,
)
from encircle.runtime.security import MAX_DATAGRAM, OVERHEAD
from encircle.sim.allocation import AllocationScenario, run_allocation
from encircle.sim.library import bench_document
from encircle.sim.network import BroadcastMedium
from encircle.sim.scenario import most_drones, parse_scenario
from encircle.sim.world import World

HEADER = "ec04"


def _full(n_entries: int, n_tombs: int, *, start: int = 2) -> FullMessage:
    entries = tuple((start + 7 * i, i, 100 + i) for i in range(n_entries))
    tombs = tuple((10**9 + 3 * i, 5 + i) for i in range(n_tombs))
    return FullMessage(0xAB, 4, 77, 1.5, 0x1234_5678_9ABC_DEF0, entries, tombs)


def test_runtime_seals_the_wire_formats_bound() -> None:
    assert MAX_DATAGRAM == MAX_PAYLOAD + OVERHEAD == 1400


def test_full_part_exact_bytes() -> None:
    msg = FullMessage(1, 2, 3, 0.5, 9, ((7, 0, 4),), ((8, 6),), 1, 3, 5)
    expected = (
        bytes.fromhex(HEADER + "07")
        + struct.pack(">QIIHQHHHHH", 1, 2, 3, 50, 9, 1, 1, 1, 3, 5)
        + struct.pack(">QII", 7, 0, 4)
        + struct.pack(">QI", 8, 6)
    )
    assert encode(msg) == expected
    assert decode(expected) == msg
    assert msg.members == 5
    whole = FullMessage(1, 2, 3, 0.5, 9, ((7, 0, 4),))
    assert encode(whole)[2] == Kind.FULL and whole.members == 1


@pytest.mark.parametrize(
    ("part", "parts", "view_size", "n_entries"),
    [(0, 1, 5, 1), (3, 3, 5, 1), (0, 2, 0, 1)],
    ids=["one part", "part beyond parts", "more entries than the view"],
)
def test_malformed_full_parts_are_refused(
    part: int, parts: int, view_size: int, n_entries: int
) -> None:
    body = struct.pack(">QIIHQHHHHH", 1, 2, 3, 50, 9, n_entries, 0, part, parts, view_size)
    data = bytes.fromhex(HEADER + "07") + body + struct.pack(">QII", 7, 0, 4) * n_entries
    with pytest.raises(ProtocolError):
        decode(data)
    msg = FullMessage(1, 2, 3, 0.5, 9, ((7, 0, 4),) * n_entries, (), part, parts, view_size)
    with pytest.raises(ProtocolError):
        encode(msg)


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 1500), st.integers(0, 400))
@example(82, 0)  # the largest whole FULL without tombstones
@example(83, 0)
@example(0, 0)
def test_full_parts_fit_and_merge_to_the_whole(n_entries: int, n_tombs: int) -> None:
    msg = _full(n_entries, n_tombs)
    parts = full_parts(msg)
    wire = [encode(p) for p in parts]
    assert all(len(w) <= MAX_PAYLOAD for w in wire)
    if len(encode(msg)) <= MAX_PAYLOAD:
        assert parts == (msg,)  # a view that fits travels as it did: one FULL
    else:
        assert len(parts) >= 2 and all(w[2] == Kind.FULL_PART for w in wire)
    back = [decode(w) for w in wire]
    assert back == list(parts)
    assert [p.part for p in back] == list(range(len(parts)))
    assert {(p.token, p.seq, p.beat, p.digest, p.parts, p.members) for p in back} == {
        (msg.token, msg.seq, msg.beat, msg.digest, len(parts), n_entries)
    }
    assert tuple(e for p in back for e in p.entries) == msg.entries
    assert tuple(t for p in back for t in p.tombstones) == msg.tombstones


def _levels(count: int, depth: int) -> tuple[int, ...]:
    """``depth`` strictly growing levels over ``count`` bits (alive = bit 0)."""
    return tuple((1 << (2 + j)) - 1 for j in range(depth))


@settings(max_examples=40, deadline=None)
@given(st.integers(1, largest_fleet(Kind.BEAT)))
@example(82)
@example(330)
@example(largest_fleet(Kind.BEAT))
def test_beat_levels_fit_is_the_most_that_fits(count: int) -> None:
    fit = beat_levels_fit(count)
    assert fit >= 0
    depth = min(fit, count - 2) if count >= 2 else 0
    beat = BeatMessage(5, 0, 1, 0.0, 0, count, 0, 1, _levels(count, depth))
    assert len(encode(beat)) <= MAX_PAYLOAD
    if fit < gossip_rank.MAX_RELAYED and fit + 1 <= count - 2:
        over = BeatMessage(5, 0, 1, 0.0, 0, count, 0, 1, _levels(count, fit + 1))
        assert len(encode(over)) > MAX_PAYLOAD


def test_largest_fleets_are_the_largest_whose_messages_fit() -> None:
    n = largest_fleet(Kind.BEAT)
    assert len(encode(BeatMessage(5, 0, 1, 0.0, 0, n, 0, 1))) <= MAX_PAYLOAD
    assert len(encode(BeatMessage(5, 0, 1, 0.0, 0, n + 1, 0, 1))) > MAX_PAYLOAD
    assert beat_levels_fit(n + 1) == -1
    m = largest_fleet(Kind.STATIC)
    assert len(encode(StaticMessage(0, (True,) * m, 1))) <= MAX_PAYLOAD
    assert len(encode(StaticMessage(0, (True,) * (m + 1), 1))) > MAX_PAYLOAD
    assert {PROTOCOLS[p].max_fleet for p in PROTOCOLS} == {
        largest_fleet(k) for k in (Kind.BEAT, Kind.STATIC, Kind.DYNAMIC)
    }


def test_the_medium_refuses_what_the_runtime_cannot_seal() -> None:
    medium = BroadcastMedium(seed=1)
    for node in ("a", "b"):
        medium.add_node(node)
    medium.broadcast("a", bytes(MAX_PAYLOAD + 1), 0.0)
    medium.broadcast_many([("a", bytes(MAX_PAYLOAD + 1), -1), ("b", bytes(10), -1)], 0.0)
    assert medium.stats.oversize == 2 and medium.stats.sent == 1
    medium.broadcast("a", bytes(MAX_PAYLOAD), 0.0)
    assert medium.stats.sent == 2


def test_a_fleet_beyond_the_radio_view_allocates_with_full_parts(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """120 drones (a FULL of 1953 bytes), 20 % loss, a crash, a leave and a join: every
    message fits (none refused), FULLs travel in parts, and every run ends in consensus.
    Without the parts the medium refuses the drones' FULLs, as the runtime did."""
    sc = AllocationScenario("gossip-rank", 120, loss=0.2, joins=1, leaves=1, crashes=1)
    r = run_allocation(sc, 3)
    assert r.success and r.oversize == 0
    assert r.by_kind_total.get("FullMessage", 0) > 0
    monkeypatch.setattr(gossip_rank, "full_parts", lambda msg: (msg,))
    assert run_allocation(sc, 3).oversize > 0


def test_hosts_refuse_a_fleet_whose_beats_cannot_fit() -> None:
    too_many = largest_fleet(Kind.BEAT) + 1
    with pytest.raises(ScenarioError, match="datagram"):
        AllocationScenario("gossip-rank", too_many - 5, joins=5).validate()
    AllocationScenario("gossip-rank", too_many - 5, joins=4).validate()
    # the flight simulator: 10 000 drones (its most) and spares waiting to fly in
    doc = bench_document(10_000, 1.0)
    doc["battery"], doc["spares"] = {}, {"count": too_many - 10_000}
    scenario = parse_scenario(doc, origin="bench")
    with pytest.raises(ScenarioError, match=f"up to {too_many} drones in one group"):
        World(scenario)
    assert most_drones(scenario) == 10_000


@pytest.mark.parametrize("members", [82, 400, 1000])
def test_an_agents_beat_carries_the_levels_that_fit(members: int) -> None:
    """An agent holding more relayed levels than one datagram carries (a long chain of
    hops, ``relay_hops`` at its most) sends the nearest ones that fit."""
    import random

    agent = gossip_rank.GossipRankAgent(rng=random.Random(1), relay_hops=257)
    me = agent._token
    agent._seq = 0
    agent._keys = sorted([(0, me)] + [(1 + i, 10 + i) for i in range(members - 1)])
    agent._members = {t: 1 for _, t in agent._keys}
    rank = {t: r for r, (_, t) in enumerate(agent._keys)}[me]
    held = 255
    bits = [r for r in range(members) if r != rank]
    agent._relay_cur = [
        (1 << rank) | sum(1 << b for b in bits[: j + 1]) for j in range(min(held, members - 1))
    ]
    beat = agent._beat_msg(0.0)
    assert len(beat.relayed) == min(beat_levels_fit(members), len(agent._relay_cur))
    assert len(encode(beat)) <= MAX_PAYLOAD
    assert decode(encode(beat)) == beat
    assert beat.relayed == tuple(agent._relay_cur[: len(beat.relayed)])


def test_the_runtime_seals_every_part_and_opens_it_to_the_same_facts() -> None:
    from encircle.runtime.security import Authenticator

    sender, receiver = Authenticator(bytes(range(32))), Authenticator(bytes(range(32)))
    whole = _full(1000, 50)
    with pytest.raises(ValueError, match="exceeds"):
        sender.seal(encode(whole))
    got = []
    for part in full_parts(whole):
        datagram = sender.seal(encode(part))
        assert len(datagram) <= MAX_DATAGRAM
        opened = receiver.open(datagram)
        assert opened is not None
        got.append(decode(opened.payload))
    assert tuple(e for p in got for e in p.entries) == whole.entries

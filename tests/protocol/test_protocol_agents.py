"""Agents: the sans-IO contract, bijections under faults, and the paper's movement rules."""

from __future__ import annotations

import random

import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from encircle.errors import ProtocolError, ScenarioError
from encircle.protocol import (
    DEFAULT_PROTOCOL,
    PROTOCOLS,
    ClaimMessage,
    PoseMessage,
    StateMessage,
    create_agent,
    encode,
)
from encircle.protocol.gossip_rank import GossipRankAgent
from encircle.sim.allocation import (
    AllocationHost,
    AllocationScenario,
    movement_ok,
    run_allocation,
    summarize,
)
from encircle.sim.network import BroadcastMedium, NetworkConfig

# ----------------------------------------------------------------------- contract


def _agent(name: str) -> object:
    return create_agent(name, rng=random.Random(1), fleet_size=4, now=0.0)


@pytest.mark.parametrize("name", sorted(PROTOCOLS))
def test_receive_never_raises_and_counts_garbage(name: str) -> None:
    agent = create_agent(name, rng=random.Random(1), fleet_size=4, now=0.0)
    for junk in (b"", b"\x00" * 7, b"\xec\x01\x04" + b"\xff" * 40, bytes(range(256))):
        assert agent.receive(junk, 0.1) == []
    assert agent.rejected == 4
    state = StateMessage((0.0, 0.0, -10.0), (0.0, 0.0, 0.0), 1, 4)
    pose = PoseMessage(1, 1.0, 0.0, (1.0, 0.0, 0.0), 0.0, 0.0, 0.0, 0.0)
    assert agent.receive(encode(state), 0.2) == []
    assert agent.receive(pose, 0.2) == []
    assert agent.rejected == 4


@pytest.mark.parametrize("name", sorted(PROTOCOLS))
def test_leave_makes_agent_inert(name: str) -> None:
    agent = create_agent(name, rng=random.Random(2), fleet_size=3, now=0.0)
    while agent.next_deadline is not None and agent.next_deadline < 1.0:
        agent.tick(agent.next_deadline)
    agent.leave(1.0)
    assert agent.tick(5.0) == []
    assert agent.receive(encode(ClaimMessage(5, 0, 1)), 5.0) == []
    assert agent.next_deadline is None
    assert agent.leave(6.0) == []


def test_registry_and_errors() -> None:
    assert DEFAULT_PROTOCOL in PROTOCOLS
    assert isinstance(create_agent(rng=random.Random(0)), GossipRankAgent)
    with pytest.raises(ProtocolError):
        create_agent("nope", rng=random.Random(0))
    with pytest.raises(ProtocolError):
        create_agent("paper-static", rng=random.Random(0), fleet_size=None)


def test_randomness_only_from_injected_rng() -> None:
    def trace(seed: int) -> list[bytes]:
        a = create_agent(rng=random.Random(seed), now=0.0)
        out = []
        t = 0.0
        for _ in range(5):
            t = a.next_deadline or t + 1
            out += [encode(m) for m in a.tick(t)]
        return out

    assert trace(3) == trace(3)
    assert trace(3) != trace(4)


def test_single_drone_settles_alone() -> None:
    a = create_agent(rng=random.Random(0), now=0.0)
    t = 0.0
    for _ in range(20):
        t = a.next_deadline or t
        a.tick(t)
    assert (a.slot, a.fleet_size, a.settled) == (0, 1, True)


# ----------------------------------------------------------------------- bijections


@pytest.mark.parametrize("name", ["paper-static", "gossip-rank", "paper-dynamic"])
@pytest.mark.parametrize("n", [1, 2, 7, 25])
def test_every_protocol_reaches_a_bijection_without_loss(name: str, n: int) -> None:
    sc = AllocationScenario(name, n)
    for seed in range(3):
        r = run_allocation(sc, seed)
        assert r.success, (name, n, seed, r.reason)
        assert r.first_consensus_s is not None


@settings(max_examples=40, deadline=None)
@given(
    seed=st.integers(0, 10_000),
    n=st.integers(2, 40),
    loss=st.sampled_from([0.0, 0.1, 0.3, 0.5]),
)
def test_paper_static_with_timeout_survives_loss(seed: int, n: int, loss: float) -> None:
    r = run_allocation(AllocationScenario("paper-static", n, loss=loss), seed)
    assert r.success, r.reason


@settings(max_examples=80, deadline=None)
@given(
    seed=st.integers(0, 10_000),
    n=st.integers(2, 20),
    loss=st.sampled_from([0.0, 0.2, 0.5]),
    dup=st.sampled_from([0.0, 0.1]),
    reorder=st.booleans(),
    joins=st.integers(0, 2),
    leaves=st.integers(0, 1),
    crashes=st.integers(0, 1),
    partition=st.sampled_from([0.0, 2.0, 5.0]),
)
def test_gossip_rank_always_ends_in_an_agreed_bijection(
    seed: int,
    n: int,
    loss: float,
    dup: float,
    reorder: bool,
    joins: int,
    leaves: int,
    crashes: int,
    partition: float,
) -> None:
    assume(leaves + crashes < n + joins)
    sc = AllocationScenario(
        "gossip-rank",
        n,
        loss=loss,
        dup=dup,
        reorder=reorder,
        joins=joins,
        leaves=leaves,
        crashes=crashes,
        partition_s=partition,
    )
    r = run_allocation(sc, seed)
    assert r.success, r.reason
    assert r.final_drones == n + joins - leaves - crashes


def test_three_silent_crashes_are_detected() -> None:
    r = run_allocation(AllocationScenario("gossip-rank", 12, loss=0.3, crashes=3), 5)
    assert r.success and r.final_drones == 9


def test_summary_counts_failures() -> None:
    sc = AllocationScenario("paper-dynamic", 6, crashes=1, horizon_s=5.0)
    results = [run_allocation(sc, s) for s in range(2)]
    doc = summarize(sc, results)
    # the paper's dynamic protocol has no crash detection: the crashed drone's slot leaks
    assert doc["failures"] == 2 and doc["success_rate"] == 0.0 and doc["runs"] == 2


def test_bad_scenarios() -> None:
    for sc in (
        AllocationScenario("x", 3),
        AllocationScenario("gossip-rank", 0),
        AllocationScenario("gossip-rank", 3, loss=1.2),
    ):
        with pytest.raises(ScenarioError):
            sc.validate()


# ----------------------------------------------------------------------- movement rules


def _settled_host(name: str, n: int, seed: int, loss: float = 0.0) -> AllocationHost:
    medium = BroadcastMedium(NetworkConfig(loss=loss, total_order=name == "paper-dynamic"), seed)
    host = AllocationHost(name, medium, seed=seed)
    for _ in range(n):
        if name == "paper-dynamic":
            host.run_until(lambda: host.in_consensus and host.all_settled, host.now + 60)
            host.add_drone(host.now + 0.1)
        else:
            host.add_drone(0.0)
    assert host.run_until(lambda: host.in_consensus and host.all_settled, host.now + 60)
    return host


def _apply(host: AllocationHost, kind: str, rng: random.Random) -> None:
    before = host.slots()
    t = host.now + rng.uniform(0.1, 1.0)
    if kind == "join":
        subject = host.add_drone(t)
    else:
        subject = rng.choice(sorted(host.live))
        (host.leave if kind == "leave" else host.crash)(subject, t)
    assert host.run_until(lambda: host.in_consensus and host.all_settled, host.now + 60)
    assert movement_ok(before, host.slots(), kind, subject), (kind, before, host.slots())


@settings(max_examples=30, deadline=None)
@given(
    seed=st.integers(0, 10_000),
    n=st.integers(2, 12),
    changes=st.lists(st.sampled_from(["join", "leave"]), min_size=1, max_size=4),
    name=st.sampled_from(["gossip-rank", "paper-dynamic"]),
)
def test_join_takes_last_slot_and_leave_shifts_only_drones_above(
    seed: int, n: int, changes: list[str], name: str
) -> None:
    host = _settled_host(name, n, seed)
    rng = random.Random(seed)
    for kind in changes:
        if kind == "leave" and len(host.live) < 2:
            continue
        _apply(host, kind, rng)


@settings(max_examples=20, deadline=None)
@given(seed=st.integers(0, 10_000), n=st.integers(3, 12))
def test_gossip_rank_movement_rules_hold_under_loss_and_crash(seed: int, n: int) -> None:
    host = _settled_host("gossip-rank", n, seed, loss=0.3)
    rng = random.Random(seed)
    for kind in ("join", "crash", "leave", "join"):
        _apply(host, kind, rng)


def test_movement_ok_detects_violations() -> None:
    before = {0: 0, 1: 1, 2: 2}
    assert movement_ok(before, {0: 0, 2: 1}, "leave", 1)
    assert not movement_ok(before, {0: 1, 2: 0}, "leave", 1)
    assert movement_ok(before, {0: 0, 1: 1, 2: 2, 3: 3}, "join", 3)
    assert not movement_ok(before, {0: 0, 1: 1, 2: 3, 3: 2}, "join", 3)

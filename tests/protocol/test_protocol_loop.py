"""The one protocol event loop, one event at a time (the allocation simulator's way)."""

from __future__ import annotations

from collections.abc import Hashable

from hypothesis import given, settings
from hypothesis import strategies as st

from encircle.sim.allocation import AllocationHost, AllocationScenario, run_allocation
from encircle.sim.loop import ProtocolLoop
from encircle.sim.network import BroadcastMedium, Delivery, NetworkConfig

Event = tuple[str, float, Hashable, bytes]


class _Nodes:
    """Toy nodes: node k fires every ``0.05 * (1 + k % 3)`` s and broadcasts its id."""

    def __init__(self, medium: BroadcastMedium, n: int) -> None:
        self.medium = medium
        self.n = n
        self.deadline = {k: 0.01 * k for k in range(n)}
        self.events: list[Event] = []
        for k in range(n):
            medium.add_node(k)

    def period(self, node: Hashable) -> float:
        assert isinstance(node, int)
        return 0.05 * (1 + node % 3)

    def fire(self, node: Hashable, now: float) -> float:
        assert isinstance(node, int)
        self.events.append(("fire", now, node, b""))
        self.medium.broadcast(node, bytes([node]), now)
        self.deadline[node] = now + self.period(node)
        return self.deadline[node]

    def deliver(self, now: float, node: Hashable, payload: bytes) -> None:
        self.events.append(("rx", now, node, payload))


def _world(seed: int, n: int) -> tuple[ProtocolLoop, _Nodes]:
    medium = BroadcastMedium(NetworkConfig(loss=0.2, delay_s=(0.0, 0.03)), seed=seed)
    nodes = _Nodes(medium, n)
    loop = ProtocolLoop(medium, respin_s=0.01)
    for k, t in nodes.deadline.items():
        loop.schedule(k, t)
    return loop, nodes


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 10_000), n=st.integers(1, 6), t_end=st.floats(0.0, 1.5))
def test_step_replays_run_until_event_for_event(seed: int, n: int, t_end: float) -> None:
    a_loop, a = _world(seed, n)

    def deliver_all(batch: list[Delivery], now: float) -> None:
        for d in batch:
            a.deliver(d.time, d.receiver, d.payload)

    a_loop.run_until(t_end, deliver_all, a.fire)
    b_loop, b = _world(seed, n)
    steps = 0

    def fire_and_reschedule(node: Hashable, now: float) -> None:
        b_loop.schedule(node, b.fire(node, now))

    while (t := b_loop.step(t_end, b.deliver, fire_and_reschedule)) is not None:
        steps += 1
        assert t <= t_end
    assert b.events == a.events
    assert steps == len(b.events)
    assert b_loop.next_event_time() == a_loop.next_event_time()
    nxt = b_loop.next_event_time()
    assert nxt is None or nxt > t_end


def test_deliveries_come_first_and_ranked_ties_fire_in_rank_order() -> None:
    medium = BroadcastMedium(NetworkConfig(delay_s=(0.5, 0.5)), seed=0)
    for k in range(4):
        medium.add_node(k)
    loop = ProtocolLoop(medium, respin_s=0.0)
    for node in (3, 1, 2):  # scheduled out of order, all due at 1.0
        loop.schedule_ranked(node, 1.0, node)
    medium.broadcast(0, b"x", 0.5)  # three copies, all arriving at 1.0
    seen: list[tuple[str, Hashable]] = []
    while (
        loop.step(
            2.0,
            lambda t, node, payload: seen.append(("rx", node)),
            lambda node, t: seen.append(("fire", node)),
        )
        is not None
    ):
        pass
    assert seen == [("rx", 1), ("rx", 2), ("rx", 3), ("fire", 1), ("fire", 2), ("fire", 3)]
    assert loop.next_event_time() is None
    # unranked (another loop: a host uses one kind): the order of scheduling
    loop = ProtocolLoop(medium, respin_s=0.0)
    for node in (3, 1, 2):
        loop.schedule(node, 3.0)
    fired: list[Hashable] = []
    while loop.step(5.0, lambda t, n, p: None, lambda node, t: fired.append(node)) is not None:
        pass
    assert fired == [3, 1, 2]


def test_forgotten_nodes_and_the_time_bound() -> None:
    medium = BroadcastMedium(NetworkConfig(), seed=1)
    medium.add_node("a")
    loop = ProtocolLoop(medium, respin_s=0.0)
    loop.schedule("a", 2.0)
    assert loop.step(1.0, lambda *a: None, lambda *a: None) is None  # not due by 1.0
    assert loop.next_event_time() == 2.0
    loop.forget("a")
    assert loop.next_event_time() is None
    assert loop.step(10.0, lambda *a: None, lambda *a: None) is None


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 10_000), n=st.integers(2, 10))
def test_allocation_host_steps_are_its_run(seed: int, n: int) -> None:
    """Stepping a host event by event reaches the state run_until reaches."""
    runs = []
    for by_step in (False, True):
        medium = BroadcastMedium(NetworkConfig(loss=0.1), seed=seed)
        host = AllocationHost("gossip-rank", medium, seed=seed)
        for _ in range(n):
            host.add_drone(0.0)
        if by_step:
            while host.step() and not host.in_consensus:
                pass
        else:
            assert host.run_until(lambda h=host: h.in_consensus, 60.0)  # type: ignore[misc]
        runs.append((host.now, host.slots(), host.broadcasts, dict(host.sent_by_kind)))
    assert runs[0] == runs[1]


def test_allocation_runs_are_deterministic_per_seed() -> None:
    sc = AllocationScenario("gossip-rank", 9, loss=0.2, joins=1, leaves=1, crashes=1)
    assert run_allocation(sc, 3) == run_allocation(sc, 3)
    static = AllocationScenario("paper-static", 6)
    assert run_allocation(static, 2) == run_allocation(static, 2)

"""Drive allocation agents through the seeded broadcast medium.

:class:`AllocationHost` is the reusable part (the flight simulator drives it with
:meth:`AllocationHost.advance` once per physics step): it owns one agent per drone, the
:class:`~encircle.sim.network.BroadcastMedium`, a heap of agent deadlines, traffic
counters and an omniscient consensus tracker.  :func:`run_allocation` plays one scenario
(initial allocation, then joins / leaves / crashes / a partition at random times after
the first consensus) and returns a :class:`RunResult`; :func:`run_many` aggregates seeded
runs (optionally over processes).

Definitions used by every report:

* *consensus*: every live drone has ``fleet_size`` equal to the number of live drones and
  the slots form a bijection onto ``0..N-1`` (checked omnisciently after every event);
* *broadcasts to consensus*: every datagram broadcast (all kinds) from t = 0 until the
  first consensus, divided by the initial fleet size for ``broadcasts_per_drone``;
* a run *succeeds* when, after its last scheduled fault, consensus holds and every live
  drone is settled, within ``horizon_s``; otherwise it is a failure (never dropped).
"""

from __future__ import annotations

import math
import random
from collections import Counter
from collections.abc import Callable, Hashable, Iterable, Iterator, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from encircle.errors import ScenarioError
from encircle.protocol import PROTOCOLS, OptionError, check_options, create_agent, encode
from encircle.protocol.base import Agent
from encircle.protocol.messages import MAX_PAYLOAD, Message
from encircle.protocol.parameters import Options
from encircle.sim.loop import ProtocolLoop
from encircle.sim.network import BroadcastMedium, NetworkConfig


class AllocationHost:
    """Agents + medium, driven by the simulator's one protocol event loop
    (:class:`~encircle.sim.loop.ProtocolLoop`, one event at a time).  Nodes are ints 0,
    1, 2, ... in creation order (simulation ids, never shown to agents); deadlines at one
    instant fire in node order."""

    def __init__(
        self,
        protocol: str,
        medium: BroadcastMedium,
        *,
        seed: int = 0,
        fleet_size: int | None = None,
        agent_options: dict[str, Any] | None = None,
        serial_leaves: bool = False,
    ) -> None:
        if protocol not in PROTOCOLS:
            raise ScenarioError(f"unknown protocol {protocol!r}")
        self.protocol = protocol
        self.medium = medium
        self.fleet_size_hint = fleet_size
        try:  # the protocol's parameter table, before any agent exists
            self.agent_options = dict(check_options(protocol, agent_options or {}))
        except OptionError as exc:
            raise ScenarioError(f"{protocol} options {exc}") from None
        self._seed = seed
        self.agents: list[Agent] = []
        self.live: set[int] = set()
        # stepped one event at a time; the host reschedules each node after its event
        # (respin_s is run_until's, unused here): an agent still due after its tick is
        # ticked again at once, as agents always move their deadline on
        self._loop = ProtocolLoop(medium, respin_s=0.0)
        self._state: list[tuple[int | None, int | None]] = []
        self.now = 0.0
        self.sent_by_kind: Counter[str] = Counter()
        self.bytes_sent = 0
        self.broadcasts = 0
        # consensus tracker
        self._slot_count: Counter[int] = Counter()
        self._good = 0
        self.first_consensus: float | None = None
        self.consensus_log: list[float] = []
        self.on_consensus: Callable[[float], None] | None = None
        # The paper's dynamic protocol assumes one change at a time (§3.2): with
        # ``serial_leaves`` a LEAVE requested while another change is in progress waits
        # (the drone stays in the fleet) until every live drone agrees and is settled.
        self.serial_leaves = serial_leaves
        self._leave_queue: list[int] = []

    # ------------------------------------------------------------------ membership
    def add_drone(self, now: float) -> int:
        """Boot a new drone at ``now`` (s); returns its node id."""
        node = len(self.agents)
        rng = random.Random(f"agent:{self._seed}:{node}")
        agent = create_agent(
            self.protocol, rng=rng, fleet_size=self.fleet_size_hint, now=now, **self.agent_options
        )
        self.agents.append(agent)
        self._state.append((None, None))
        self.medium.add_node(node)
        self.live.add(node)
        self._rebuild_tracker()
        self._reschedule(node)
        return node

    def leave(self, node: int, now: float) -> None:
        """Announced departure of ``node`` at ``now``.

        With ``serial_leaves`` the departure is queued while another one is pending or
        the fleet does not agree yet, and happens as soon as it does (joins are
        serialised the same way by their hosts).
        """
        self.advance(now)
        if self.serial_leaves:
            if node not in self._leave_queue:
                self._leave_queue.append(node)
            self._release_leave()
            return
        self._do_leave(node, now)

    @property
    def pending_leaves(self) -> int:
        """Departures queued by ``serial_leaves`` and not yet announced."""
        return len(self._leave_queue)

    def _release_leave(self) -> None:
        """Announce the next queued departure if the fleet agrees and is settled."""
        n = len(self.live)
        agreed = n > 0 and self._good == n and len(self._slot_count) == n
        if self._leave_queue and agreed and self.all_settled:
            self._do_leave(self._leave_queue.pop(0), self.now)

    def _do_leave(self, node: int, now: float) -> None:
        out = self.agents[node].leave(now)
        self._send(node, out, now)
        self.medium.remove_node(node)
        self.live.discard(node)
        self._loop.forget(node)
        self._rebuild_tracker()

    def crash(self, node: int, now: float) -> None:
        """Silent crash of ``node`` at ``now``."""
        self.advance(now)
        self.medium.crash(node)
        self.live.discard(node)
        self._loop.forget(node)
        self._rebuild_tracker()

    # ------------------------------------------------------------------ consensus tracker
    def _rebuild_tracker(self) -> None:
        n = len(self.live)
        self._slot_count = Counter()
        self._good = 0
        for i in self.live:
            slot, size = self._state[i]
            if size == n and slot is not None and 0 <= slot < n:
                self._good += 1
                self._slot_count[slot] += 1
        self._check()

    def _observe(self, node: int) -> None:
        agent = self.agents[node]
        new = (agent.slot, agent.fleet_size)
        old = self._state[node]
        if new == old:
            return
        self._state[node] = new
        if node not in self.live:
            return
        n = len(self.live)
        slot, size = old
        if size == n and slot is not None and 0 <= slot < n:
            self._good -= 1
            c = self._slot_count[slot] - 1
            if c:
                self._slot_count[slot] = c
            else:
                del self._slot_count[slot]
        slot, size = new
        if size == n and slot is not None and 0 <= slot < n:
            self._good += 1
            self._slot_count[slot] += 1
        self._check()

    def _check(self) -> None:
        if self.in_consensus:
            if self.first_consensus is None:
                self.first_consensus = self.now
            if not self.consensus_log or self.consensus_log[-1] != self.now:
                self.consensus_log.append(self.now)
            if self.on_consensus is not None:
                self.on_consensus(self.now)

    @property
    def in_consensus(self) -> bool:
        """True when the live drones' slots are a bijection on 0..N-1 they all agree on
        (and no queued departure is still to come)."""
        n = len(self.live)
        return n > 0 and self._good == n and len(self._slot_count) == n and not self._leave_queue

    @property
    def all_settled(self) -> bool:
        """True when every live agent reports ``settled``."""
        return all(self.agents[i].settled for i in self.live)

    def slots(self) -> dict[int, int | None]:
        """Current slot of every live node."""
        return {i: self.agents[i].slot for i in sorted(self.live)}

    # ------------------------------------------------------------------ event loop
    def _reschedule(self, node: int) -> None:
        t = self.agents[node].next_deadline if node in self.live else None
        self._loop.schedule_ranked(node, t, node)

    def _send(self, node: int, out: Sequence[Message], now: float) -> None:
        for msg in out:
            payload = encode(msg)
            if not self.medium.broadcast(node, payload, now):
                continue  # too large: not sent (counted in stats.oversize), as on radios
            self.broadcasts += 1
            self.bytes_sent += len(payload)
            self.sent_by_kind[type(msg).__name__] += 1

    def _deliver(self, t: float, node: Hashable, payload: bytes) -> None:
        assert isinstance(node, int)
        if t > self.now:
            self.now = t
        out = self.agents[node].receive(payload, self.now)
        if out:
            self._send(node, out, self.now)
        self._reschedule(node)
        self._observe(node)

    def _fire(self, node: Hashable, t: float) -> None:
        assert isinstance(node, int)
        if t > self.now:
            self.now = t
        out = self.agents[node].tick(self.now)
        if out:
            self._send(node, out, self.now)
        self._reschedule(node)
        self._observe(node)

    def next_event_time(self) -> float | None:
        """Time (s) of the next delivery or timer, or None when idle."""
        return self._loop.next_event_time()

    def step(self) -> bool:
        """Process the single next event (delivery or timer); False when idle."""
        return self._loop.step(math.inf, self._deliver, self._fire) is not None

    def advance(self, until: float) -> None:
        """Process every event due at or before ``until`` (s); then ``now = until``."""
        step, deliver, fire = self._loop.step, self._deliver, self._fire
        while True:
            if self._leave_queue:
                self._release_leave()
            if step(until, deliver, fire) is None:
                break
        self.now = max(self.now, until)

    def run_until(self, predicate: Callable[[], bool], t_max: float) -> bool:
        """Step until ``predicate()`` holds (checked after each event) or the next event
        is later than ``t_max`` (s); returns ``predicate()``."""
        if predicate():
            return True
        step, deliver, fire = self._loop.step, self._deliver, self._fire
        while True:
            if self._leave_queue:
                self._release_leave()
            if step(t_max, deliver, fire) is None:
                return predicate()
            if predicate():
                return True


# ====================================================================== scenarios


@dataclass(frozen=True)
class AllocationScenario:
    """One allocation experiment.  Times in s; probabilities in [0, 1]."""

    protocol: str
    drones: int
    loss: float = 0.0
    dup: float = 0.0
    reorder: bool = False
    joins: int = 0
    leaves: int = 0
    crashes: int = 0
    partition_s: float = 0.0
    delay_s: tuple[float, float] = (0.001, 0.020)
    horizon_s: float = 120.0
    event_window_s: float = 10.0
    agent_options: Options = ()
    simultaneous_leaves: bool = False
    timing: str = "network"
    quantum_s: float = 0.001

    def validate(self) -> None:
        """Raise ScenarioError on an impossible scenario."""
        if self.protocol not in PROTOCOLS:
            known = ", ".join(sorted(PROTOCOLS))
            raise ScenarioError(f"unknown protocol {self.protocol!r} (known: {known})")
        if self.drones < 1:
            raise ScenarioError(f"--drones must be >= 1, got {self.drones}")
        limit = PROTOCOLS[self.protocol].max_fleet
        if self.drones + max(self.joins, 0) > limit:
            raise ScenarioError(
                f"--drones + --joins: {self.drones + self.joins} drones, but {self.protocol}'s "
                f"messages describe at most {limit} in one {MAX_PAYLOAD}-byte datagram"
            )
        try:
            check_options(self.protocol, dict(self.agent_options))
        except OptionError as exc:
            raise ScenarioError(f"options {exc}") from None
        for name in ("loss", "dup"):
            v = getattr(self, name)
            if not (math.isfinite(v) and 0.0 <= v <= 1.0):
                raise ScenarioError(f"--{name} must be in [0, 1], got {v}")
        if self.loss >= 1.0:
            raise ScenarioError("--loss must be < 1 (nothing would ever arrive)")
        for name in ("joins", "leaves", "crashes"):
            if getattr(self, name) < 0:
                raise ScenarioError(f"--{name} must be >= 0")
        if self.leaves + self.crashes >= self.drones + self.joins:
            raise ScenarioError(
                f"--leaves + --crashes ({self.leaves + self.crashes}) must be below --drones "
                f"+ --joins ({self.drones + self.joins}): at least one drone must stay"
            )
        if not (math.isfinite(self.partition_s) and self.partition_s >= 0):
            raise ScenarioError("--partition-s must be >= 0")
        if self.timing not in TIMINGS:
            raise ScenarioError(f"timing must be one of {', '.join(TIMINGS)}, got {self.timing!r}")
        if self.timing == "threaded":
            if self.joins or self.leaves or self.crashes or self.partition_s:
                raise ScenarioError(
                    "the threaded timing model covers the initial allocation only "
                    "(no joins, leaves, crashes or partition)"
                )
            if not (math.isfinite(self.quantum_s) and self.quantum_s > 0):
                raise ScenarioError(f"quantum_s must be > 0, got {self.quantum_s}")


#: Timing models of the allocation simulator: ``network`` (the seeded medium, one-way
#: delays) and ``threaded`` (the paper's multi-threaded simulation, see
#: :func:`run_threaded`).
TIMINGS = ("network", "threaded")


@dataclass
class RunResult:
    """Outcome of one run (times in s).

    ``broadcasts_to_settled``: broadcasts from t = 0 until every drone of the initial
    fleet first agreed *and* was settled (its loop finished: the paper's end of a run),
    None when that never happened before the first change.
    """

    seed: int
    initial_drones: int
    success: bool
    first_consensus_s: float | None
    broadcasts_to_consensus: int
    bytes_to_consensus: int
    broadcasts_total: int
    bytes_total: int
    by_kind_to_consensus: dict[str, int]
    by_kind_total: dict[str, int]
    end_s: float
    final_drones: int
    reason: str = ""
    movement_checks: int = 0
    movement_violations: int = 0
    events: list[tuple[float, str]] = field(default_factory=list)
    broadcasts_to_settled: int | None = None
    #: messages too large for one datagram, never sent (none: every message fits)
    oversize: int = 0


def _change_plan(scenario: AllocationScenario, rng: random.Random) -> list[str]:
    kinds = ["join"] * scenario.joins + ["leave"] * scenario.leaves + ["crash"] * scenario.crashes
    rng.shuffle(kinds)
    # Never let the fleet run empty: move a join forward when the next removal would.
    live = scenario.drones
    for i, kind in enumerate(kinds):
        if kind != "join" and live == 1:
            j = kinds.index("join", i)
            kinds[i], kinds[j] = kinds[j], kinds[i]
            kind = "join"
        live += 1 if kind == "join" else -1
    return kinds


def run_allocation(scenario: AllocationScenario, seed: int) -> RunResult:
    """Play ``scenario`` once with ``seed``; deterministic for (scenario, seed)."""
    scenario.validate()
    if scenario.timing == "threaded":
        return run_threaded(scenario, seed)
    info = PROTOCOLS[scenario.protocol]
    rng = random.Random(seed * 1_000_003 + 17)
    cfg = NetworkConfig(
        loss=scenario.loss,
        delay_s=scenario.delay_s,
        duplicate=scenario.dup,
        reorder=scenario.reorder,
        total_order=info.assumes_total_order,
    )
    medium = BroadcastMedium(cfg, seed=seed)
    n0 = scenario.drones
    host = AllocationHost(
        scenario.protocol,
        medium,
        seed=seed,
        fleet_size=n0 if info.needs_fleet_size else None,
        agent_options=dict(scenario.agent_options),
        serial_leaves=info.assumes_total_order,
    )
    if info.dynamic and not info.handles_faults:
        # The paper's dynamic protocol assumes "enough time between two events": its
        # initial fleet forms as a sequence of joins, each after the previous consensus.
        host.add_drone(0.0)
        for _ in range(n0 - 1):
            host.run_until(
                lambda: host.in_consensus and host.all_settled, host.now + scenario.horizon_s
            )
            host.add_drone(host.now + rng.uniform(0.05, 0.2))
        host.first_consensus = None
        host.consensus_log.clear()
        host._check()
    else:
        for _ in range(n0):
            host.add_drone(0.0)

    def result(success: bool, reason: str, snap: tuple[int, int, Counter[str]]) -> RunResult:
        return RunResult(
            seed=seed,
            initial_drones=n0,
            success=success,
            first_consensus_s=host.first_consensus,
            broadcasts_to_consensus=snap[0],
            bytes_to_consensus=snap[1],
            broadcasts_total=host.broadcasts,
            bytes_total=host.bytes_sent,
            by_kind_to_consensus=dict(snap[2]),
            by_kind_total=dict(host.sent_by_kind),
            end_s=host.now,
            final_drones=len(host.live),
            reason=reason,
            movement_checks=checks,
            movement_violations=violations,
            events=events,
            broadcasts_to_settled=settled_at,
            oversize=medium.stats.oversize,
        )

    checks = violations = 0
    settled_at: int | None = None
    events: list[tuple[float, str]] = []
    reached = host.run_until(lambda: host.in_consensus, scenario.horizon_s)
    snap = (host.broadcasts, host.bytes_sent, Counter(host.sent_by_kind))
    if not reached:
        return result(False, "no first consensus", snap)
    plan = _change_plan(scenario, rng)
    if not plan and scenario.partition_s <= 0:
        ok = host.run_until(
            lambda: host.in_consensus and host.all_settled, host.now + scenario.horizon_s
        )
        settled_at = host.broadcasts if ok else None
        return result(ok, "" if ok else "not settled", snap)

    sequential = not info.handles_faults
    # Faults start once the fleet has settled (joiners then see a settled fleet).
    if host.run_until(
        lambda: host.in_consensus and host.all_settled, host.now + scenario.horizon_s
    ):
        settled_at = host.broadcasts
    t0 = host.now
    if scenario.simultaneous_leaves:
        # every leave at one instant (the host serialises them for the paper's dynamic
        # protocol, as its §3.2 assumes); the other changes come before, one by one
        plan = [k for k in plan if k != "leave"] + [k for k in plan if k == "leave"]
    if sequential:
        times: list[float] = []
    else:
        times = sorted(rng.uniform(t0, t0 + scenario.event_window_s) for _ in plan)
    leave_at: float | None = None
    partition_at = t0 + rng.uniform(0.0, scenario.event_window_s)
    partition_end = partition_at + scenario.partition_s
    partition_done = scenario.partition_s <= 0
    last_end = t0
    for k, kind in enumerate(plan):
        if kind == "leave" and scenario.simultaneous_leaves and leave_at is not None:
            t = leave_at
        elif sequential:
            host.run_until(
                lambda: host.in_consensus and host.all_settled, host.now + scenario.horizon_s
            )
            t = host.now + rng.uniform(0.05, 0.5)
        else:
            t = times[k]
        if kind == "leave" and scenario.simultaneous_leaves and leave_at is None:
            leave_at = t
        if not partition_done and partition_at <= t:
            _start_partition(host, rng, partition_at, partition_end)
            partition_done = True
        host.advance(t)
        before = host.slots() if host.in_consensus else None
        subject: int
        if kind == "join":
            subject = host.add_drone(t)
        else:
            candidates = sorted(host.live - set(host._leave_queue))
            subject = rng.choice(candidates)
            if kind == "leave":
                host.leave(subject, t)
            else:
                host.crash(subject, t)
        events.append((t, kind))
        if kind == "leave" and scenario.simultaneous_leaves:
            pass  # the other leaves follow at the same instant; no movement check
        elif sequential and before is not None and scenario.loss == 0.0:
            host.run_until(lambda: host.in_consensus, host.now + scenario.horizon_s)
            if host.in_consensus:
                checks += 1
                violations += not movement_ok(before, host.slots(), kind, subject)
        last_end = max(last_end, t)
    if not partition_done:
        _start_partition(host, rng, partition_at, partition_end)
    if scenario.partition_s > 0:
        last_end = max(last_end, partition_end)
    host.advance(last_end)
    ok = host.run_until(
        lambda: host.in_consensus and host.all_settled, last_end + scenario.horizon_s
    )
    return result(ok, "" if ok else "no final consensus", snap)


def run_threaded(scenario: AllocationScenario, seed: int) -> RunResult:
    """The initial allocation under the timing of the paper's multi-threaded simulation.

    §3.1: "Each drone was assigned to an independent thread that executed the algorithm."
    Model: one thread per drone on one core, started in creation order and scheduled
    round robin; a thread that runs gets a time slice of ``quantum_s`` (default 1 ms) in
    which it reads its whole mailbox and runs every loop iteration due in the slice (the
    agent's own ``tick``), then yields.  A broadcast is appended at once to every other
    thread's mailbox (shared memory: no delay, one global order; each copy lost with
    probability ``loss``); a receiving thread only sees it when it next runs.  A thread
    with nothing to do yields at once (no time passes); when no thread has anything to do,
    time jumps to the next timer.  Consensus is checked after every slice.
    Deterministic for ``(scenario, seed)``.
    """
    from collections import deque

    info = PROTOCOLS[scenario.protocol]
    n = scenario.drones
    rng = random.Random(seed * 1_000_003 + 29)
    agents: list[Agent] = [
        create_agent(
            scenario.protocol,
            rng=random.Random(f"agent:{seed}:{k}"),
            fleet_size=n if info.needs_fleet_size else None,
            now=0.0,
            **dict(scenario.agent_options),
        )
        for k in range(n)
    ]
    inbox: list[deque[bytes]] = [deque() for _ in range(n)]
    by_kind: Counter[str] = Counter()
    sent = [0, 0]  # broadcasts, bytes

    def send(me: int, out: Sequence[Message]) -> None:
        for msg in out:
            payload = encode(msg)
            sent[0] += 1
            sent[1] += len(payload)
            by_kind[type(msg).__name__] += 1
            for j in range(n):
                if j != me and not (scenario.loss and rng.random() < scenario.loss):
                    inbox[j].append(payload)

    def agreed() -> bool:
        sizes = {a.fleet_size for a in agents}
        slots = {a.slot for a in agents}
        return sizes == {n} and slots == set(range(n))

    now = 0.0
    first: float | None = None
    snap = (0, 0, Counter[str]())
    settled_at: int | None = None
    q = scenario.quantum_s
    while now <= scenario.horizon_s:
        busy = False
        for i, agent in enumerate(agents):
            end = now + q
            worked = False
            box = inbox[i]
            while box:
                send(i, agent.receive(box.popleft(), now))
                worked = True
            while True:
                d = agent.next_deadline
                if d is None or d >= end:
                    break
                send(i, agent.tick(max(d, now)))
                worked = True
                if agent.next_deadline == d:  # pragma: no cover - an agent bug guard
                    break
            if not worked:
                continue
            busy = True
            now = end
            if first is None and agreed():
                first = now
                snap = (sent[0], sent[1], Counter(by_kind))
            if first is not None and all(a.settled for a in agents) and agreed():
                settled_at = sent[0]
                break
        if settled_at is not None:
            break
        if not busy:  # every mailbox is empty: jump to the next timer, or stop
            deadlines = [d for a in agents if (d := a.next_deadline) is not None]
            if not deadlines:
                break
            now = max(now, min(deadlines))
    return RunResult(
        seed=seed,
        initial_drones=n,
        success=settled_at is not None,
        first_consensus_s=first,
        broadcasts_to_consensus=snap[0],
        bytes_to_consensus=snap[1],
        broadcasts_total=sent[0],
        bytes_total=sent[1],
        by_kind_to_consensus=dict(snap[2]),
        by_kind_total=dict(by_kind),
        end_s=now,
        final_drones=n,
        reason="" if settled_at is not None else "not settled (threaded)",
        broadcasts_to_settled=settled_at,
    )


def _start_partition(host: AllocationHost, rng: random.Random, at: float, until: float) -> None:
    host.advance(at)
    nodes = sorted(host.live)
    rng.shuffle(nodes)
    half = max(1, len(nodes) // 2)
    host.medium.partition([nodes[:half], nodes[half:]], until=until)


def movement_ok(
    before: dict[int, int | None], after: dict[int, int | None], kind: str, subject: int
) -> bool:
    """The paper's minimal-movement rules between two consensus states.

    join: every old drone keeps its slot and the joiner takes the last slot; leave or
    crash of the drone at slot s: exactly the drones above s move, each down by one.
    """
    if kind == "join":
        n_old = len(before)
        return after.get(subject) == n_old and all(after.get(i) == s for i, s in before.items())
    gone = before.get(subject)
    if gone is None:
        return False
    for i, s in before.items():
        if i == subject:
            continue
        assert s is not None
        want = s - 1 if s > gone else s
        if after.get(i) != want:
            return False
    return True


# ====================================================================== aggregation


def _stats(values: Sequence[float]) -> dict[str, float | None]:
    if not values:
        return {"mean": None, "p50": None, "p95": None, "max": None}
    a = np.asarray(values, dtype=float)
    return {
        "mean": float(a.mean()),
        "p50": float(np.percentile(a, 50)),
        "p95": float(np.percentile(a, 95)),
        "max": float(a.max()),
    }


def summarize(scenario: AllocationScenario, results: Sequence[RunResult]) -> dict[str, Any]:
    """The ``encircle allocate --json`` document for ``results`` of ``scenario``."""
    n = scenario.drones
    reached = [r for r in results if r.first_consensus_s is not None]
    bpd = [r.broadcasts_to_consensus / n for r in reached]
    ypd = [r.bytes_to_consensus / n for r in reached]
    ttc = [float(r.first_consensus_s) for r in reached if r.first_consensus_s is not None]
    changes = [
        sum(v for k, v in r.by_kind_total.items() if k != "BeatMessage") / n for r in results
    ]
    ok = sum(r.success for r in results)
    tstats = _stats(ttc)
    return {
        "protocol": scenario.protocol,
        "drones": n,
        "runs": len(results),
        "success_rate": ok / len(results) if results else 0.0,
        "failures": len(results) - ok,
        "broadcasts_per_drone": _stats(bpd),
        "bytes_per_drone": {"mean": float(np.mean(ypd)) if ypd else None},
        "time_to_consensus_s": {"mean": tstats["mean"], "p95": tstats["p95"]},
        "non_heartbeat_broadcasts_per_drone_total": {
            "mean": float(np.mean(changes)) if changes else None
        },
        "movement_violations": sum(r.movement_violations for r in results),
        "movement_checks": sum(r.movement_checks for r in results),
        "scenario": {k: v for k, v in asdict(scenario).items() if k != "protocol"},
        "failed_seeds": [r.seed for r in results if not r.success][:20],
    }


def _run_task(args: tuple[AllocationScenario, int]) -> RunResult:
    return run_allocation(*args)


def run_many(
    scenario: AllocationScenario,
    seeds: Iterable[int],
    *,
    workers: int = 1,
    scheduler: str | None = None,
    progress: Callable[[Iterable[RunResult], int], Iterable[RunResult]] | None = None,
) -> list[RunResult]:
    """Run ``scenario`` for every seed (in order) on the sweep engine: a Dask
    ``LocalCluster`` of ``workers`` processes (or the cluster at ``scheduler``); in this
    process when ``workers`` <= 1 or there are fewer than :data:`LOCAL_BELOW` runs."""
    from encircle.sweep.engine import map_ordered

    tasks = [(scenario, s) for s in seeds]
    local = scheduler is None and (workers <= 1 or len(tasks) < LOCAL_BELOW)

    def bar(it: Iterable[Any], total: int, desc: str) -> Iterator[Any]:
        assert progress is not None
        return iter(progress(it, total))  # it yields (index, result) pairs

    return map_ordered(
        _run_task,
        tasks,
        engine="local" if local else "dask",
        scheduler=scheduler,
        workers=None if scheduler is not None else workers,
        progress=bar if progress is not None else None,
        desc=scenario.protocol,
    )


#: ``run_many`` runs in process below this many runs (a cluster costs seconds to start).
LOCAL_BELOW = 8


# ====================================================================== documents

#: Keys of an allocation scenario document (TOML), by table.
ALLOCATION_KEYS: dict[str, tuple[str, ...]] = {
    "allocation": (
        "protocol",
        "drones",
        "joins",
        "leaves",
        "crashes",
        "partition_s",
        "horizon_s",
        "event_window_s",
        "simultaneous_leaves",
        "timing",
        "quantum_s",
        "options",
    ),
    "network": ("loss", "delay_ms", "duplicate", "reorder"),
    "run": ("seed",),
}


def allocation_scenario(
    doc: Mapping[str, Any], *, origin: str = "allocation"
) -> tuple[AllocationScenario, int]:
    """An allocation :class:`AllocationScenario` and its seed from a TOML-shaped document::

        [allocation]
        protocol = "paper-static"      # required
        drones = 10                    # required
        joins = 0                      # leaves, crashes, partition_s, horizon_s, ...
        timing = "network"             # or "threaded" (quantum_s = 0.001)
        simultaneous_leaves = false
        options = { loop_s = 0.05 }    # protocol parameters
        [network]                      # as in a flight scenario
        loss = 0.0
        delay_ms = [1.0, 20.0]
        duplicate = 0.0
        reorder = false
        [run]
        seed = 0

    Raises ScenarioError naming the table and key of the first problem.
    """
    for table in doc:
        if table not in ALLOCATION_KEYS:
            known = ", ".join(ALLOCATION_KEYS)
            raise ScenarioError(f"{origin}: [{table}]: unknown table (known: {known})")
    tables: dict[str, Mapping[str, Any]] = {}
    for table, keys in ALLOCATION_KEYS.items():
        t = doc.get(table, {})
        if not isinstance(t, Mapping):
            raise ScenarioError(f"{origin}: [{table}] must be a table")
        for key in t:
            if key not in keys:
                raise ScenarioError(f"{origin}: [{table}] {key}: unknown key")
        tables[table] = t
    a, net, run = tables["allocation"], tables["network"], tables["run"]

    def num(t: Mapping[str, Any], table: str, key: str, default: float) -> float:
        v = t.get(key, default)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise ScenarioError(f"{origin}: [{table}] {key}: must be a finite number, got {v!r}")
        return float(v)

    def integer(t: Mapping[str, Any], table: str, key: str, default: int | None) -> int:
        v = t.get(key, default)
        if isinstance(v, bool) or not isinstance(v, int):
            raise ScenarioError(f"{origin}: [{table}] {key}: must be an integer, got {v!r}")
        return int(v)

    def flag(t: Mapping[str, Any], table: str, key: str) -> bool:
        v = t.get(key, False)
        if not isinstance(v, bool):
            raise ScenarioError(f"{origin}: [{table}] {key}: must be true or false, got {v!r}")
        return v

    protocol = a.get("protocol")
    if not isinstance(protocol, str):
        raise ScenarioError(f"{origin}: [allocation] protocol: is required (a name)")
    if "drones" not in a:
        raise ScenarioError(f"{origin}: [allocation] drones: is required")
    delay = net.get("delay_ms", [1.0, 20.0])
    if (
        not isinstance(delay, list)
        or len(delay) != 2
        or not all(isinstance(d, (int, float)) and not isinstance(d, bool) for d in delay)
        or not 0 <= delay[0] <= delay[1]
    ):
        raise ScenarioError(f"{origin}: [network] delay_ms: must be [low, high], 0 <= low <= high")
    options = a.get("options", {})
    if not isinstance(options, Mapping):
        raise ScenarioError(f"{origin}: [allocation] options: must be a table")
    if protocol in PROTOCOLS:  # else validate() names the unknown protocol
        try:
            agent_options = check_options(protocol, options)
        except OptionError as exc:
            raise ScenarioError(f"{origin}: [allocation] options {exc}") from None
    else:
        agent_options = ()
    timing = a.get("timing", "network")
    scenario = AllocationScenario(
        protocol=protocol,
        drones=integer(a, "allocation", "drones", None),
        loss=num(net, "network", "loss", 0.0),
        dup=num(net, "network", "duplicate", 0.0),
        reorder=flag(net, "network", "reorder"),
        joins=integer(a, "allocation", "joins", 0),
        leaves=integer(a, "allocation", "leaves", 0),
        crashes=integer(a, "allocation", "crashes", 0),
        partition_s=num(a, "allocation", "partition_s", 0.0),
        delay_s=(float(delay[0]) / 1000.0, float(delay[1]) / 1000.0),
        horizon_s=num(a, "allocation", "horizon_s", 120.0),
        event_window_s=num(a, "allocation", "event_window_s", 10.0),
        agent_options=agent_options,
        simultaneous_leaves=flag(a, "allocation", "simultaneous_leaves"),
        timing=str(timing),
        quantum_s=num(a, "allocation", "quantum_s", 0.001),
    )
    try:
        scenario.validate()
    except ScenarioError as exc:
        raise ScenarioError(f"{origin}: [allocation] {exc}") from None
    seed = integer(run, "run", "seed", 0)
    if seed < 0:
        raise ScenarioError(f"{origin}: [run] seed: must be >= 0, got {seed}")
    return scenario, seed


def allocation_document(scenario: AllocationScenario, seed: int) -> dict[str, Any]:
    """The document of ``scenario`` and ``seed`` (:func:`allocation_scenario` inverts it)."""
    alloc: dict[str, Any] = {
        "protocol": scenario.protocol,
        "drones": scenario.drones,
        "joins": scenario.joins,
        "leaves": scenario.leaves,
        "crashes": scenario.crashes,
        "partition_s": scenario.partition_s,
        "horizon_s": scenario.horizon_s,
        "event_window_s": scenario.event_window_s,
        "simultaneous_leaves": scenario.simultaneous_leaves,
        "timing": scenario.timing,
        "quantum_s": scenario.quantum_s,
    }
    if scenario.agent_options:
        alloc["options"] = dict(scenario.agent_options)
    return {
        "allocation": alloc,
        "network": {
            "loss": scenario.loss,
            "delay_ms": [scenario.delay_s[0] * 1000.0, scenario.delay_s[1] * 1000.0],
            "duplicate": scenario.dup,
            "reorder": scenario.reorder,
        },
        "run": {"seed": seed},
    }

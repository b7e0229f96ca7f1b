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

import heapq
import math
import random
from collections import Counter
from collections.abc import Callable, Iterable, Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from encircle.errors import ScenarioError
from encircle.protocol import PROTOCOLS, create_agent, encode
from encircle.protocol.base import Agent
from encircle.protocol.messages import Message
from encircle.sim.network import BroadcastMedium, NetworkConfig


class AllocationHost:
    """Agents + medium + clock-free event loop.  Nodes are ints 0, 1, 2, ... in creation
    order (simulation ids, never shown to agents)."""

    def __init__(
        self,
        protocol: str,
        medium: BroadcastMedium,
        *,
        seed: int = 0,
        fleet_size: int | None = None,
        agent_options: dict[str, Any] | None = None,
    ) -> None:
        if protocol not in PROTOCOLS:
            raise ScenarioError(f"unknown protocol {protocol!r}")
        self.protocol = protocol
        self.medium = medium
        self.fleet_size_hint = fleet_size
        self.agent_options = dict(agent_options or {})
        self._seed = seed
        self.agents: list[Agent] = []
        self.live: set[int] = set()
        self._heap: list[tuple[float, int]] = []
        self._scheduled: list[float | None] = []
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

    # ------------------------------------------------------------------ membership
    def add_drone(self, now: float) -> int:
        """Boot a new drone at ``now`` (s); returns its node id."""
        node = len(self.agents)
        rng = random.Random(f"agent:{self._seed}:{node}")
        agent = create_agent(
            self.protocol, rng=rng, fleet_size=self.fleet_size_hint, now=now, **self.agent_options
        )
        self.agents.append(agent)
        self._scheduled.append(None)
        self._state.append((None, None))
        self.medium.add_node(node)
        self.live.add(node)
        self._rebuild_tracker()
        self._reschedule(node)
        return node

    def leave(self, node: int, now: float) -> None:
        """Announced departure of ``node`` at ``now``."""
        self.advance(now)
        out = self.agents[node].leave(now)
        self._send(node, out, now)
        self.medium.remove_node(node)
        self.live.discard(node)
        self._rebuild_tracker()

    def crash(self, node: int, now: float) -> None:
        """Silent crash of ``node`` at ``now``."""
        self.advance(now)
        self.medium.crash(node)
        self.live.discard(node)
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
        """True when the live drones' slots are a bijection on 0..N-1 they all agree on."""
        n = len(self.live)
        return n > 0 and self._good == n and len(self._slot_count) == n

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
        if t is not None and t != self._scheduled[node]:
            self._scheduled[node] = t
            heapq.heappush(self._heap, (t, node))
        elif t is None:
            self._scheduled[node] = None

    def _send(self, node: int, out: Sequence[Message], now: float) -> None:
        for msg in out:
            payload = encode(msg)
            self.medium.broadcast(node, payload, now)
            self.broadcasts += 1
            self.bytes_sent += len(payload)
            self.sent_by_kind[type(msg).__name__] += 1

    def next_event_time(self) -> float | None:
        """Time (s) of the next delivery or timer, or None when idle."""
        heap = self._heap
        while heap and (heap[0][1] not in self.live or self._scheduled[heap[0][1]] != heap[0][0]):
            heapq.heappop(heap)
        ta = heap[0][0] if heap else None
        tn = self.medium.next_time
        if ta is None:
            return tn
        if tn is None:
            return ta
        return min(ta, tn)

    def step(self) -> bool:
        """Process the single next event (delivery or timer); False when idle."""
        heap = self._heap
        while heap and (heap[0][1] not in self.live or self._scheduled[heap[0][1]] != heap[0][0]):
            heapq.heappop(heap)
        ta = heap[0][0] if heap else math.inf
        tn = self.medium.next_time
        tn = math.inf if tn is None else tn
        if ta == math.inf and tn == math.inf:
            return False
        if tn <= ta:
            item = self.medium.pop_next()
            if item is None:
                return False
            t, node, payload = item
            self.now = max(self.now, t)
            assert isinstance(node, int)
            out = self.agents[node].receive(payload, self.now)
        else:
            t, node = heapq.heappop(heap)
            self._scheduled[node] = None
            self.now = max(self.now, t)
            out = self.agents[node].tick(self.now)
        self._send(node, out, self.now)
        self._reschedule(node)
        self._observe(node)
        return True

    def advance(self, until: float) -> None:
        """Process every event due at or before ``until`` (s); then ``now = until``."""
        while True:
            t = self.next_event_time()
            if t is None or t > until:
                break
            self.step()
        self.now = max(self.now, until)

    def run_until(self, predicate: Callable[[], bool], t_max: float) -> bool:
        """Step until ``predicate()`` holds (checked after each event) or the next event
        is later than ``t_max`` (s); returns ``predicate()``."""
        if predicate():
            return True
        heap = self._heap
        sched = self._scheduled
        live = self.live
        medium = self.medium
        mheap = medium._heap  # the medium's delivery heap (same package; read-only here)
        mlive = medium._live
        agents = self.agents
        send = self._send
        resched = self._reschedule
        observe = self._observe
        while True:
            while heap and (heap[0][1] not in live or sched[heap[0][1]] != heap[0][0]):
                heapq.heappop(heap)
            while mheap and not mlive[mheap[0][2]]:
                heapq.heappop(mheap)
                medium.stats.dropped += 1
            ta = heap[0][0] if heap else math.inf
            tn = mheap[0][0] if mheap else math.inf
            t = tn if tn <= ta else ta
            if t > t_max or t == math.inf:
                return predicate()
            if tn <= ta:
                item = medium.pop_next()
                assert item is not None
                _, node, payload = item
                if t > self.now:
                    self.now = t
                assert isinstance(node, int)
                agent = agents[node]
                out = agent.receive(payload, self.now)
            else:
                _, node = heapq.heappop(heap)
                sched[node] = None
                if t > self.now:
                    self.now = t
                agent = agents[node]
                out = agent.tick(self.now)
            if out:
                send(node, out, self.now)
            resched(node)
            observe(node)
            if predicate():
                return True


# ====================================================================== scenarios


@dataclass(frozen=True)
class Scenario:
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
    agent_options: tuple[tuple[str, float], ...] = ()

    def validate(self) -> None:
        """Raise ScenarioError on an impossible scenario."""
        if self.protocol not in PROTOCOLS:
            known = ", ".join(sorted(PROTOCOLS))
            raise ScenarioError(f"unknown protocol {self.protocol!r} (known: {known})")
        if self.drones < 1:
            raise ScenarioError(f"--drones must be >= 1, got {self.drones}")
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


@dataclass
class RunResult:
    """Outcome of one run (times in s)."""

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


def _change_plan(scenario: Scenario, rng: random.Random) -> list[str]:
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


def run_allocation(scenario: Scenario, seed: int) -> RunResult:
    """Play ``scenario`` once with ``seed``; deterministic for (scenario, seed)."""
    scenario.validate()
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
        )

    checks = violations = 0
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
        return result(ok, "" if ok else "not settled", snap)

    sequential = not info.handles_faults
    # Faults start once the fleet has settled (joiners then see a settled fleet).
    host.run_until(lambda: host.in_consensus and host.all_settled, host.now + scenario.horizon_s)
    t0 = host.now
    if sequential:
        times: list[float] = []
    else:
        times = sorted(rng.uniform(t0, t0 + scenario.event_window_s) for _ in plan)
    partition_at = t0 + rng.uniform(0.0, scenario.event_window_s)
    partition_end = partition_at + scenario.partition_s
    partition_done = scenario.partition_s <= 0
    last_end = t0
    for k, kind in enumerate(plan):
        if sequential:
            host.run_until(
                lambda: host.in_consensus and host.all_settled, host.now + scenario.horizon_s
            )
            t = host.now + rng.uniform(0.05, 0.5)
        else:
            t = times[k]
        if not partition_done and partition_at <= t:
            _start_partition(host, rng, partition_at, partition_end)
            partition_done = True
        host.advance(t)
        before = host.slots() if host.in_consensus else None
        subject: int
        if kind == "join":
            subject = host.add_drone(t)
        else:
            candidates = sorted(host.live)
            subject = rng.choice(candidates)
            if kind == "leave":
                host.leave(subject, t)
            else:
                host.crash(subject, t)
        events.append((t, kind))
        if sequential and before is not None and scenario.loss == 0.0:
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


def summarize(scenario: Scenario, results: Sequence[RunResult]) -> dict[str, Any]:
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


def _run_task(args: tuple[Scenario, int]) -> RunResult:
    return run_allocation(*args)


def run_many(
    scenario: Scenario,
    seeds: Iterable[int],
    *,
    workers: int = 1,
    progress: Callable[[Iterable[RunResult], int], Iterable[RunResult]] | None = None,
) -> list[RunResult]:
    """Run ``scenario`` for every seed (in order); ``workers`` > 1 uses processes."""
    tasks = [(scenario, s) for s in seeds]
    if workers <= 1 or len(tasks) <= 1:
        it: Iterable[RunResult] = map(_run_task, tasks)
        if progress is not None:
            it = progress(it, len(tasks))
        return list(it)
    from concurrent.futures import ProcessPoolExecutor

    with ProcessPoolExecutor(max_workers=workers) as pool:
        it = pool.map(_run_task, tasks, chunksize=max(1, len(tasks) // (8 * workers)))
        if progress is not None:
            it = progress(it, len(tasks))
        return list(it)

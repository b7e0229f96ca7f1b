"""A seeded discrete-event broadcast medium (modelled on trio's fake network).

Every broadcast is delivered independently to every other live node in the sender's
partition group, each copy lost with probability ``loss``, delayed by a uniform draw from
``delay_s``, duplicated with probability ``duplicate`` (the duplicate gets its own delay),
and - unless ``reorder`` - kept in FIFO order per (sender, receiver) pair.  With
``reorder`` set, FIFO order is not enforced and one copy in five gets up to four extra
maximum delays, so later broadcasts routinely overtake earlier ones.  Per-receiver draws
are vectorised with numpy; the whole medium is deterministic for a seed.

Node ids are the host's (any hashable); agents never see them.
"""

from __future__ import annotations

import heapq
import math
from collections.abc import Collection, Hashable, Sequence
from dataclasses import dataclass, field

import numpy as np

from encircle.errors import EncircleError


class NetworkError(EncircleError, ValueError):
    """A network configuration or call is invalid."""


@dataclass(frozen=True)
class NetworkConfig:
    """Link model.

    ``loss``: per-receiver drop probability in [0, 1]; ``delay_s``: (min, max) one-way
    delay in s (uniform); ``duplicate``: probability in [0, 1] that a delivered copy is
    delivered twice; ``reorder``: allow (and provoke) out-of-order delivery;
    ``total_order``: every receiver gets broadcasts in the order they were sent, whoever
    sent them (the paper's §3.2 assumption; ignored when ``reorder``).
    """

    loss: float = 0.0
    delay_s: tuple[float, float] = (0.001, 0.020)
    duplicate: float = 0.0
    reorder: bool = False
    total_order: bool = False

    def __post_init__(self) -> None:
        if not (math.isfinite(self.loss) and 0.0 <= self.loss <= 1.0):
            raise NetworkError(f"loss must be in [0, 1], got {self.loss!r}")
        if not (math.isfinite(self.duplicate) and 0.0 <= self.duplicate <= 1.0):
            raise NetworkError(f"duplicate must be in [0, 1], got {self.duplicate!r}")
        lo, hi = self.delay_s
        if not (math.isfinite(lo) and math.isfinite(hi) and 0.0 <= lo <= hi):
            raise NetworkError(f"delay_s must be 0 <= min <= max, got {self.delay_s!r}")


@dataclass(frozen=True, slots=True)
class Delivery:
    """One copy of a broadcast arriving at ``receiver`` at ``time`` (s)."""

    time: float
    receiver: Hashable
    payload: bytes


@dataclass
class NetworkStats:
    """Counters of the medium (broadcasts, copies and bytes)."""

    sent: int = 0
    bytes_sent: int = 0
    delivered: int = 0
    bytes_delivered: int = 0
    dropped: int = 0
    duplicated: int = 0
    sent_by: dict[Hashable, int] = field(default_factory=dict)
    bytes_by: dict[Hashable, int] = field(default_factory=dict)


class BroadcastMedium:
    """Seeded broadcast medium; see the module docstring for the link model."""

    def __init__(self, config: NetworkConfig | None = None, seed: int = 0) -> None:
        self.config = config if config is not None else NetworkConfig()
        self._rng = np.random.default_rng(seed)
        self._index: dict[Hashable, int] = {}
        self._nodes: list[Hashable] = []
        self._live = np.zeros(0, dtype=bool)
        self._last_rx = np.zeros(0, dtype=np.float64)
        self._group = np.zeros(0, dtype=np.int64)
        self._partition_until = -math.inf
        self._fifo = np.zeros((0, 0), dtype=np.float64)  # last delivery time per pair
        self._heap: list[tuple[float, int, int, bytes]] = []
        self._counter = 0
        self.stats = NetworkStats()

    # ------------------------------------------------------------------ membership
    def add_node(self, node: Hashable) -> None:
        """Add a node (a drone) to the medium."""
        if node in self._index:
            if self._live[self._index[node]]:
                raise NetworkError(f"node {node!r} already present")
            self._live[self._index[node]] = True
            return
        i = len(self._nodes)
        self._index[node] = i
        self._nodes.append(node)
        self._live = np.append(self._live, True)
        self._last_rx = np.append(self._last_rx, -math.inf)
        self._group = np.append(self._group, 0)
        if not self.config.reorder and len(self._nodes) > self._fifo.shape[0]:
            old = self._fifo.shape[0]
            cap = max(8, 2 * old)
            fifo = np.full((cap, cap), -math.inf)
            fifo[:old, :old] = self._fifo
            self._fifo = fifo

    def remove_node(self, node: Hashable) -> None:
        """Remove a node: it neither sends nor receives any more (in-flight copies to it
        are dropped)."""
        self._live[self._node(node)] = False

    def crash(self, node: Hashable) -> None:
        """Silently crash a node (same effect as removal, named for the scenario)."""
        self.remove_node(node)

    def is_live(self, node: Hashable) -> bool:
        """True if ``node`` was added and has not crashed or been removed."""
        i = self._index.get(node)
        return i is not None and bool(self._live[i])

    def _node(self, node: Hashable) -> int:
        try:
            return self._index[node]
        except KeyError:
            raise NetworkError(f"unknown node {node!r}") from None

    def partition(self, groups: Sequence[Collection[Hashable]], until: float) -> None:
        """Split the medium until time ``until`` (s): a copy is delivered only when sender
        and receiver are in the same group at send time.  Nodes in no group form one
        more group together."""
        group = np.full(len(self._nodes), len(groups), dtype=np.int64)
        for g, members in enumerate(groups):
            for node in members:
                group[self._node(node)] = g
        self._group = group
        self._partition_until = float(until)

    # ------------------------------------------------------------------ traffic
    def broadcast(self, sender: Hashable, payload: bytes, now: float) -> None:
        """Send ``payload`` from ``sender`` at time ``now`` (s) to every other node."""
        s = self._node(sender)
        if not self._live[s]:
            return
        payload = bytes(payload)
        self.stats.sent += 1
        self.stats.bytes_sent += len(payload)
        self.stats.sent_by[sender] = self.stats.sent_by.get(sender, 0) + 1
        self.stats.bytes_by[sender] = self.stats.bytes_by.get(sender, 0) + len(payload)
        mask = self._live.copy()
        mask[s] = False
        if now < self._partition_until:
            mask &= self._group == self._group[s]
        receivers = np.flatnonzero(mask)
        n = receivers.size
        if n == 0:
            return
        cfg = self.config
        rng = self._rng
        if cfg.loss > 0.0:
            keep = rng.random(n) >= cfg.loss
            self.stats.dropped += int(n - keep.sum())
            receivers = receivers[keep]
            n = receivers.size
            if n == 0:
                return
        if cfg.duplicate > 0.0:
            dup = receivers[rng.random(n) < cfg.duplicate]
            self.stats.duplicated += int(dup.size)
            receivers = np.concatenate([receivers, dup])
            n = receivers.size
        lo, hi = cfg.delay_s
        delays = rng.uniform(lo, hi, n) if hi > lo else np.full(n, lo)
        if cfg.reorder:
            late = rng.random(n) < 0.2
            delays = delays + late * rng.uniform(0.0, 4.0 * max(hi, 1e-3), n)
        times = now + delays
        if not cfg.reorder:
            # FIFO per pair: never deliver before the previous copy from this sender.
            row = self._fifo[s]
            times = np.maximum(times, row[receivers])
            np.maximum.at(row, receivers, times)
            if cfg.total_order:
                times = np.maximum(times, self._last_rx[receivers])
                np.maximum.at(self._last_rx, receivers, times)
        heap = self._heap
        c = self._counter
        for t, r in zip(times.tolist(), receivers.tolist(), strict=True):
            heapq.heappush(heap, (t, c, r, payload))
            c += 1
        self._counter = c

    @property
    def next_time(self) -> float | None:
        """Time (s) of the next pending delivery, or None."""
        heap = self._heap
        while heap and not self._live[heap[0][2]]:
            heapq.heappop(heap)
            self.stats.dropped += 1
        return heap[0][0] if heap else None

    def pop_due(self, now: float) -> list[Delivery]:
        """Remove and return the deliveries due at or before ``now`` (s), in time order."""
        out: list[Delivery] = []
        heap = self._heap
        live = self._live
        nodes = self._nodes
        while heap and heap[0][0] <= now:
            t, _, r, payload = heapq.heappop(heap)
            if not live[r]:
                self.stats.dropped += 1
                continue
            self.stats.delivered += 1
            self.stats.bytes_delivered += len(payload)
            out.append(Delivery(t, nodes[r], payload))
        return out

    def pop_next(self) -> tuple[float, Hashable, bytes] | None:
        """Remove and return the single next delivery ``(time, receiver, payload)`` (a fast
        path for hosts that step one event at a time), or None."""
        heap = self._heap
        live = self._live
        while heap:
            t, _, r, payload = heapq.heappop(heap)
            if not live[r]:
                self.stats.dropped += 1
                continue
            self.stats.delivered += 1
            self.stats.bytes_delivered += len(payload)
            return t, self._nodes[r], payload
        return None

    @property
    def pending(self) -> int:
        """Number of copies in flight (including ones to nodes that have since crashed)."""
        return len(self._heap)

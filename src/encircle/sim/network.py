"""A seeded discrete-event broadcast medium (modelled on trio's fake network).

Every broadcast is delivered independently to every other live node in the sender's
partition group, each copy lost with probability ``loss``, delayed by a uniform draw from
``delay_s``, duplicated with probability ``duplicate`` (the duplicate gets its own delay),
and - unless ``reorder`` - kept in FIFO order per (sender, receiver) pair.  With
``reorder`` set, FIFO order is not enforced and one copy in five gets up to four extra
maximum delays, so later broadcasts routinely overtake earlier ones.  Per-receiver draws
are vectorised with numpy; the whole medium is deterministic for a seed.  A datagram
larger than :data:`encircle.protocol.messages.MAX_PAYLOAD` is not sent at all (counted in
``stats.oversize``), as the runtime's transport refuses to seal it.

Node ids are the host's (any hashable); agents never see them.
"""

from __future__ import annotations

import heapq
import itertools
import math
from collections import deque
from collections.abc import Collection, Hashable, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from encircle.errors import EncircleError
from encircle.protocol._order import stable_argsort_float, stable_argsort_int
from encircle.protocol.messages import MAX_PAYLOAD
from encircle.sim.neighbours import moved_apart

if TYPE_CHECKING:
    from encircle.sim.kernels import NearOut

FloatArray = NDArray[np.float64]


class NetworkError(EncircleError, ValueError):
    """A network configuration or call is invalid."""


@dataclass(frozen=True)
class NetworkConfig:
    """Link model.

    ``loss``: per-receiver drop probability in [0, 1]; ``delay_s``: (min, max) one-way
    delay in s (uniform); ``duplicate``: probability in [0, 1] that a delivered copy is
    delivered twice; ``reorder``: allow (and provoke) out-of-order delivery;
    ``total_order``: every receiver gets broadcasts in the order they were sent, whoever
    sent them (the paper's §3.2 assumption; ignored when ``reorder``); ``range_m``: radio
    range (m): no copy reaches a receiver farther than this from the sender at send time
    (None: unlimited; nodes without a position, e.g. the operator, are always in range).
    """

    loss: float = 0.0
    delay_s: tuple[float, float] = (0.001, 0.020)
    duplicate: float = 0.0
    reorder: bool = False
    total_order: bool = False
    range_m: float | None = None

    def __post_init__(self) -> None:
        if not (math.isfinite(self.loss) and 0.0 <= self.loss <= 1.0):
            raise NetworkError(f"loss must be in [0, 1], got {self.loss!r}")
        if not (math.isfinite(self.duplicate) and 0.0 <= self.duplicate <= 1.0):
            raise NetworkError(f"duplicate must be in [0, 1], got {self.duplicate!r}")
        lo, hi = self.delay_s
        if not (math.isfinite(lo) and math.isfinite(hi) and 0.0 <= lo <= hi):
            raise NetworkError(f"delay_s must be 0 <= min <= max, got {self.delay_s!r}")
        if self.range_m is not None and not (math.isfinite(self.range_m) and self.range_m > 0):
            raise NetworkError(f"range_m must be finite and > 0, got {self.range_m!r}")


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
    #: datagrams refused for their size (over :data:`MAX_PAYLOAD` bytes), never sent: the
    #: runtime's transport refuses them too (its agent logs a ``send_error``)
    oversize: int = 0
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
        self._pos: FloatArray = np.full((0, 3), np.nan)  # (rows, 3) m, for range_m
        self.stats = NetworkStats()
        #: draw a round with the compiled loops where they apply (False: numpy only;
        #: both give the same copies and draws, see tests)
        self._compiled = True
        from encircle.sim import kernels

        kernels.warm()  # loaded here, not at the first round of a flight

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

    # ------------------------------------------------------------------ positions
    def index_of(self, nodes: Sequence[Hashable]) -> NDArray[np.int64]:
        """The medium's row index of each node (for :meth:`set_positions`)."""
        return np.array([self._node(n) for n in nodes], dtype=np.int64).reshape(len(nodes))

    def set_positions(self, rows: NDArray[np.int64], positions: FloatArray) -> None:
        """Positions (K, 3) m of the nodes at medium rows ``rows`` (K,), used by
        ``range_m``; a node never given a position (NaN) is always in range."""
        self._grow_positions()
        self._pos[rows] = positions

    def _grow_positions(self) -> None:
        size = len(self._nodes)
        if self._pos.shape[0] < size:
            pos = np.full((max(8, 2 * size), 3), np.nan)
            pos[: self._pos.shape[0]] = self._pos
            self._pos = pos

    # ------------------------------------------------------------------ traffic
    def _count_sent(self, sender: Hashable, payload: bytes) -> None:
        st = self.stats
        st.sent += 1
        st.bytes_sent += len(payload)
        st.sent_by[sender] = st.sent_by.get(sender, 0) + 1
        st.bytes_by[sender] = st.bytes_by.get(sender, 0) + len(payload)

    def _draw(
        self, sender: Hashable, payload: bytes, now: float
    ) -> tuple[NDArray[np.int64], FloatArray] | None:
        """The copies of one broadcast: receiver rows and arrival times (s), in the order
        of the seeded draws (loss, then duplication, then delay, then the reorder draws:
        one vector each, over the receivers in row order; :meth:`_draw_many` of one
        datagram).  None: not sent at all."""
        s = self._node(sender)
        if not self._live[s]:
            return None
        self._count_sent(sender, payload)
        drawn = self._draw_many(np.array([s], dtype=np.int64), now)
        if drawn is None:
            return np.zeros(0, dtype=np.int64), np.zeros(0)
        _, receivers, times = drawn
        if self.config.total_order and not self.config.reorder:
            times = np.maximum(times, self._last_rx[receivers])
            np.maximum.at(self._last_rx, receivers, times)
        return receivers, times

    def broadcast(self, sender: Hashable, payload: bytes, now: float, tag: int = -1) -> bool:
        """Send ``payload`` from ``sender`` at time ``now`` (s) to every other node;
        ``tag`` is handed back with every copy by :class:`BatchedMedium` (e.g. an index of
        the decoded message) and ignored here.  False: refused, larger than
        :data:`MAX_PAYLOAD` (counted in ``stats.oversize``), not sent at all."""
        payload = bytes(payload)
        if len(payload) > MAX_PAYLOAD:
            self.stats.oversize += 1
            return False
        drawn = self._draw(sender, payload, now)
        if drawn is None or drawn[0].size == 0:
            return True
        receivers, times = drawn
        msg = np.zeros(receivers.size, dtype=np.int64)
        self._enqueue_many([(sender, payload, tag)], [payload], msg, receivers, times, now)
        return True

    def broadcast_many(self, sends: Sequence[tuple[Hashable, bytes, int]], now: float) -> None:
        """Send several datagrams ``(sender, payload, tag)`` at ``now`` (s) at once.

        The same link model as :meth:`broadcast`, with the draws made once for every
        copy of every datagram (loss, then duplication, then delay, then the reorder
        draws, each one vector over the copies: datagrams in ``sends`` order, receivers in
        row order within each), so the stream is consumed in another order than by one
        :meth:`broadcast` per datagram.  A sender's later datagrams in ``sends`` still
        reach each receiver after its earlier ones (FIFO; they are drawn in a second
        round); ``tag`` as in :meth:`broadcast`.
        """
        if not sends:
            return
        if any(len(x[1]) > MAX_PAYLOAD for x in sends):
            fit = [x for x in sends if len(x[1]) <= MAX_PAYLOAD]
            self.stats.oversize += len(sends) - len(fit)
            sends = fit
        if self.config.total_order:  # the order of every receiver's arrivals matters
            for sender, payload, tag in sends:
                self.broadcast(sender, payload, now, tag)
            return
        seen: set[Hashable] = set()
        first: list[tuple[Hashable, bytes, int]] = []
        later: list[tuple[Hashable, bytes, int]] = []
        for item in sends:
            (later if item[0] in seen else first).append(item)
            seen.add(item[0])
        rows = np.array([self._node(x[0]) for x in first], dtype=np.int64)
        ok = self._live[rows]
        if not ok.all():
            first = [x for x, keep in zip(first, ok.tolist(), strict=True) if keep]
            rows = rows[ok]
        if first:
            payloads = [bytes(x[1]) for x in first]
            for (sender, _, _), payload in zip(first, payloads, strict=True):
                self._count_sent(sender, payload)
            drawn = self._draw_many(rows, now)
            if drawn is not None:
                self._enqueue_many(first, payloads, drawn[0], drawn[1], drawn[2], now)
        if later:
            self.broadcast_many(later, now)

    def _draw_many(
        self, rows: NDArray[np.int64], now: float
    ) -> tuple[NDArray[np.int64], NDArray[np.int64], FloatArray] | None:
        """The copies of one datagram from each sender row in ``rows`` (M,): (datagram
        index (K,), receiver row (K,), arrival time (K,) s), sorted by datagram; None:
        no copy."""
        cfg = self.config
        if self._compiled and not (
            now < self._partition_until or cfg.range_m is not None or cfg.duplicate > 0.0
        ):
            return self._draw_round(rows, now)
        m = rows.size
        mask = np.broadcast_to(self._live, (m, self._live.size)).copy()
        mask[np.arange(m), rows] = False
        if now < self._partition_until:
            mask &= self._group[None, :] == self._group[rows][:, None]
        if cfg.range_m is not None:
            self._grow_positions()
            pos = self._pos[: self._live.size]
            d = pos[None, :, :] - self._pos[rows][:, None, :]
            d2 = np.einsum("mij,mij->mi", d, d)
            mask &= ~(d2 > cfg.range_m * cfg.range_m)  # NaN: in range
        msg, recv = np.nonzero(mask)
        n = recv.size
        if n == 0:
            return None
        rng = self._rng
        if cfg.loss > 0.0:
            keep = rng.random(n) >= cfg.loss
            self.stats.dropped += int(n - keep.sum())
            msg, recv = msg[keep], recv[keep]
            n = recv.size
            if n == 0:
                return None
        if cfg.duplicate > 0.0:
            dup = rng.random(n) < cfg.duplicate
            self.stats.duplicated += int(dup.sum())
            msg, recv = np.concatenate([msg, msg[dup]]), np.concatenate([recv, recv[dup]])
            order = stable_argsort_int(msg)
            msg, recv = msg[order], recv[order]
            n = recv.size
        times = self._arrivals(n, now)
        if not cfg.reorder:  # FIFO per pair (one datagram per sender in a round)
            lin = rows[msg] * self._fifo.shape[1] + recv
            fifo = self._fifo.reshape(-1)
            times = np.maximum(times, fifo[lin])
            if cfg.duplicate > 0.0:  # a pair may repeat: the later copy wins
                np.maximum.at(fifo, lin, times)
            else:  # one copy per pair: times >= fifo[lin] already
                fifo[lin] = times
        return msg.astype(np.int64), recv.astype(np.int64), times

    def _draw_round(
        self, rows: NDArray[np.int64], now: float
    ) -> tuple[NDArray[np.int64], NDArray[np.int64], FloatArray] | None:
        """:meth:`_draw_many` without a partition, a radio range or duplication, its
        per-copy steps compiled (:mod:`encircle.sim.kernels`): the same copies, the same
        draws in the same order, the same arrival times."""
        from encircle.sim.kernels import fifo_times, round_copies

        cfg = self.config
        rng = self._rng
        msg, recv, n = round_copies(self._live, rows, cfg.loss, rng)
        if n == 0:
            return None
        self.stats.dropped += n - int(msg.size)
        n = int(msg.size)
        if n == 0:
            return None
        times = self._arrivals(n, now)
        if not cfg.reorder:  # FIFO per pair (one datagram per sender in a round)
            fifo_times(self._fifo, rows, msg, recv, times)
        return msg, recv, times

    def _arrivals(self, n: int, now: float) -> FloatArray:
        """Arrival times (n,) s of n copies sent at ``now``: the delay draws, then the
        reorder draws (a fifth of the copies held back up to four maximum delays)."""
        cfg, rng = self.config, self._rng
        lo, hi = cfg.delay_s
        delays = rng.uniform(lo, hi, n) if hi > lo else np.full(n, lo)
        if cfg.reorder:
            late = rng.random(n) < 0.2
            delays = delays + late * rng.uniform(0.0, 4.0 * max(hi, 1e-3), n)
        return now + delays

    def _enqueue_many(
        self,
        sends: list[tuple[Hashable, bytes, int]],
        payloads: list[bytes],
        msg: NDArray[np.int64],
        recv: NDArray[np.int64],
        times: FloatArray,
        now: float,
    ) -> None:
        heap = self._heap
        c = self._counter
        for t, k, r in zip(times.tolist(), msg.tolist(), recv.tolist(), strict=True):
            heapq.heappush(heap, (t, c, r, payloads[k]))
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


# ---------------------------------------------------------------------------- batched


@dataclass(frozen=True, slots=True)
class Window:
    """Copies due up to some time, in delivery order (views of the medium's arrays).

    ``times`` (K,) s, ``receivers`` (K,) medium rows, ``tags`` (K,) the int each
    broadcast was tagged with (-1: none), ``batches`` (K,) the broadcast of each copy,
    ``live`` (K,) bool: the receiver is live (a copy to a dead node is dropped);
    :meth:`payload` the bytes of copy ``k``.
    """

    times: FloatArray
    receivers: NDArray[np.int64]
    tags: NDArray[np.int64]
    batches: NDArray[np.int64]
    live: NDArray[np.bool_]
    payloads: dict[int, bytes]

    def payload(self, k: int) -> bytes:
        """The datagram of copy ``k``."""
        return self.payloads[int(self.batches[k])]

    def __len__(self) -> int:
        return int(self.times.size)


class BatchedMedium(BroadcastMedium):
    """The same link model, draw for draw, with copies kept in numpy arrays.

    :meth:`broadcast` makes the same seeded draws as :class:`BroadcastMedium` and the
    copies come out in the same order (time, then send order), but they are stored one
    array per broadcast in buckets of ``bucket_s`` and merged into a sorted *front* only
    when the drain reaches them, so a host can take every copy due before its next
    deadline at once (:meth:`peek` / :meth:`consume`) and handle them vectorised.
    The per-copy API (:attr:`next_time`, :meth:`pop_due`, :meth:`pop_next`) still works.
    """

    def __init__(
        self, config: NetworkConfig | None = None, seed: int = 0, *, bucket_s: float = 0.001
    ) -> None:
        super().__init__(config, seed)
        if not (math.isfinite(bucket_s) and bucket_s > 0):
            raise NetworkError(f"bucket_s must be finite and > 0, got {bucket_s!r}")
        self._q = float(bucket_s)
        self._buckets: dict[int, list[tuple[FloatArray, NDArray[np.int64]]]] = {}
        self._bucket_keys: list[int] = []  # heap of the keys of _buckets
        self._front_key = -(1 << 62)  # every bucket <= this key is merged into the front
        self._ft: FloatArray = np.zeros(0)  # front: times, sorted with the counters
        self._fi = np.zeros((0, 5), dtype=np.int64)  # front: counter, receiver, tag, batch, bytes
        self._cursor = 0
        self._sorted = True  # the front from the cursor on is in delivery order
        self._pending = 0
        self._batch = 0
        self._payloads: dict[int, bytes] = {}
        self._sent_at: deque[tuple[float, int]] = deque()  # (send time, batch), in order
        self._horizon = 5.0 * max(self.config.delay_s[1], 1e-3) + 1.0  # s, > any delay
        #: bumps whenever copies are merged into the front (a peeked Window is then stale)
        self.version = 0

    @property
    def pending(self) -> int:
        return self._pending

    def _enqueue_many(
        self,
        sends: list[tuple[Hashable, bytes, int]],
        payloads: list[bytes],
        msg: NDArray[np.int64],
        recv: NDArray[np.int64],
        times: FloatArray,
        now: float,
    ) -> None:
        m = len(sends)
        bids = np.arange(self._batch, self._batch + m, dtype=np.int64)
        self._batch += m
        sent_at = self._sent_at
        for bid, payload in zip(bids.tolist(), payloads, strict=True):
            self._payloads[bid] = payload
            sent_at.append((now, bid))
        while sent_at[0][0] < now - self._horizon:
            self._payloads.pop(sent_at.popleft()[1], None)
        sizes = np.array([len(x) for x in payloads], dtype=np.int64)
        tags = np.array([x[2] for x in sends], dtype=np.int64)
        n = recv.size
        cols = np.empty((n, 5), dtype=np.int64)
        cols[:, 0] = np.arange(self._counter, self._counter + n, dtype=np.int64)
        cols[:, 1] = recv
        cols[:, 2] = tags[msg]
        cols[:, 3] = bids[msg]
        cols[:, 4] = sizes[msg]
        self._counter += n
        self._pending += n
        self._file(times, cols)

    def _file(self, times: FloatArray, cols: NDArray[np.int64]) -> None:
        """Put copies (times (K,), columns (K, 5)) into the front or their buckets."""
        keys = np.floor(times / self._q).astype(np.int64)
        early = keys <= self._front_key
        if early.any():
            self._merge_front(times[early], cols[early])
            late = ~early
            if not late.any():
                return
            times, cols, keys = times[late], cols[late], keys[late]
        if bool(np.any(keys != keys[0])):
            order = stable_argsort_int(keys)
            keys, times, cols = keys[order], times[order], cols[order]
            cuts = np.flatnonzero(np.diff(keys)) + 1
            bounds = [0, *cuts.tolist(), keys.size]
        else:  # they all go to one bucket (a poll's round: delays below a step)
            bounds = [0, keys.size]
        for a, b in itertools.pairwise(bounds):
            key = int(keys[a])
            lst = self._buckets.get(key)
            chunk = (times[a:b], cols[a:b])
            if lst is None:
                self._buckets[key] = [chunk]
                heapq.heappush(self._bucket_keys, key)
            else:
                lst.append(chunk)

    def _merge_front(self, t: FloatArray, cols: NDArray[np.int64]) -> None:
        i = self._cursor
        self._ft = np.concatenate([self._ft[i:], t])
        self._fi = np.concatenate([self._fi[i:], cols])
        self._cursor = 0
        self._sorted = False
        self.version += 1

    def _sort_front(self) -> None:
        """Put the rest of the front in delivery order (sorted lazily: a poll that takes
        the whole front bucket at once needs no order)."""
        if self._sorted:
            return
        i = self._cursor
        if self._ft.size - i < 2:  # nothing (left) to order
            self._sorted = True
            return
        # the rest of the front is in counter order within equal times (copies filed in
        # counter order, or a sorted rest followed by later copies): a stable sort by
        # time is the (time, counter) order
        order = stable_argsort_float(self._ft[i:])
        self._ft, self._fi = self._ft[i:][order], self._fi[i:][order]
        self._cursor = 0
        self._sorted = True

    def _load_next(self) -> bool:
        """Front exhausted: merge the next non-empty bucket; False when none is left."""
        keys = self._bucket_keys
        if not keys:
            return False
        key = heapq.heappop(keys)
        chunks = self._buckets.pop(key)
        self._front_key = key
        if len(chunks) == 1:
            t, cols = chunks[0]
        else:
            t = np.concatenate([c[0] for c in chunks])
            cols = np.concatenate([c[1] for c in chunks])
        self._ft, self._fi = t, cols  # in counter order: sorted when needed
        self._cursor = 0
        self._sorted = t.size < 2
        self.version += 1
        return True

    def _head(self) -> int | None:
        """Index of the next copy (dropping copies to dead nodes), None when empty."""
        live = self._live
        while True:
            self._sort_front()
            i = self._cursor
            fi = self._fi
            n = fi.shape[0]
            while i < n and not live[fi[i, 1]]:
                i += 1
                self.stats.dropped += 1
                self._pending -= 1
            self._cursor = i
            if i < n:
                return i
            if not self._load_next():
                return None

    @property
    def next_time(self) -> float | None:
        i = self._head()
        return None if i is None else float(self._ft[i])

    def peek(self, until: float, *, ordered: bool = True) -> Window:
        """The next pending copies due at or before ``until`` (s), in delivery order.

        At most the rest of the front bucket (``bucket_s`` wide) is returned; an empty
        window means nothing is due by ``until``.  ``ordered=False``: when all the rest
        of the front bucket is due, it is returned as it is, not necessarily in delivery
        order (copies to dead nodes included: ``live`` False) - for a host that takes it
        whole and orders what it must itself.
        """
        if not ordered:
            if self._cursor >= self._fi.shape[0]:
                self._load_next()
            c = self._cursor
            if c < self._fi.shape[0]:
                due = self._ft[c:]
                if float(due.max()) <= until:
                    rest = self._fi[c:]
                    rows = rest[:, 1]
                    return Window(
                        due, rows, rest[:, 2], rest[:, 3], self._live[rows], self._payloads
                    )
                if float(due.min()) > until:  # none due yet: no need to order them now
                    return self._empty_window()
        i = self._head()
        if i is None:
            return self._empty_window()
        j = int(np.searchsorted(self._ft, until, side="right"))
        j = max(i, j)
        fi = self._fi[i:j]
        r = fi[:, 1]
        return Window(self._ft[i:j], r, fi[:, 2], fi[:, 3], self._live[r], self._payloads)

    def _empty_window(self) -> Window:
        z = np.zeros(0, dtype=np.int64)
        return Window(np.zeros(0), z, z, z, np.zeros(0, dtype=bool), self._payloads)

    def consume(self, count: int) -> None:
        """Remove the first ``count`` copies of the last :meth:`peek` (delivered or, to
        dead nodes, dropped)."""
        i = self._cursor
        j = i + int(count)
        if j > self._fi.shape[0]:
            raise NetworkError("consume past the end of the front")
        fi = self._fi[i:j]
        live = self._live[fi[:, 1]]
        ok = int(np.count_nonzero(live))
        st = self.stats
        st.delivered += ok
        st.dropped += int(count) - ok
        st.bytes_delivered += int(fi[:, 4].sum() if ok == count else fi[live, 4].sum())
        self._cursor = j
        self._pending -= int(count)

    def pop_next(self) -> tuple[float, Hashable, bytes] | None:
        i = self._head()
        if i is None:
            return None
        t, r, b = float(self._ft[i]), int(self._fi[i, 1]), int(self._fi[i, 3])
        payload = self._payloads[b]
        self._cursor = i + 1
        self._pending -= 1
        self.stats.delivered += 1
        self.stats.bytes_delivered += len(payload)
        return t, self._nodes[r], payload

    def pop_due(self, now: float) -> list[Delivery]:
        out: list[Delivery] = []
        while True:
            t = self.next_time
            if t is None or t > now:
                return out
            item = self.pop_next()
            assert item is not None
            out.append(Delivery(item[0], item[1], item[2]))


# ---------------------------------------------------------------------------- state


@dataclass
class StateStats:
    """Counters of the state channel (copies to near pairs only)."""

    sent: int = 0
    delivered: int = 0
    dropped: int = 0
    duplicated: int = 0


@dataclass(frozen=True, slots=True)
class HeardState:
    """What receivers know of their neighbours (rows aligned, one per directed pair).

    ``receiver``, ``sender`` (P,) host ids; ``position_ned``, ``velocity_ned`` (P, 3) m
    and m/s, as the sender measured them when it sent; ``slot``, ``fleet_size`` (P,) -1
    when none; ``heard_s`` (P,) arrival time (s).
    """

    receiver: NDArray[np.int64]
    sender: NDArray[np.int64]
    position_ned: FloatArray
    velocity_ned: FloatArray
    slot: NDArray[np.int64]
    fleet_size: NDArray[np.int64]
    heard_s: FloatArray


#: State copies in flight, one chunk per send: arrival times (K,) s, table rows (K,), the
#: pair keys of the list they were sent on (M,) (a row's key: ``keys[row]``; the list's
#: own array, never written), the table's generation when they were sent, the send's
#: state (N, 8)
#: (position, velocity, slot, fleet size of every drone, once), each copy's sender row in
#: it (K,), the ids of the drones that sent (each once)
_StateChunk = tuple[
    FloatArray,
    NDArray[np.intp],
    NDArray[np.int64],
    int,
    FloatArray,
    NDArray[np.intp],
    NDArray[np.int64],
]

#: Columns of a state value row: position (3) m, velocity (3) m/s, slot, fleet size (-1:
#: none; small integers, exact in float64)
_VALUE_COLS = 8

#: A send's selection from the Verlet list: pair rows, sender rows, receiver rows (P,),
#: and the senders' ids (each once: their pairs are distinct)
_Selection = tuple[NDArray[np.intp], NDArray[np.intp], NDArray[np.intp], NDArray[np.int64]]


def _reusable(have: int, want: int) -> bool:
    """Whether a buffer of ``have`` rows serves ``want``: room enough, not wastefully
    more (at most twice, plus slack for small fleets)."""
    return want <= have <= 2 * want + 1024


def _room(want: int) -> int:
    """The rows of a new buffer for ``want``: an eighth to spare, so that a slowly
    growing list is not reallocated at every search."""
    return want + want // 8 + 1024


def _repeats(values: NDArray[np.int64] | NDArray[np.intp]) -> bool:
    """Whether some value of the (K,) integers occurs twice (a sort: any range of ids)."""
    if values.size < 2:
        return False
    v = np.sort(values)
    return bool(np.any(v[1:] == v[:-1]))


class StateChannel:
    """State datagrams (position, velocity, slot, fleet size) on the seeded link model,
    vectorised over the near pairs.

    Every state a drone sends reaches each other drone within ``reach_m`` of it at send
    time (true positions; and within ``range_m`` when the config has a radio range),
    each copy lost, duplicated and delayed as on :class:`BroadcastMedium` (same config,
    its own random stream: ``seed`` mixed with 1), and the receivers keep the latest copy
    they received from each sender (arrival order, as a UDP socket gives them; a
    duplicate only refreshes the arrival time).  Copies to drones farther than
    ``reach_m`` are not simulated: they cannot matter to avoidance, whose search radius
    the host keeps ``reach_m`` above, plus a margin for the closing speed.

    Near pairs come from a Verlet list: every directed pair within ``reach_m + skin_m``,
    searched again when the fleet changes or a drone has moved more than ``skin_m / 2``
    relative to the fleet's mean displacement since the last search
    (:func:`encircle.sim.neighbours.moved_apart`), so no pair within ``reach_m`` is
    missed.  The table has one row
    per listed pair; what a receiver heard from a sender whose pair drops out of the list
    (or who left the fleet silently) stays as a *ghost* entry until it is stale, as it
    stays in a drone's neighbour table.  Copies wait in per-send chunks until a
    :meth:`receive` at or after their arrival.
    """

    def __init__(
        self, config: NetworkConfig, seed: int, *, reach_m: float, skin_m: float = 4.0
    ) -> None:
        if not (math.isfinite(reach_m) and reach_m > 0):
            raise NetworkError(f"reach_m must be finite and > 0, got {reach_m!r}")
        if not (math.isfinite(skin_m) and skin_m > 0):
            raise NetworkError(f"skin_m must be finite and > 0, got {skin_m!r}")
        from encircle.sim import kernels

        kernels.warm()  # the compiled loops this channel runs (see encircle.sim.kernels)
        self.config = config
        rng_m = config.range_m
        self.reach_m = float(reach_m if rng_m is None else min(reach_m, rng_m))
        self.skin_m = float(skin_m)
        self._rng = np.random.default_rng([seed, 1])
        self.stats = StateStats()
        z = np.zeros
        # the Verlet list: directed pairs sorted by (sender row, receiver row), so by key
        self._ids: NDArray[np.int64] = z(0, dtype=np.int64)
        self._at: FloatArray = z((0, 3))
        self._gen = 0
        self._r: NDArray[np.intp] = z(0, dtype=np.intp)  # receiver row
        self._start: NDArray[np.intp] = z(1, dtype=np.intp)  # sender row -> first pair
        self._key: NDArray[np.int64] = z(0, dtype=np.int64)  # sender id << 32 | receiver id
        # the table, one row per listed pair
        self._tv: FloatArray = z((0, _VALUE_COLS))  # position, velocity, slot, fleet size
        self._th: FloatArray = z(0)  # arrival time (s), -inf: nothing heard
        # ghosts: entries of pairs no longer listed, kept until stale
        self._gk: NDArray[np.int64] = z(0, dtype=np.int64)
        self._gr: NDArray[np.intp] = z(0, dtype=np.intp)  # receiver row in _ids
        self._gv: FloatArray = z((0, _VALUE_COLS))
        self._gh: FloatArray = z(0)
        self._pending: deque[_StateChunk] = deque()
        # the buffers of the table before the current one, reused by the next list; and
        # the workspace of near(): a large fleet's fresh arrays cost a page fault per 4 kB
        self._table_buffers: tuple[FloatArray, FloatArray] | None = None  # _tv's, _th's
        self._spare: tuple[FloatArray, FloatArray] | None = None
        self._near_work: NearOut | None = None
        # (list generation, sending mask bytes -> (pair rows, sender rows, receiver rows,
        # sender ids))
        self._sel_cache: tuple[int, dict[bytes, _Selection]] = (-1, {})
        #: moves whenever table rows are renumbered or entries forgotten (a new Verlet
        #: list, :meth:`forget`, ghosts purged): row numbers from before are void
        self.revision = 0
        #: the listed rows the last :meth:`receive` wrote (no repeats)
        self.written: NDArray[np.intp] = z(0, dtype=np.intp)

    # ------------------------------------------------------------------ pairs
    def _refresh_pairs(self, ids: NDArray[np.int64], true_ned: FloatArray) -> None:
        same = self._ids.size == ids.size and bool(np.array_equal(self._ids, ids))
        if same and not moved_apart(true_ned, self._at, self.skin_m):
            return
        from scipy.spatial import cKDTree

        near = cKDTree(true_ned).query_pairs(self.reach_m + self.skin_m, output_type="ndarray")
        # directed pairs, sender-major: one sort of s * n + r (ids ascend with the rows,
        # so the keys sender id << 32 | receiver id come out sorted too)
        n = np.int64(max(ids.size, 1))
        i, j = near[:, 0].astype(np.int64), near[:, 1].astype(np.int64)
        code = np.concatenate([i * n + j, j * n + i])
        code.sort()
        s, r = (code // n).astype(np.intp), (code % n).astype(np.intp)
        key = (ids[s] << 32) | ids[r]
        m = key.size
        tv, th = self._new_table(m)
        # what was heard (listed entries, then ghosts) goes to the new list or stays a
        # ghost: the listed ones by a merge of the two sorted key lists, the ghosts (few)
        # by a search
        from encircle.sim.kernels import carry

        lost = carry((self._key, self._tv, self._th), (key, tv, th))
        old_g = np.flatnonzero(self._gh > -math.inf)
        gk = self._gk.take(old_g)
        listed_g = np.zeros(gk.size, dtype=bool)
        if gk.size and m:
            at = np.minimum(np.searchsorted(key, gk), m - 1)
            listed_g = key.take(at) == gk
            dst = at[listed_g]
            tv[dst] = self._gv.take(old_g[listed_g], axis=0)
            th[dst] = self._gh.take(old_g[listed_g])
        # the new ghosts: the listed entries no longer listed, then the old ghosts still
        # unlisted, while their receiver is in the fleet
        stay = old_g[~listed_g]
        ok_key = np.concatenate([self._key.take(lost), self._gk.take(stay)])
        g_recv = ok_key & 0xFFFFFFFF
        g_row = np.minimum(np.searchsorted(ids, g_recv), max(ids.size - 1, 0))
        present = ids[g_row] == g_recv if ids.size else np.zeros(g_recv.size, dtype=bool)
        gsel = np.flatnonzero(present)
        nt = lost.size
        from_t = gsel < nt
        gv = np.empty((gsel.size, _VALUE_COLS))
        gh = np.empty(gsel.size)
        gv[from_t] = self._tv.take(lost.take(gsel[from_t]), axis=0)
        gh[from_t] = self._th.take(lost.take(gsel[from_t]))
        gv[~from_t] = self._gv.take(stay.take(gsel[~from_t] - nt), axis=0)
        gh[~from_t] = self._gh.take(stay.take(gsel[~from_t] - nt))
        self._gk, self._gr = ok_key.take(gsel), g_row[present].astype(np.intp)
        self._gv, self._gh = gv, gh
        self._ids, self._at = ids.copy(), true_ned.copy()
        self._r, self._key = r, key
        self._start = np.searchsorted(s, np.arange(ids.size + 1)).astype(np.intp)
        self._tv, self._th = tv, th
        self._gen += 1
        self.revision += 1

    def _new_table(self, m: int) -> tuple[FloatArray, FloatArray]:
        """Rows for a new list of ``m`` pairs: values 0, nothing heard (-inf).  They are the
        buffers of the table before the current one when those fit (at 10⁶ pairs a new
        values array is ~80 MB of fresh pages at every search); the current table's
        become the spare."""
        spare, self._spare = self._spare, self._table_buffers
        if spare is None or not _reusable(spare[1].size, m):
            cap = _room(m)
            spare = (np.empty((cap, _VALUE_COLS)), np.empty(cap))
        self._table_buffers = spare
        tv, th = spare[0][:m], spare[1][:m]
        tv.fill(0.0)
        th.fill(-math.inf)
        return tv, th

    def _index_of(self, key: NDArray[np.int64]) -> NDArray[np.intp]:
        """Table rows of pair keys (-1: not listed)."""
        if self._key.size == 0:
            return np.full(key.size, -1, dtype=np.intp)
        srt = self._key
        idx = np.minimum(np.searchsorted(srt, key), srt.size - 1).astype(np.intp)
        return np.where(srt[idx] == key, idx, -1).astype(np.intp)

    # ------------------------------------------------------------------ traffic
    def send(
        self,
        now: float,
        ids: NDArray[np.int64],
        true_ned: FloatArray,
        sending: NDArray[np.bool_],
        position_ned: FloatArray,
        velocity_ned: FloatArray,
        slot: NDArray[np.int64],
        fleet_size: NDArray[np.int64],
    ) -> None:
        """The drones ``ids`` (N,) (ascending) where ``sending`` (N,) send their state at
        ``now`` (s).

        ``true_ned`` (N, 3) m decides who is near; ``position_ned``/``velocity_ned``
        (N, 3) are what they send (their measured state), ``slot``/``fleet_size`` (N,)
        (-1: none)."""
        nsend = int(np.count_nonzero(sending))
        self.stats.sent += nsend
        # renumbered even for a fleet of one or none: copies still in flight are filed
        # by the rows of these ids when they arrive
        self._refresh_pairs(ids, true_ned)
        if nsend == 0 or len(ids) < 2:
            return
        # the senders' pairs are contiguous runs of the sender-major list; the senders of
        # a step repeat with the stagger, so their pairs are kept while the list holds
        cache = self._sel_cache
        if cache[0] != self._gen:
            cache = self._sel_cache = (self._gen, {})
        mask = sending.tobytes()
        hit = cache[1].get(mask)
        if hit is None:
            due = np.flatnonzero(sending)
            first = self._start.take(due)
            cnt = self._start.take(due + 1) - first
            total = int(cnt.sum())
            sel = np.repeat(first - (np.cumsum(cnt) - cnt), cnt) + np.arange(total, dtype=np.intp)
            hit = (sel, np.repeat(due, cnt), self._r.take(sel), ids.take(due))
            if len(cache[1]) >= 64:
                cache[1].clear()
            cache[1][mask] = hit
        sel, s, r, senders = hit
        if sel.size == 0:
            return
        from encircle.sim.kernels import within_kept

        cfg = self.config
        rng = self._rng
        # within reach at send time (true positions), then each such copy lost or not
        tc = np.ascontiguousarray(true_ned.T)
        sel, s, within = within_kept(sel, s, r, tc, self.reach_m, cfg.loss, rng)
        n = sel.size
        self.stats.dropped += within - n
        dup = np.zeros(n, dtype=bool)
        if cfg.duplicate > 0.0 and n:
            dup = rng.random(n) < cfg.duplicate
            self.stats.duplicated += int(dup.sum())
        lo, hi = cfg.delay_s
        delays = rng.uniform(lo, hi, n) if hi > lo else np.full(n, lo)
        if dup.any():  # a duplicate only refreshes the arrival: keep the later copy
            extra = rng.uniform(lo, hi, n) if hi > lo else np.full(n, lo)
            delays = np.where(dup, np.maximum(delays, extra), delays)
        if cfg.reorder and n:
            late = rng.random(n) < 0.2
            delays = delays + late * rng.uniform(0.0, 4.0 * max(hi, 1e-3), n)
        if n == 0:
            return
        # the send's state once (N, 8); each copy keeps its sender's row in it
        state = np.empty((len(ids), _VALUE_COLS))
        state[:, :3], state[:, 3:6] = position_ned, velocity_ned
        state[:, 6], state[:, 7] = slot, fleet_size
        self._pending.append((now + delays, sel, self._key, self._gen, state, s, senders))

    def receive(self, now: float) -> None:
        """Deliver every pending copy due at or before ``now`` (s) into the table (the rows
        written are left in :attr:`written`)."""
        from encircle.sim.kernels import deliver

        self.written = np.zeros(0, dtype=np.intp)
        # (arrival times, table rows (-1: not listed), the send's state, sender rows)
        parts: list[tuple[FloatArray, NDArray[np.intp], FloatArray, NDArray[np.intp]]] = []
        senders: list[NDArray[np.int64]] = []
        kept: deque[_StateChunk] = deque()
        for chunk in self._pending:
            t, idx, keys, gen, state, s, snd = chunk
            due = t <= now
            if not due.any():
                kept.append(chunk)
                continue
            if not due.all():
                late = ~due
                kept.append((t[late], idx[late], keys, gen, state, s[late], snd))
                t, idx, s = t[due], idx[due], s[due]
            if gen != self._gen:  # sent on another list: its rows by their keys
                idx = self._index_of(keys.take(idx))
            parts.append((t, idx, state, s))
            senders.append(snd)
        self._pending = kept
        if not parts:
            return
        self.stats.delivered += sum(p[0].size for p in parts)
        # the latest arrival per pair wins (and only it is written); one send lists a pair
        # at most once, so only copies of sends by one drone can meet: when no drone sent
        # in two of the sends (the usual case: the stagger's phases), no pair repeats
        if len(parts) > 1 and _repeats(np.concatenate(senders)):
            t = np.concatenate([p[0] for p in parts])
            idx = np.concatenate([p[1] for p in parts])
            listed = idx >= 0  # a pair that left the list: farther than avoidance can care
            if int(np.bincount(idx[listed], minlength=1).max(initial=0)) > 1:
                vv = np.concatenate([p[2].take(p[3], axis=0) for p in parts])
                t, idx, vv = t[listed], idx[listed], vv[listed]
                order = np.lexsort((t, idx))
                idx, t, vv = idx[order], t[order], vv[order]
                last = np.ones(idx.size, dtype=bool)
                last[:-1] = idx[1:] != idx[:-1]
                idx, t, vv = idx[last], t[last], vv[last]
                parts = [(t, idx, vv, np.arange(idx.size, dtype=np.intp))]
        # each copy that arrives at or after what its row holds is written
        self.written = deliver(self._tv, self._th, [(p[1], p[0], p[2], p[3]) for p in parts])

    def forget(self, ids: NDArray[np.int64]) -> None:
        """Drop what anybody knows of, or was sending to, drones ``ids`` (they left)."""
        ids = np.asarray(ids, dtype=np.int64)
        if ids.size == 0:
            return
        gone = np.isin(self._key >> 32, ids) | np.isin(self._key & 0xFFFFFFFF, ids)
        self._th[gone] = -math.inf
        gone = np.isin(self._gk >> 32, ids) | np.isin(self._gk & 0xFFFFFFFF, ids)
        self._gh[gone] = -math.inf
        kept: deque[_StateChunk] = deque()
        for t, idx, keys, gen, state, s, snd in self._pending:
            k = ~np.isin(keys.take(idx) & 0xFFFFFFFF, ids)
            kept.append((t[k], idx[k], keys, gen, state, s[k], snd))
        self._pending = kept
        self.revision += 1

    def purge(self, now: float, timeout_s: float) -> None:
        """Forget the entries not heard within ``timeout_s`` of ``now`` (s)."""
        self._th[self._th < now - timeout_s] = -math.inf
        fresh = self._gh >= now - timeout_s
        if not fresh.all():
            self._gk, self._gr = self._gk[fresh], self._gr[fresh]
            self._gv, self._gh = self._gv[fresh], self._gh[fresh]
            self.revision += 1

    def near(
        self,
        now: float,
        timeout_s: float,
        ids: NDArray[np.int64],
        own_ned: FloatArray,
        radii: tuple[float, float, float, float],
    ) -> tuple[NDArray[np.intp], NDArray[np.intp], NDArray[np.bool_], FloatArray, FloatArray]:
        """The entries heard within ``timeout_s`` of ``now`` that are near their receiver
        (``own_ned`` (N, 3) m, rows of ``ids``, the fleet of the last :meth:`send`):
        :func:`encircle.sim.kernels.near` with ``radii`` (R, guard radius, margin m,
        dead-reckoning bound s).  Returns table rows (P,) (ghosts numbered from
        :attr:`listed_count`), receiver rows (P,), guard flags (P,), values (P, 8) and
        arrival times (P,) s; empty when the list is not for ``ids``.  The arrays are the
        channel's own buffers, valid until the next call (a new ~80 MB array for the
        values of 10⁶ pairs at every refresh was faulted in page by page)."""
        from encircle.sim.kernels import near, near_buffers

        if self._ids.size != ids.size or not np.array_equal(self._ids, ids):
            e = np.zeros(0, dtype=np.intp)
            return e, e, np.zeros(0, dtype=bool), np.zeros((0, _VALUE_COLS)), np.zeros(0)
        size = self._th.size + self._gh.size
        work = self._near_work
        if work is None or not _reusable(work[0].size, size):
            work = self._near_work = near_buffers(_room(size), _VALUE_COLS)
        return near(
            (self._tv, self._th, self._r),
            (self._gv, self._gh, self._gr),
            np.ascontiguousarray(own_ned, dtype=np.float64),
            now - timeout_s,
            radii,
            work,
        )

    @property
    def listed_count(self) -> int:
        """Rows of the Verlet list (table rows at or above are ghosts)."""
        return int(self._key.size)

    def table(self) -> tuple[FloatArray, FloatArray, NDArray[np.intp]]:
        """The listed table itself (not copies; read only): values (M, 8) (position,
        velocity, slot, fleet size), arrival times (M,) s (-inf: nothing heard) and
        receiver rows (M,).  Valid until the next :meth:`send` (a new pair list reuses
        the buffers of the list before it)."""
        return self._tv, self._th, self._r

    def values(self, listed_rows: NDArray[np.intp]) -> FloatArray:
        """(K, 8) position, velocity, slot, fleet size of listed table rows."""
        return self._tv.take(listed_rows, axis=0)

    def receivers(self, listed_rows: NDArray[np.intp]) -> NDArray[np.intp]:
        """(K,) receiver rows (of the last ``send``'s ``ids``) of listed table rows."""
        return self._r.take(listed_rows)

    def heard_times(self, table_rows: NDArray[np.intp]) -> FloatArray:
        """(K,) arrival times (s) of table rows (ghost rows too, as :meth:`near` numbers
        them)."""
        m = self._key.size
        if self._gh.size and table_rows.size:
            ghost = table_rows >= m
            if ghost.any():
                out = np.empty(table_rows.size)
                out[~ghost] = self._th.take(table_rows[~ghost])
                out[ghost] = self._gh.take(table_rows[ghost] - m)
                return out
        return self._th.take(table_rows)

    def heard(self, now: float, timeout_s: float | None) -> HeardState:
        """Every table entry heard within ``timeout_s`` of ``now`` (None: all)."""
        key = np.concatenate([self._key, self._gk])
        th = np.concatenate([self._th, self._gh])
        live = th > -math.inf
        if timeout_s is not None:
            live &= th >= now - timeout_s
        k = key[live]
        v = np.concatenate([self._tv, self._gv])[live]
        s = v[:, 6:].astype(np.int64)
        return HeardState(k & 0xFFFFFFFF, k >> 32, v[:, :3], v[:, 3:6], s[:, 0], s[:, 1], th[live])

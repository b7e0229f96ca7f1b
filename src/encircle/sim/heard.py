"""Avoidance rows from the state each drone heard, kept up to date between control steps.

With ``[network] state = "medium"`` every drone avoids its neighbours as it last heard
them (:class:`encircle.sim.network.StateChannel`): each (receiver, sender) entry heard
within the neighbour timeout and within the avoidance search radius R of the receiver
becomes one extra row of :func:`encircle.control.formation_step`, paired with its receiver.

Selecting those entries afresh at every step means a pass over the whole table (every
pair within the state reach, ~100 per drone in a 3 m take-off grid) and copying every
selected entry again, although at a step only the copies that just arrived changed.
:class:`HeardRows` keeps a *candidate set* instead, the Verlet-list way:

* at a refresh, every entry heard within ``R + margin`` of its receiver (the state
  channel's :meth:`~encircle.sim.network.StateChannel.near`);
* between refreshes, an entry a copy just rewrote is tested again against its receiver's
  position now and joins the set if within ``R + margin``; its row takes the new values;
* an entry of the set that goes stale (not heard within the timeout) is made inert: its
  row is moved :data:`INERT_M` away, where no threshold reaches, until a copy arrives;
* a refresh comes after ``every`` steps, when some receiver has moved more than
  ``margin / 2`` since the last refresh, and whenever the table's rows are renumbered (a
  new pair list, a drone forgotten, ghosts purged), the fleet changes, or a receiver's
  pose epoch changes (the heard slots' targets are the receiver's).

The rows are the entries *dead-reckoned* to the step's time, ``p + v · min(age,
extrapolate_s)`` (:func:`encircle.control.avoidance.extrapolated`, as the runtime's drone
core does), so each entry is tested against ``R + margin + extrapolate_s · |v|`` (its own
drift) instead of ``R + margin``.

Every entry within R of its receiver (dead-reckoned, and heard within the timeout) is in
the set: its heard position is within ``R + extrapolate_s · |v|`` of the receiver now; one
untouched since the refresh was then within ``R + extrapolate_s · |v| + |o(t) - o_ref| <=
R + extrapolate_s · |v| + margin / 2`` of it, one rewritten at step t_a within
``R + extrapolate_s · |v| + margin`` (o the receiver's position).  The set may hold
entries up to ``R + margin`` (+ their drift) away: avoidance computes every pair's
distance itself and a pair beyond its threshold D̄ contributes nothing unless it
closes faster than :data:`encircle.control.avoidance.MAX_CLOSING_MS` (the speed the search
radius R is drawn for), so the rows differ from an exact R cut only for such pairs.
The same holds for the nearest guard's candidates (entries within its radius + margin).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import NDArray

from encircle.control.avoidance import extrapolated
from encircle.sim.network import StateChannel

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.intp]
#: (receiver epochs (P,), heard slots (P,), heard fleet sizes (P,)) -> slot targets (P, 3)
TargetsFn = Callable[[NDArray[np.int64], NDArray[np.int64], NDArray[np.int64]], FloatArray]


#: Where an expired entry's row is put (m, each axis): farther than any threshold
INERT_M = 1.0e9


class HeardRows:
    """The candidate set of heard entries and their avoidance rows (see the module
    docstring).

    Parameters
    ----------
    channel : StateChannel
        The state channel whose table the rows come from.
    radius_m : float
        R, the avoidance search radius (m).
    guard_m : float
        The nearest guard's radius (m).
    timeout_s : float
        Entries not heard within this (s) are not used.
    margin_m : float
        The candidate set's margin (m) beyond R and the guard radius.
    every : int
        Refresh at least every this many steps (keeps the set tight).
    extrapolate_s : float
        The rows are the entries dead-reckoned to the step's time, by at most this (s)
        (:func:`encircle.control.avoidance.extrapolated`; 0: as heard).
    """

    def __init__(
        self,
        channel: StateChannel,
        radius_m: float,
        guard_m: float,
        timeout_s: float,
        margin_m: float = 2.0,
        every: int = 10,
        extrapolate_s: float = 0.0,
    ) -> None:
        self.channel = channel
        self.extrapolate_s = max(0.0, float(extrapolate_s))
        self.radius_m = float(radius_m)
        self.guard_m = float(guard_m)
        self.timeout_s = float(timeout_s)
        self.margin_m = float(margin_m)
        self.every = max(1, int(every))
        self.refreshes = 0  #: number of full refreshes (for tests and benchmarks)
        self._age = 0
        self._revision = -1
        self._ids: NDArray[np.int64] = np.zeros(0, dtype=np.int64)
        self._epochs: NDArray[np.int64] | None = None  # None: never refreshed
        self._own_at: FloatArray = np.zeros((0, 3))
        z = np.zeros
        self._table: IntArray = z(0, dtype=np.intp)  # table rows (ghosts >= listed count)
        self._recv: IntArray = z(0, dtype=np.intp)  # receiver rows
        self._slots: NDArray[np.int64] = z(0, dtype=np.int64)
        self._sizes: NDArray[np.int64] = z(0, dtype=np.int64)
        self._expiry: FloatArray = z(0)  # heard time + timeout (s)
        self._heard_t: FloatArray = z(0)  # heard time (s); +inf: inert
        self._hpos: FloatArray = z((0, 3))  # (C, 3) positions as heard (m)
        self._guard: NDArray[np.bool_] = z(0, dtype=bool)  # guard candidates
        self._pos_of: IntArray = z(0, dtype=np.intp)  # listed table row -> set position
        self._pos: FloatArray = z((0, 3))  # (n + C, 3) buffers: own rows, then heard
        self._vel: FloatArray = z((0, 3))
        self._tgt: FloatArray = z((0, 3))
        self._pairs: IntArray = z((0, 2), dtype=np.intp)
        self._c = 0  # entries in the set; the arrays above have room for more

    def __len__(self) -> int:
        """Entries in the candidate set."""
        return self._c

    def update(
        self,
        now: float,
        ids: NDArray[np.int64],
        own_ned: FloatArray,
        own_velocity_ned: FloatArray,
        own_targets_ned: FloatArray,
        epoch_rows: NDArray[np.int64],
        targets: TargetsFn,
    ) -> tuple[FloatArray, FloatArray, FloatArray, IntArray, IntArray]:
        """The avoidance inputs at ``now`` (s), after the channel's :meth:`receive`.

        ``ids`` (N,) the fleet (as given to the channel's ``send``); ``own_ned``,
        ``own_velocity_ned``, ``own_targets_ned`` (N, 3) the drones' own measured state
        and (priority) targets; ``epoch_rows`` (N,) each drone's pose epoch; ``targets``
        computes heard slots' targets.  Returns positions, velocities and targets
        (N + C, 3) (own rows first), the pairs (C, 2) (receiver row, N + k) and the
        nearest guard's candidate pairs (Q, 2).  The arrays are the set's own buffers,
        valid until the next call.
        """
        n = ids.size
        if self._stale(ids, own_ned, epoch_rows):
            self._refresh(now, ids, own_ned, epoch_rows, targets)
        else:
            self._age += 1
            self._take_arrivals(own_ned, epoch_rows, targets)
            self._expire(now)
        c = self._c
        pos, vel, tgt = self._pos[: n + c], self._vel[: n + c], self._tgt[: n + c]
        if self.extrapolate_s > 0.0 and c:
            extrapolated(
                self._hpos[:c], vel[n:], now - self._heard_t[:c], self.extrapolate_s, pos[n:]
            )
        else:
            pos[n:] = self._hpos[:c]
        pos[:n] = own_ned
        vel[:n] = own_velocity_ned
        tgt[:n] = own_targets_ned
        pairs = self._pairs[:c]
        return pos, vel, tgt, pairs, pairs.take(np.flatnonzero(self._guard[:c]), axis=0)

    def snapshot(self) -> dict[str, Any]:
        """Copies of the set's entries as heard (for a tap): ``heard_raw_positions``
        (C, 3) m, ``heard_times`` (C,) s (+inf: inert), ``heard_slots`` and
        ``heard_sizes`` (C,), in the order of the rows and pairs :meth:`update` returned."""
        c = self._c
        return {
            "heard_raw_positions": self._hpos[:c].copy(),
            "heard_times": self._heard_t[:c].copy(),
            "heard_slots": self._slots[:c].copy(),
            "heard_sizes": self._sizes[:c].copy(),
        }

    # ------------------------------------------------------------------ internals
    def _stale(
        self, ids: NDArray[np.int64], own: FloatArray, epoch_rows: NDArray[np.int64]
    ) -> bool:
        if self._epochs is None or self._age + 1 >= self.every:
            return True
        if self.channel.revision != self._revision:
            return True
        if ids.size != self._ids.size or not np.array_equal(ids, self._ids):
            return True
        if not np.array_equal(epoch_rows, self._epochs):
            return True
        if ids.size == 0:  # nobody flies: nothing moved
            return False
        moved = own - self._own_at
        return bool(np.max(np.einsum("ij,ij->i", moved, moved)) > (0.5 * self.margin_m) ** 2)

    def _allocate(self, n: int, cap: int) -> None:
        """Buffers for ``n`` own rows and room for ``cap`` entries (the first ``_c``
        entries kept)."""
        c = self._c
        z = np.zeros

        def grow(a: NDArray[Any], shape: tuple[int, ...], offset: int = 0) -> NDArray[Any]:
            out = z(shape, dtype=a.dtype)
            out[offset : offset + c] = a[offset : offset + c]
            return out

        self._table = grow(self._table, (cap,))
        self._recv = grow(self._recv, (cap,))
        self._slots = grow(self._slots, (cap,))
        self._sizes = grow(self._sizes, (cap,))
        self._expiry = grow(self._expiry, (cap,))
        self._guard = grow(self._guard, (cap,))
        self._pairs = grow(self._pairs, (cap, 2))
        self._heard_t = grow(self._heard_t, (cap,))
        self._hpos = grow(self._hpos, (cap, 3))
        self._pos = grow(self._pos, (n + cap, 3), n)
        self._vel = grow(self._vel, (n + cap, 3), n)
        self._tgt = grow(self._tgt, (n + cap, 3), n)

    def _refresh(
        self,
        now: float,
        ids: NDArray[np.int64],
        own: FloatArray,
        epoch_rows: NDArray[np.int64],
        targets: TargetsFn,
    ) -> None:
        ch = self.channel
        table, recv, inner, h, heard_t = ch.near(
            now,
            self.timeout_s,
            ids,
            own,
            (self.radius_m, self.guard_m, self.margin_m, self.extrapolate_s),
        )
        n, c = ids.size, table.size
        self._c = 0
        # every field of the first c entries is written below: the buffers are kept while
        # they fit (the same own rows, room for c, at most twice the room wanted)
        want = c + c // 4 + 64
        cap = self._table.size
        if not (self._pos.shape[0] == n + cap and want <= cap <= 2 * want):
            self._allocate(n, want)
        self._c = c
        h_slot, h_size = h[:, 6].astype(np.int64), h[:, 7].astype(np.int64)
        self._table[:c], self._recv[:c] = table, recv
        self._slots[:c], self._sizes[:c] = h_slot, h_size
        self._heard_t[:c] = heard_t
        self._expiry[:c] = self._heard_t[:c] + self.timeout_s
        self._guard[:c] = inner
        listed = ch.listed_count
        self._pos_of = np.full(listed, -1, dtype=np.intp)
        in_list = table < listed
        self._pos_of[table[in_list]] = np.flatnonzero(in_list)
        self._hpos[:c] = h[:, :3]
        self._vel[n : n + c] = h[:, 3:6]
        self._tgt[n : n + c] = targets(epoch_rows.take(recv), h_slot, h_size)
        self._pairs[:c, 0] = recv
        self._pairs[:c, 1] = n + np.arange(c, dtype=np.intp)
        self._own_at = own.copy()
        self._ids = ids.copy()
        self._epochs = epoch_rows.copy()
        self._revision = ch.revision
        self._age = 0
        self.refreshes += 1

    def _expire(self, now: float) -> None:
        """Entries of the set not heard within the timeout become inert: their rows move
        :data:`INERT_M` away (beyond every threshold, so avoidance and the guard skip
        them) until a copy arrives again."""
        expiry = self._expiry[: self._c]
        if not expiry.size or float(expiry.min()) >= now:
            return
        k = np.flatnonzero(expiry < now)
        self._hpos[k] = INERT_M
        self._heard_t[k] = np.inf  # not dead-reckoned: it stays where no threshold reaches
        expiry[k] = np.inf
        self._guard[k] = False

    def _take_arrivals(
        self, own: FloatArray, epoch_rows: NDArray[np.int64], targets: TargetsFn
    ) -> None:
        """The entries the last receive rewrote: new values for those in the set, and
        those now within R + margin of their receiver join it."""
        from encircle.sim.kernels import arrivals

        ch = self.channel
        w = ch.written
        if w.size == 0:
            return
        n = self._ids.size
        tv, th, r = ch.table()
        km, join, join_guard = arrivals(
            w,
            self._pos_of,
            tv,
            th,
            r,
            np.ascontiguousarray(own),
            n,
            (
                self._hpos,
                self._vel,
                self._heard_t,
                self._expiry,
                self._guard,
                self._slots,
                self._sizes,
            ),
            (self.radius_m, self.guard_m, self.margin_m, self.extrapolate_s),
            self.timeout_s,
        )
        if km.size:  # a new slot or fleet size: a new target
            self._tgt[n + km] = targets(
                epoch_rows.take(self._recv.take(km)), self._slots.take(km), self._sizes.take(km)
            )
        if not join.size:
            return
        c, add = self._c, join.size
        if c + add > self._table.size:
            self._allocate(n, c + add + (c + add) // 4 + 64)
        rows = w.take(join)
        vj, r = ch.values(rows), ch.receivers(rows)
        heard_t = ch.heard_times(rows)
        new = slice(c, c + add)
        slot, size = vj[:, 6].astype(np.int64), vj[:, 7].astype(np.int64)
        self._table[new], self._recv[new] = rows, r
        self._slots[new], self._sizes[new] = slot, size
        self._expiry[new] = heard_t + self.timeout_s
        self._heard_t[new] = heard_t
        self._guard[new] = join_guard
        self._pos_of[rows] = np.arange(c, c + add, dtype=np.intp)
        self._hpos[new] = vj[:, :3]
        self._vel[n + c : n + c + add] = vj[:, 3:6]
        self._tgt[n + c : n + c + add] = targets(epoch_rows.take(r), slot, size)
        self._pairs[new, 0] = r
        self._pairs[new, 1] = np.arange(n + c, n + c + add, dtype=np.intp)
        self._c = c + add


__all__ = ["INERT_M", "HeardRows", "TargetsFn"]

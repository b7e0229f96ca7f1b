"""``gossip-rank``: the default protocol - rank of a random claim in a gossiped view.

Idea
----
Every drone draws a random 64-bit *token* at boot (an ephemeral tie-breaker, never an
identity known in advance) and broadcasts one small CLAIM ``(token, seq)``.  Every drone
keeps a *view*: the set of live keys ``(seq, token)``.  The slot of a drone is the rank of
its key in its sorted view and the fleet size is the size of the view, so two drones with
the same view agree on the whole bijection.  ``seq`` is 0 for the initial cohort and
``max seq + 1`` for a drone that joins a settled fleet, so a newcomer ranks after
everybody (it takes the last slot) and removing a key shifts exactly the drones above it
down by one: the paper's minimal-movement rules fall out of the ranking.

Without loss each drone broadcasts its CLAIM once and everybody ends up with the same
view: 1 broadcast per drone, the floor.  Repair is NACK-free and suppressed
(Trickle/SRM-like): whenever a drone's view changes, or it hears a digest different from
its own, it arms a repair timer at a uniform random point of a window that grows with the
view size; when the timer fires it broadcasts its FULL view (entries and tombstones)
unless it has meanwhile heard ``redundancy`` FULL views equal to its own.  Views merge as
a CRDT (union of keys; a tombstone ``(token, beat)`` removes a key whose last known
heartbeat counter is not newer), so duplication and reordering are harmless.

After a drone has been quiet for ``settle_s`` it is *settled* and starts heartbeats
(BEAT: digest, size, largest seq, a bitset of the members it heard directly within its
last two lease windows and, as cumulative bitsets, those it holds within 2, 3, ... hops).
Each lease window keeps, per member, the smallest hop count at which the drone heard of
it: 1 when heard directly, ``d + 1`` when a heartbeat with the same digest holds it
within ``d`` hops.  Over the last ``lease_periods`` windows a member is kept when it
was within two hops; in a fleet spread over more hops (some member exactly one hop away
and some exactly two) also when it was within ``relay_hops`` hops with no run of more
than ``GAP_HOPS`` empty hop counts below it (beyond such a gap lie only relays of stale
news: this cuts the count to infinity after a crash).  Any other member is expired (a
silent crash).  Where everybody hears everybody this is the rule "heard directly or
vouched for by a direct hearer".  An expired member comes back only with a newer
heartbeat counter (a healed partition or a false suspicion).  A LEAVE removes a member
for good.
"""

from __future__ import annotations

import bisect
import random
from collections import deque
from collections.abc import Iterable, Sequence
from functools import lru_cache
from typing import Any

import numpy as np
from numpy.typing import NDArray

from encircle.protocol.base import Agent
from encircle.protocol.messages import (
    LEFT_BEAT,
    MAX_RELAYED,
    BeatMessage,
    ClaimMessage,
    FullMessage,
    LeaveMessage,
    Message,
    beat_levels_fit,
    full_parts,
)
from encircle.protocol.parameters import Parameter

_U64 = (1 << 64) - 1
#: a FULL entry: (token, seq, beat)
Entry = tuple[int, int, int]
_MAX_BEAT = LEFT_BEAT - 1


def key_hash(seq: int, token: int) -> int:
    """64-bit mix (splitmix64 finaliser) of a member key; view digest = XOR over keys."""
    z = (token ^ ((seq + 1) * 0x9E3779B97F4A7C15)) & _U64
    z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) & _U64
    z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & _U64
    return z ^ (z >> 31)


def _insert_sorted(keys: list[tuple[int, int]], new: list[tuple[int, int]]) -> None:
    """Insert ``new`` keys into the sorted list ``keys`` (a few: one bisection each;
    many: one sort)."""
    if len(new) <= 64:
        for k in new:
            bisect.insort(keys, k)
    else:
        keys.extend(new)
        keys.sort()


#: :func:`key_hash` memoised: every receiver of a CLAIM hashes the same key
_key_hash_cached = lru_cache(maxsize=1 << 16)(key_hash)


def or_levels(acc: list[int], levels: Sequence[int], cap: int) -> None:
    """OR the cumulative hop levels ``levels`` into ``acc`` in place.

    Both are sequences of bitsets where a level beyond the last equals the last (an
    empty ``acc`` is all zero); the result holds at most ``cap`` levels and no trailing
    level equal to the one before it (its canonical form).
    """
    if not levels or cap <= 0:
        return
    la, lb = len(acc), len(levels)
    if lb == 1 and la < 2:  # the usual case: the alive bits only
        if la:
            acc[0] |= levels[0]
        else:
            acc.append(levels[0])
        return
    top_a = acc[-1] if la else 0
    top_b = levels[-1]
    n = min(max(la, lb), cap)
    for j in range(n):
        v = (acc[j] if j < la else top_a) | (levels[j] if j < lb else top_b)
        if j < la:
            acc[j] = v
        else:
            acc.append(v)
    del acc[n:]
    while len(acc) > 1 and acc[-1] == acc[-2]:
        acc.pop()


#: empty hop counts in a row that cut a lease's hop levels (beyond two hops)
GAP_HOPS = 3


def union_levels(windows: Iterable[tuple[int, ...]]) -> list[int]:
    """The canonical OR of canonical hop levels (a level beyond a window's last equals
    its last): what :func:`or_levels` of each gives, in one pass per level."""
    ws = list(windows)
    if not ws:
        return []
    depth = max(map(len, ws))
    if depth <= 2:  # the usual case (everybody within two hops): one pass, no indexing
        a = b = 0
        for w in ws:
            a |= w[0]
            b |= w[-1]
        return [a] if a == b else [a, b]
    out = []
    for k in range(depth):
        v = 0
        for w in ws:
            v |= w[k] if k < len(w) else w[-1]
        out.append(v)
    while len(out) > 1 and out[-1] == out[-2]:
        out.pop()
    return out


def hold_mask(union: Sequence[int], hops: int, own: int, gap: int | None = None) -> int:
    """The members a lease keeps.

    ``union[k - 1]`` holds the members held within ``k`` hops in some window of the lease
    (cumulative bitsets; a level beyond the last equals the last), ``own`` is the drone's
    own bit.  A member within two hops is kept.  When some member lies exactly one hop
    away and some exactly two, the fleet spreads over several hops: a member is also
    kept within ``hops`` hops unless more than ``gap`` hop counts in a row below it hold
    no member (only relays of stale news can be beyond such a gap: the count to infinity
    after a crash stops there).  Otherwise (everybody within two hops) nothing beyond two
    hops is kept.
    """
    if not union:
        return 0
    if gap is None:
        gap = GAP_HOPS
    below = own
    keep = 0
    empty = 0
    for k, level in enumerate(union[:hops], start=1):
        if level & ~below:
            keep, empty = k, 0
        else:
            empty += 1
            if k <= 2 or empty > gap:
                break
        below |= level
    keep = min(max(keep, 2), len(union))
    return union[keep - 1]


#: The shortest heartbeat period a drone takes (s): every drone beats to the whole group
#: on one shared radio, so 20 Hz each is already 1000 datagrams a second from 50 drones
#: (tried: the allocation converges there); a shorter period only floods the channel that
#: also carries the neighbours' state.
MIN_BEAT_S = 0.05

#: The tunable parameters of :class:`GossipRankAgent` (keyword arguments, defaults, bounds):
#: what a flight scenario's ``[protocol]`` table, ``encircle agent --protocol-option`` and
#: ``[allocation] options`` accept.  Bounds are what the agent needs to work: a heartbeat
#: period below :data:`MIN_BEAT_S` floods the radio, a tombstone lifetime of 0 would fire
#: its timer at the same instant forever; a
#: lease of one window (0.9-1.1 heartbeat periods) can close before a member's next
#: heartbeat (0.9-1.1 periods apart) and expire it; ``redundancy = 0`` never repairs.
PARAMETERS: dict[str, Parameter] = {
    "boot_window_s": Parameter(0.5, "spread of the initial claims after boot (s)"),
    "max_delay_s": Parameter(
        0.03,
        "largest network delay assumed (s): no repair before boot_window_s + this; a "
        "sender settled longer than this drone's age + this is a pre-existing fleet",
    ),
    "repair_base_s": Parameter(0.1, "repair window, fixed part (s)"),
    "repair_per_member_s": Parameter(0.01, "repair window, per member of the view (s)"),
    "repair_max_s": Parameter(5.0, "repair window cap (s)"),
    "redundancy": Parameter(
        1, "equal FULL views heard that suppress one's own repair", integer=True, low=1
    ),
    "settle_s": Parameter(1.0, "quiet time after a change before settling (s)"),
    "beat_s": Parameter(0.5, "heartbeat period (s)", low=MIN_BEAT_S),
    "lease_periods": Parameter(
        8, "lease windows (heartbeat periods) before a silent member expires", integer=True, low=2
    ),
    "tombstone_ttl_s": Parameter(30.0, "how long tombstones are relayed (s)", low_open=True),
    "beat_start_s": Parameter(2.0, "heartbeats start this long after the claim at the latest (s)"),
    "relay_hops": Parameter(
        32,
        "most hops over which liveness is relayed (2: direct hearers only)",
        integer=True,
        low=2,
        high=2 + MAX_RELAYED,
    ),
}


class GossipRankAgent(Agent):
    """Anonymous slot allocation by ranking random claims; see the module docstring.

    Parameters (seconds): ``boot_window_s`` spread of the initial claims;
    ``repair_base_s`` + ``repair_per_member_s`` * view size (capped at ``repair_max_s``)
    the repair window; ``settle_s`` quiet time before settling; ``beat_s`` heartbeat
    period; ``lease_periods`` heartbeat periods before a silent member is expired;
    ``tombstone_ttl_s`` how long tombstones are relayed; ``beat_start_s`` after a claim,
    heartbeats start even if the drone has not settled yet (so it cannot be expired);
    ``relay_hops`` (>= 2) the most hops over which liveness is relayed (2: only "heard
    directly or vouched for by a direct hearer").
    ``fleet_size`` is accepted for interface compatibility and ignored (the fleet is
    discovered).
    """

    name = "gossip-rank"

    def __init__(
        self,
        *,
        rng: random.Random,
        fleet_size: int | None = None,
        now: float = 0.0,
        boot_window_s: float = 0.5,
        max_delay_s: float = 0.03,
        repair_base_s: float = 0.1,
        repair_per_member_s: float = 0.01,
        repair_max_s: float = 5.0,
        redundancy: int = 1,
        settle_s: float = 1.0,
        beat_s: float = 0.5,
        lease_periods: int = 8,
        tombstone_ttl_s: float = 30.0,
        beat_start_s: float = 2.0,
        relay_hops: int = 32,
    ) -> None:
        super().__init__(rng=rng, fleet_size=fleet_size, now=now)
        if int(relay_hops) != relay_hops or not 2 <= relay_hops <= 2 + MAX_RELAYED:
            raise ValueError(f"relay_hops must be an integer in [2, {2 + MAX_RELAYED}]")
        self._p_boot = boot_window_s
        self._p_delay = max_delay_s
        self._p_rbase = repair_base_s
        self._p_rper = repair_per_member_s
        self._p_rmax = repair_max_s
        self._p_k = redundancy
        self._p_settle = settle_s
        self._p_beat = beat_s
        self._p_lease = lease_periods
        self._p_ttl = tombstone_ttl_s
        self._p_beat_start = beat_start_s
        self._p_hops = int(relay_hops)
        self._claimed_at = 0.0

        self._token = rng.getrandbits(64)
        self._seq: int | None = None
        self._beat = 0
        # token -> last known heartbeat counter, token -> seq (ints only: the cyclic
        # garbage collector need not track a fleet's worth of small lists per drone)
        self._members: dict[int, int] = {}
        self._seqs: dict[int, int] = {}
        self._keys: list[tuple[int, int]] = []  # sorted (seq, token)
        self._digest = 0
        self._rank_of: dict[int, int] | None = None
        self._dead: dict[int, int] = {}  # token -> beat at death (LEFT_BEAT: left)
        self._dead_at: dict[int, float] = {}

        self._claim_at = self._boot + rng.uniform(0.0, boot_window_s)
        self._repair_floor = self._boot + boot_window_s + max_delay_s
        self._group_max: int | None = None  # largest seq of a pre-existing settled fleet
        self._claimed_blind = False
        self._deferred = False  # a relief: no claim until claim_beside
        self._relief_seq: int | None = None

        self._repair_from: float | None = None
        self._repair_u = 0.0
        self._heard_equal = 0

        self._last_change = self._now
        self._version = 0  # incremented at every change of the view
        self._settled = False
        self._first_settled: float | None = None
        self._next_beat: float | None = None
        self._next_rotate: float | None = None
        self._direct_cur = 0  # ranks heard directly in the current lease window
        self._direct_prev = 0
        # relayed hop levels of the current / previous window: [k - 2] holds the ranks a
        # same-digest BEAT held within k - 1 hops (i.e. within k hops of this drone)
        self._relay_cur: list[int] = []
        self._relay_prev: list[int] = []
        # closed windows: (within 1 hop, within 2 hops, ...) canonical hop levels
        self._windows: deque[tuple[int, ...]] = deque()
        # since the last change of the view: windows closed, the ranks held in any of
        # them, the most hop levels one of them had
        self._since = 0
        self._held = 0
        self._deep = 0

        #: Counters of broadcasts by kind (for reports).
        self.sent: dict[str, int] = {"claim": 0, "full": 0, "beat": 0, "leave": 0}
        self._board: BeatBoard | None = None  # bulk reception of BEATs (a host's choice)
        self._row = -1

    # ------------------------------------------------------------------ properties
    @property
    def token(self) -> int:
        """This boot's random tie-breaker (u64)."""
        return self._token

    @property
    def slot(self) -> int | None:
        if self._seq is None or self._left:
            return None
        return bisect.bisect_left(self._keys, (self._seq, self._token))

    @property
    def fleet_size(self) -> int | None:
        if self._seq is None or self._left:
            return None
        return len(self._keys)

    @property
    def settled(self) -> bool:
        return self._settled and not self._left

    @property
    def digest(self) -> int:
        """XOR of the key hashes of the view (64 bits)."""
        return self._digest

    @property
    def view(self) -> tuple[tuple[int, int], ...]:
        """The sorted view: ((seq, token), ...)."""
        return tuple(self._keys)

    def _repair_deadline(self) -> float | None:
        if self._repair_from is None:
            return None
        window = min(self._p_rmax, self._p_rbase + self._p_rper * len(self._keys))
        return max(self._repair_from, self._repair_floor) + self._repair_u * window

    @property
    def next_deadline(self) -> float | None:
        if self._left:
            return None
        if self._seq is None:
            return None if self._deferred else self._claim_at
        # the earliest of those due (a loop, not a list and min(): it runs at every event)
        best: float | None = None
        for t in (self._repair_deadline(), self._next_beat):
            if t and (best is None or t < best):
                best = t
        if self._first_settled is None:
            t = self._claimed_at + self._p_beat_start
            if best is None or t < best:
                best = t
        if not self._settled and self._repair_from is None:
            t = self._last_change + self._p_settle
            if best is None or t < best:
                best = t
        return best

    # ------------------------------------------------------------------ hand-over
    def defer_claim(self) -> None:
        """Do not claim until :meth:`claim_beside` (a relief flying to take over a slot).

        The agent keeps learning the view from what it hears; it sends nothing.
        """
        if self._seq is None:
            self._deferred = True

    def claim_beside(self, seq: int, token: int, now: float) -> None:
        """Claim, at the next tick, the key right after member ``(seq, token)``.

        The hand-over of a slot: the relief's key ``(seq, token + 1)`` sorts between that
        member and the next key, so once that member has left (its LEAVE), the relief
        holds its rank and the view its size: no other drone's slot changes.  (A member
        with the token 2⁶⁴ − 1 is relieved by ``token − 1``, just before it.)  Without a
        prior :meth:`defer_claim`, or once claimed, nothing happens.
        """
        if self._seq is not None or not self._deferred:
            return
        self._token = token + 1 if token < _U64 else token - 1
        self._relief_seq = seq
        self._deferred = False
        self._claim_at = now

    def release_claim(self, now: float) -> None:
        """Claim as an ordinary joiner at the next tick (the slot to relieve is gone)."""
        if self._seq is None and self._deferred:
            self._deferred = False
            self._claim_at = now

    # ------------------------------------------------------------------ view ops
    def _changed(self, now: float) -> None:
        self._version += 1
        self._last_change = now
        self._settled = False
        self._rank_of = None
        self._windows.clear()  # ranks moved: give everybody a fresh lease
        self._direct_cur = self._direct_prev = 0
        self._relay_cur = []
        self._relay_prev = []
        self._since = self._held = self._deep = 0
        self._heard_equal = 0
        self._arm_repair(now)

    def _add(self, token: int, seq: int, beat: int, now: float) -> None:
        self._members[token] = beat
        self._seqs[token] = seq
        bisect.insort(self._keys, (seq, token))
        self._digest ^= key_hash(seq, token)
        self._changed(now)

    def _remove(self, token: int, beat: int, now: float) -> None:
        if self._board is not None:
            self._board.flush_beats(self)
        del self._members[token]
        seq = self._seqs.pop(token)
        i = bisect.bisect_left(self._keys, (seq, token))
        del self._keys[i]
        self._digest ^= key_hash(seq, token)
        self._bury(token, beat, now)
        self._changed(now)

    def _bury(self, token: int, beat: int, now: float) -> None:
        if beat > self._dead.get(token, -1):
            self._dead[token] = beat
            self._dead_at[token] = now

    def _learn(self, token: int, seq: int, beat: int, now: float) -> None:
        """Merge one (token, seq, beat) fact about another drone."""
        if token == self._token:
            return
        m = self._members.get(token)
        if m is not None:
            if beat > m:
                self._members[token] = beat
            return
        if beat <= self._dead.get(token, -1):
            return  # known dead as of a newer (or equal) heartbeat counter
        self._dead.pop(token, None)
        self._dead_at.pop(token, None)
        self._add(token, seq, beat, now)

    def _learn_many(self, facts: Iterable[tuple[int, int, int]], now: float) -> None:
        """:meth:`_learn` of each ``(token, seq, beat)`` fact, inlined; the new keys are
        added together and the view changes once (as many changes at one instant do)."""
        members, seqs, own, dead = self._members, self._seqs, self._token, self._dead
        new: list[tuple[int, int]] = []
        digest = self._digest
        for t, s, b in facts:
            m = members.get(t)
            if m is not None:
                if b > m and t != own:
                    members[t] = b
                continue
            if t == own:
                continue
            if dead:
                if b <= dead.get(t, -1):
                    continue
                dead.pop(t, None)
                self._dead_at.pop(t, None)
            members[t] = b
            seqs[t] = s
            new.append((s, t))
            digest ^= _key_hash_cached(s, t)
        if new:
            _insert_sorted(self._keys, new)
            self._digest = digest
            self._changed(now)

    def _arm_repair(self, now: float) -> None:
        if self._repair_from is None and self._seq is not None:
            self._repair_from = now
            self._repair_u = self._rng.random()
            self._heard_equal = 0

    def _mismatch(self, now: float) -> None:
        self._last_change = now
        self._settled = False
        self._arm_repair(now)

    def _ranks(self) -> dict[int, int]:
        if self._rank_of is None:
            self._rank_of = {t: r for r, (_, t) in enumerate(self._keys)}
        return self._rank_of

    # ------------------------------------------------------------------ sending
    def _stamp(self) -> int:
        self._beat = min(self._beat + 1, _MAX_BEAT)
        if self._token in self._members:
            self._members[self._token] = self._beat
        return self._beat

    def _age(self, now: float) -> float:
        """Seconds since this drone settled, as the wire carries it (centiseconds, at
        most 655.35 s), so that a message is equal to its decoded datagram."""
        if self._first_settled is None:
            return 0.0
        return min(round(max(0.0, now - self._first_settled) * 100.0), 0xFFFF) / 100.0

    def _claim(self, now: float) -> list[Message]:
        if self._relief_seq is not None:
            self._seq = self._relief_seq
            self._claimed_blind = False
        elif self._group_max is not None:
            self._seq = self._group_max + 1
            self._claimed_blind = False
        else:
            self._seq = 0
            self._claimed_blind = True
        beat = self._stamp()
        self._claimed_at = now
        self._add(self._token, self._seq, beat, now)
        self.sent["claim"] += 1
        return [ClaimMessage(self._token, self._seq, beat, self._age(now))]

    def _full(self, now: float) -> tuple[FullMessage, ...]:
        """The FULL of our view, in as many parts as one datagram each needs."""
        assert self._seq is not None
        if self._board is not None:
            self._board.flush_beats(self)
        beat = self._stamp()
        members = self._members
        entries = tuple((t, s, members[t]) for s, t in self._keys)
        horizon = now - self._p_ttl
        tombs = tuple((t, b) for t, b in self._dead.items() if self._dead_at.get(t, now) >= horizon)
        parts = full_parts(
            FullMessage(self._token, self._seq, beat, self._age(now), self._digest, entries, tombs)
        )
        self.sent["full"] += len(parts)
        return parts

    def _beat_msg(self, now: float) -> BeatMessage:
        assert self._seq is not None
        beat = self._stamp()
        n = len(self._keys)
        me = self._ranks()[self._token]
        alive = self._direct_cur | self._direct_prev | (1 << me)
        relayed: list[int] = []
        cur, prev = self._relay_cur, self._relay_prev
        if cur or prev:
            # within k hops in either window, k = 2 .. relay_hops - 1 (a receiver adds one),
            # as many as one datagram carries (the farthest levels are left out)
            depth = min(self._p_hops - 2, max(len(cur), len(prev)), beat_levels_fit(n))
            top_c = cur[-1] if cur else 0
            top_p = prev[-1] if prev else 0
            for j in range(depth):
                v = (
                    alive
                    | (cur[j] if j < len(cur) else top_c)
                    | (prev[j] if j < len(prev) else top_p)
                )
                relayed.append(v)
            while relayed and relayed[-1] == (relayed[-2] if len(relayed) > 1 else alive):
                relayed.pop()
        max_seq = self._keys[-1][0]
        self.sent["beat"] += 1
        return BeatMessage(
            self._token,
            self._seq,
            beat,
            self._age(now),
            self._digest,
            n,
            max_seq,
            alive,
            tuple(relayed),
        )

    # ------------------------------------------------------------------ timers
    def _on_tick(self, now: float) -> list[Message]:
        board = self._board
        if board is None:
            return self._handle_tick(now)
        board.flush(self)
        try:
            return self._handle_tick(now)
        finally:
            board.touch(self._row)

    def _handle_tick(self, now: float) -> list[Message]:
        out: list[Message] = []
        if self._seq is None:
            if not self._deferred and now >= self._claim_at:
                out.extend(self._claim(now))
            return out
        due = self._repair_deadline()
        if due is not None and now >= due:
            self._repair_from = None
            if self._heard_equal < self._p_k:
                out.extend(self._full(now))
            self._heard_equal = 0
        if (
            not self._settled
            and self._repair_from is None
            and now >= self._last_change + self._p_settle
        ):
            self._settle(now)
        if self._first_settled is None and now >= self._claimed_at + self._p_beat_start:
            self._start_beating(now)
        if self._next_beat is not None and now >= self._next_beat:
            # a lease window closes at a heartbeat at least half a period after the last
            # one closed (one timer, not two: windows last 0.45-1.1 beat periods)
            if self._next_rotate is not None and now >= self._next_rotate:
                self._rotate(now)
            out.append(self._beat_msg(now))
            self._next_beat = now + self._p_beat * self._rng.uniform(0.9, 1.1)
        return out

    def _settle(self, now: float) -> None:
        self._settled = True
        if self._first_settled is None:
            self._start_beating(now)

    def _start_beating(self, now: float) -> None:
        self._first_settled = now
        self._next_beat = now + self._p_beat * self._rng.random()
        self._next_rotate = now + 0.5 * self._p_beat

    def _rotate(self, now: float) -> None:
        self._next_rotate = now + 0.5 * self._p_beat
        d = self._direct_cur
        relay = self._relay_cur
        window: tuple[int, ...]
        if not relay:
            window = (d,)
        elif len(relay) == 1:  # everybody within two hops: the usual case
            v = d | relay[0]
            window = (d,) if v == d else (d, v)
        else:
            levels = [d, *(d | v for v in relay)]
            while len(levels) > 1 and levels[-1] == levels[-2]:
                levels.pop()
            window = tuple(levels)
        self._windows.append(window)
        self._since += 1
        self._held |= window[-1]
        if len(window) > self._deep:
            self._deep = len(window)
        self._direct_prev = d
        self._relay_prev = self._relay_cur
        self._direct_cur = 0
        self._relay_cur = []
        while len(self._windows) > self._p_lease:
            self._windows.popleft()
        if len(self._windows) == self._p_lease:
            union = union_levels(self._windows)
            own = 1 << self._ranks()[self._token]
            full = (1 << len(self._keys)) - 1
            dead = full & ~hold_mask(union, self._p_hops, own) & ~own
            if self._since < self._p_lease + 2 * max(0, self._deep - 2):
                # news from d hops away takes up to two windows a hop to arrive after a
                # change of the view: who was not held since then may still be on its way
                dead &= self._held
            if dead:
                if self._board is not None:
                    self._board.flush_beats(self)
                victims = [self._keys[r][1] for r in range(len(self._keys)) if (dead >> r) & 1]
                for t in victims:
                    self._remove(t, self._members[t], now)
        # forget very old tombstones (a left drone never returns; 10 TTLs is plenty)
        if len(self._dead) > 4 * len(self._keys) + 64:
            horizon = now - 10 * self._p_ttl
            for t in [t for t, at in self._dead_at.items() if at < horizon]:
                self._dead.pop(t, None)
                self._dead_at.pop(t, None)

    # ------------------------------------------------------------------ reception
    def _on_message(self, msg: Message, now: float) -> list[Message]:
        board = self._board
        if board is None:
            return self._handle_message(msg, now)
        board.flush(self)
        try:
            return self._handle_message(msg, now)
        finally:
            board.touch(self._row)

    def _handle_message(self, msg: Message, now: float) -> list[Message]:
        if isinstance(msg, (ClaimMessage, FullMessage, BeatMessage)):
            if msg.token == self._token:
                return []  # our own datagram looped back (or a 2^-64 token collision)
            self._note_group(msg, now)
        if isinstance(msg, LeaveMessage):
            if msg.token != self._token:
                if msg.token in self._members:
                    self._remove(msg.token, LEFT_BEAT, now)
                else:
                    self._bury(msg.token, LEFT_BEAT, now)
            return []
        if self._seq is None:
            # Not claimed yet: remember what we hear so the claim starts from it.
            if isinstance(msg, FullMessage):
                for t, s, b in msg.entries:
                    self._learn_quiet(t, s, b)
            elif isinstance(msg, (ClaimMessage, BeatMessage)):
                self._learn_quiet(msg.token, msg.seq, msg.beat)
            if self._group_max is not None and not self._deferred:
                return self._claim(now)
            return []
        if isinstance(msg, (ClaimMessage, FullMessage, BeatMessage)):
            self._learn(msg.token, msg.seq, msg.beat, now)
            if self._first_settled is not None and msg.token in self._members:
                r = self._ranks().get(msg.token)
                if r is not None:
                    self._direct_cur |= 1 << r
        if isinstance(msg, FullMessage):
            self._merge_full(msg, now)
        elif isinstance(msg, BeatMessage):
            if msg.digest == self._digest and msg.count == len(self._keys):
                if self._first_settled is not None:
                    levels = (msg.alive, *msg.relayed)
                    or_levels(self._relay_cur, levels, self._p_hops - 1)
            else:
                self._mismatch(now)
        return self._rekey_if_needed(now)

    def _on_messages(self, messages: list[Message], now: float) -> list[Message]:
        """Messages received together.  A run of CLAIMs of the initial cohort (none from a
        settled fleet) before this drone beats is merged at once - the same result as one
        :meth:`_on_message` each: the new keys are added together and the view changes
        once at this instant; anything else goes one by one."""
        fast = self._first_settled is None and (self._seq is not None or self._group_max is None)
        if fast:
            horizon = (now - self._boot) + self._p_delay
            for m in messages:
                if type(m) is not ClaimMessage or m.settled_age_s > horizon:
                    fast = False
                    break
        if not fast:
            return self._one_by_one(messages, now)
        board = self._board
        if board is not None:
            board.flush(self)
        try:
            claims: list[ClaimMessage] = messages  # type: ignore[assignment]
            if self._seq is None:  # _learn_quiet of each, the keys sorted once
                members, seqs, dead, own = self._members, self._seqs, self._dead, self._token
                new: list[tuple[int, int]] = []
                digest = self._digest
                for m in claims:
                    t = m.token
                    if t == own or t in members or m.beat <= dead.get(t, -1):
                        continue
                    members[t] = m.beat
                    seqs[t] = m.seq
                    new.append((m.seq, t))
                    digest ^= _key_hash_cached(m.seq, t)
                if new:
                    _insert_sorted(self._keys, new)
                    self._digest = digest
                return []
            self._learn_many([(m.token, m.seq, m.beat) for m in claims], now)
            return self._rekey_if_needed(now)
        finally:
            if board is not None:
                board.touch(self._row)

    def _one_by_one(self, messages: list[Message], now: float) -> list[Message]:
        """One :meth:`_on_message` each, but for a FULL's later part that changes nothing
        but its sender's counter and "heard directly" bit (:meth:`_equal_part`)."""
        out: list[Message] = []
        board = self._board
        flushed = False
        for m in messages:
            if type(m) is FullMessage and m.part != 0:
                if board is not None and not flushed:
                    board.flush(self)  # as _on_message does first (then nothing is pending)
                    flushed = True
                if self._equal_part(m, now):
                    continue
            out += self._on_message(m, now)
        if flushed and board is not None:
            board.touch(self._row)
        return out

    def _equal_part(self, msg: FullMessage, now: float) -> bool:
        """Handle ``msg``, a FULL's part other than the first, when :meth:`_on_message`
        would only raise its sender's counter and set its "heard directly" bit: our view
        has its digest and count (its entries are skipped), it has no tombstones (the last
        parts carry them), it comes from a member that is not us, we have claimed, and
        neither :meth:`_note_group` nor :meth:`_rekey_if_needed` can act on it (only the
        first part counts as an equal view heard).  Returns whether it was handled.

        At 1000 drones the boot's FULL repairs travel in 13 parts each, and about 100 000
        of the ~170 000 copies of parts in the first second are such parts."""
        t = msg.token
        b = self._members.get(t)
        if (
            b is None
            or t == self._token
            or msg.tombstones
            or self._seq is None
            or msg.digest != self._digest
            or msg.members != len(self._keys)
            or msg.settled_age_s > (now - self._boot) + self._p_delay
            or (self._claimed_blind and self._group_max is not None)
        ):
            return False
        if msg.beat > b:
            self._members[t] = msg.beat
        if self._first_settled is not None:
            r = self._ranks().get(t)
            if r is not None:
                self._direct_cur |= 1 << r
        return True

    def _learn_quiet(self, token: int, seq: int, beat: int) -> None:
        """Pre-claim learning: no timers, no settling (the view is not ours yet)."""
        if token == self._token or token in self._members:
            return
        if beat <= self._dead.get(token, -1):
            return
        self._members[token] = beat
        self._seqs[token] = seq
        bisect.insort(self._keys, (seq, token))
        self._digest ^= key_hash(seq, token)

    def _merge_full(self, msg: FullMessage, now: float) -> None:
        board = self._board
        before = self._version
        if not (msg.digest == self._digest and msg.members == len(self._keys)):
            if board is None:
                self._learn_many(msg.entries, now)
            else:  # the counters of known members in bulk, the rest one by one
                self._learn_many(board.merge_full_beats(self, msg), now)
        if board is not None and msg.tombstones:
            board.flush_beats(self)  # the tombstones below read the counters
        for t, b in msg.tombstones:
            if t == self._token:
                if b >= self._beat:
                    self._mismatch(now)  # we are believed dead: refute with a newer beat
                continue
            m = self._members.get(t)
            if m is not None:
                if m <= b:
                    self._remove(t, b, now)
            else:
                self._bury(t, b, now)
        if msg.digest == self._digest:
            if msg.part != 0:
                return  # a view in parts counts once as an equal view heard: its first part
            if self._version != before:
                self._heard_equal = 1
            else:
                self._heard_equal += 1
            if self._heard_equal >= self._p_k:
                self._repair_from = None  # suppressed: somebody already said it
        else:
            self._mismatch(now)

    def _note_group(self, msg: ClaimMessage | FullMessage | BeatMessage, now: float) -> None:
        """Detect a fleet that was settled before we booted (we are then a joiner)."""
        if msg.settled_age_s <= (now - self._boot) + self._p_delay:
            return
        if isinstance(msg, FullMessage):
            seqs = [s for t, s, _ in msg.entries if t != self._token]
            top = max(seqs) if seqs else msg.seq
        elif isinstance(msg, BeatMessage):
            top = msg.max_seq
        else:
            top = msg.seq
        if self._group_max is None or top > self._group_max:
            self._group_max = top

    def _rekey_if_needed(self, now: float) -> list[Message]:
        """A drone that claimed before hearing a pre-existing fleet re-claims as a joiner:
        it announces the departure of its first token and claims last place anew."""
        if not self._claimed_blind or self._group_max is None or self._seq is None:
            return []
        if self._seq > self._group_max:
            self._claimed_blind = False
            return []
        old = LeaveMessage(self._token, self._seq, self._stamp())
        self.sent["leave"] += 1
        seq, token = self._seq, self._token
        del self._members[token]
        del self._seqs[token]
        del self._keys[bisect.bisect_left(self._keys, (seq, token))]
        self._digest ^= key_hash(seq, token)
        self._bury(token, LEFT_BEAT, now)
        self._token = self._rng.getrandbits(64)
        self._seq = None
        return [old, *self._claim(now)]

    def _on_leave(self, now: float) -> list[Message]:
        if self._board is not None:
            self._board.flush(self)
            self._board.touch(self._row)
        if self._seq is None:
            return []
        self.sent["leave"] += 1
        return [LeaveMessage(self._token, self._seq, self._stamp())]


# ------------------------------------------------------------------ bulk reception

#: beat records kept for copies in flight (ring; a stale tag is refused); the compiled
#: board (encircle.protocol._board) has the same constant
_REC_CAP = 1 << 14


_FullColumns = tuple[
    FullMessage,
    int,
    NDArray[np.intp],
    NDArray[np.int64],
    frozenset[int],
    set[int],
    dict[int, Entry] | None,
]


def _seen(a: GossipRankAgent) -> tuple[int, int, int, bool, bool, bool]:
    """What :class:`BeatBoard` keeps of an agent's view and flags."""
    return (
        a._token,
        a._digest,
        len(a._keys),
        a._seq is not None and not a._left,
        a._first_settled is not None,
        a._claimed_blind,
    )


class BeatBoard:
    """Bulk reception of gossip-rank BEATs by many agents of one host (the simulator).

    A BEAT whose digest and count equal the receiver's view changes nothing the protocol
    can see at once: it only raises the sender's heartbeat counter in the receiver's
    table, sets the sender's "heard directly" bit and ORs the sender's ``alive`` bitset
    and relayed hop levels into the receiver's current window (and, for a message from
    an older fleet, raises the largest join sequence the receiver knows of).
    :meth:`eligible` tests that condition for many (receiver, BEAT) copies at once and
    :meth:`apply` records those effects in numpy arrays; each agent applies them at the
    start of its next event (:meth:`flush`, called by the agent itself) and its heartbeat
    counters when it next reads them (:meth:`flush_beats`), so every agent goes through
    exactly the states the per-datagram path gives it.  Equal digests and counts are
    taken as equal views (the protocol's own assumption; a 64-bit hash collision is the
    exception).

    Rows are the host's indices (e.g. the medium's node rows); :meth:`attach` an agent to
    a row, :meth:`record` every BEAT when it is sent (its tag goes with the copies).
    """

    def __init__(self) -> None:
        from encircle.protocol import _board

        _board.warm()  # the compiled apply (a host of many agents: the simulator)
        self._agents: list[GossipRankAgent | None] = []
        self._dirty: set[int] = set()
        self._seen: dict[int, tuple[int, int, int, bool, bool, bool]] = {}  # row -> _seen()
        self._cap = 0
        self._w = 1  # 64-bit words per bitset
        z = np.zeros
        self.token = z(0, dtype=np.uint64)
        self.digest = z(0, dtype=np.uint64)
        self.count = z(0, dtype=np.int64)
        self.ready = z(0, dtype=bool)  # attached, claimed, not left
        self.beating = z(0, dtype=bool)
        self.blind = z(0, dtype=bool)
        self.boot = z(0)
        self.slack = z(0)
        # [receiver, level, word] pending ORs of the senders' levels: 0 their alive bits,
        # 1 + j their relayed level j; ``_lv`` relayed levels (the most any recorded BEAT
        # carried; a level beyond a BEAT's last holds its last)
        self._lv = 0
        self._alive = z((0, 1, 1), dtype=np.uint64)
        self._direct = z((0, 1), dtype=np.uint64)
        self._has_bits = z(0, dtype=bool)
        self._full = z(0, dtype=bool)  # the pending alive bits hold the whole view
        self._whole = z(0, dtype=bool)  # so do the pending relayed levels
        self._beats = z((0, 0), dtype=np.int64)  # [receiver, sender row] pending max beat
        self._has_beats = z(0, dtype=bool)
        self._col_token = z(0, dtype=np.uint64)  # sender row -> token its column is for
        self._col_of: dict[int, int] = {}  # token -> the column that is for it
        self._col_gen = 0  # bumps whenever _col_of changes
        #: id(FULL) -> (the FULL, _col_gen, columns, beats, its tokens, tokens without
        #: a column, token -> entry; None when a token repeats)
        self._full_cols: dict[int, _FullColumns] = {}
        self._gmax = z(0, dtype=np.int64)
        self._next_rec = 0
        self._rec_id = np.full(_REC_CAP, -1, dtype=np.int64)
        self._rec_token = z(_REC_CAP, dtype=np.uint64)
        self._rec_digest = z(_REC_CAP, dtype=np.uint64)
        self._rec_count = z(_REC_CAP, dtype=np.int64)
        self._rec_age = z(_REC_CAP)
        self._rec_top = z(_REC_CAP, dtype=np.int64)
        self._rec_rank = z(_REC_CAP, dtype=np.int64)
        self._rec_beat = z(_REC_CAP, dtype=np.int64)
        self._rec_sender = z(_REC_CAP, dtype=np.int64)
        self._rec_alive = z((_REC_CAP, 1, 1), dtype=np.uint64)  # [record, level, word]
        #: copies applied in bulk (the host's per-datagram counters are not incremented)
        self.bulk_delivered = 0

    # ---------------------------------------------------------------- membership
    def _grow(self, rows: int) -> None:
        if rows <= self._cap:
            return
        cap = max(8, 2 * self._cap, rows)
        old = self._cap

        def grow(a: NDArray[Any], fill: object = 0) -> NDArray[Any]:
            out = np.full((cap, *a.shape[1:]), fill, dtype=a.dtype)
            out[:old] = a
            return out

        self.token, self.digest, self.count = grow(self.token), grow(self.digest), grow(self.count)
        self.ready, self.beating, self.blind = (
            grow(self.ready),
            grow(self.beating),
            grow(self.blind),
        )
        self.boot, self.slack = grow(self.boot), grow(self.slack)
        self._alive, self._direct = grow(self._alive), grow(self._direct)
        self._has_bits, self._has_beats = grow(self._has_bits), grow(self._has_beats)
        self._full, self._whole = grow(self._full), grow(self._whole)
        self._col_token, self._gmax = grow(self._col_token), grow(self._gmax, -1)
        beats = np.zeros((cap, cap), dtype=np.int64)
        beats[:old, :old] = self._beats
        self._beats = beats
        self._agents.extend([None] * (cap - len(self._agents)))
        self._cap = cap

    def _widen(self, count: int) -> None:
        words = (count + 63) // 64
        if words <= self._w:
            return
        w = max(words, 2 * self._w)
        for name in ("_alive", "_direct", "_rec_alive"):
            a = getattr(self, name)
            b = np.zeros((*a.shape[:-1], w), dtype=np.uint64)
            b[..., : a.shape[-1]] = a
            setattr(self, name, b)
        self._w = w

    def _deepen(self, levels: int) -> None:
        """Room for ``levels`` relayed levels; a new level repeats the last one (the
        alive bits where there was none), as a level beyond a BEAT's last does."""
        if levels <= self._lv:
            return
        extra = levels - self._lv
        for name in ("_alive", "_rec_alive"):
            a = getattr(self, name)
            setattr(self, name, np.concatenate([a, np.repeat(a[:, -1:], extra, axis=1)], axis=1))
        self._lv = levels

    def attach(self, agent: GossipRankAgent, row: int) -> None:
        """Let ``agent`` (at host row ``row``) receive BEATs in bulk."""
        self._grow(row + 1)
        if agent._board is not None:
            raise ValueError("agent already attached to a board")
        agent._board, agent._row = self, row
        self._agents[row] = agent
        self._set_column(row, agent.token)
        self._sync_row(row, agent)

    def _set_column(self, row: int, token: int) -> None:
        """Column ``row`` now holds the pending heartbeat counters of ``token``."""
        old = int(self._col_token[row])
        if self._col_of.get(old) == row:
            del self._col_of[old]
        self._col_token[row] = np.uint64(token)
        self._col_of[token] = row
        self._col_gen += 1

    def touch(self, row: int) -> None:
        """The agent at ``row`` ran an event: re-read its view before the next bulk test."""
        self._dirty.add(row)

    def _sync_row(self, row: int, a: GossipRankAgent) -> None:
        self._seen[row] = _seen(a)
        tok = np.uint64(a._token)
        if tok != self._col_token[row]:
            self._flush_column(row)
            self._set_column(row, a._token)
        self.token[row] = tok
        self.digest[row] = np.uint64(a._digest)
        n = len(a._keys)
        self.count[row] = n
        self._widen(n)
        self.ready[row] = a._seq is not None and not a._left
        self.beating[row] = a._first_settled is not None
        self.blind[row] = a._claimed_blind
        self.boot[row] = a._boot
        self.slack[row] = a._p_delay

    def _sync(self) -> None:
        """Re-read the views of the agents that ran an event (one array write per field)."""
        if not self._dirty:
            return
        agents = self._agents
        seen = self._seen
        rows: list[int] = []
        live: list[GossipRankAgent] = []
        for row in sorted(self._dirty):
            a = agents[row]
            if a is None:
                continue
            now_seen = _seen(a)
            if seen.get(row) == now_seen:
                continue  # nothing the board keeps changed (e.g. it sent a BEAT)
            seen[row] = now_seen
            if np.uint64(a._token) != self._col_token[row]:
                self._flush_column(row)
                self._set_column(row, a._token)
            rows.append(row)
            live.append(a)
        self._dirty.clear()
        if not rows:
            return
        idx = np.array(rows, dtype=np.intp)
        counts = [len(a._keys) for a in live]
        self._widen(max(counts))
        self.token[idx] = np.array([a._token for a in live], dtype=np.uint64)
        self.digest[idx] = np.array([a._digest for a in live], dtype=np.uint64)
        self.count[idx] = counts
        self.ready[idx] = [a._seq is not None and not a._left for a in live]
        self.beating[idx] = [a._first_settled is not None for a in live]
        self.blind[idx] = [a._claimed_blind for a in live]
        self.boot[idx] = [a._boot for a in live]
        self.slack[idx] = [a._p_delay for a in live]

    # ---------------------------------------------------------------- sending
    def record(self, msg: BeatMessage, sender_row: int) -> int:
        """Register a BEAT about to be broadcast by the agent at ``sender_row``; returns
        the tag of its copies (-1: the sender's view no longer matches the message, so its
        copies take the per-datagram path)."""
        a = self._agents[sender_row] if sender_row < self._cap else None
        if (
            a is None
            or a._token != msg.token
            or a._seq != msg.seq
            or a._digest != msg.digest
            or len(a._keys) != msg.count
        ):
            return -1
        self._widen(msg.count)
        rid = self._next_rec
        self._next_rec += 1
        i = rid % _REC_CAP
        self._rec_id[i] = rid
        self._rec_token[i] = np.uint64(msg.token)
        self._rec_digest[i] = np.uint64(msg.digest)
        self._rec_count[i] = msg.count
        self._rec_age[i] = msg.settled_age_s
        self._rec_top[i] = msg.max_seq
        self._rec_rank[i] = bisect.bisect_left(a._keys, (a._seq, a._token))
        self._rec_beat[i] = msg.beat
        self._rec_sender[i] = sender_row
        m = len(msg.relayed)
        if m > self._lv:
            self._deepen(m)
        size = 8 * self._w
        data = msg.alive.to_bytes(size, "little")
        if m:
            data += b"".join(v.to_bytes(size, "little") for v in msg.relayed)
        levels = np.frombuffer(data, dtype="<u8").reshape(m + 1, self._w)
        rec = self._rec_alive[i]
        rec[: m + 1] = levels
        if m < self._lv:
            rec[m + 1 :] = levels[m]
        return rid

    # ---------------------------------------------------------------- reception
    def eligible(
        self,
        receivers: NDArray[np.int64],
        tags: NDArray[np.int64],
        times: NDArray[np.float64],
    ) -> NDArray[np.bool_]:
        """(K,) mask of the copies (receiver row, tag, arrival time s) that :meth:`apply`
        may take: the receiver is attached, claimed and not left, its view has the BEAT's
        digest and count, the BEAT is not its own and does not make it re-claim."""
        self._sync()
        from encircle.protocol._board import beat_eligible

        # contiguous, as warm() compiles it (a window's columns can be strided views)
        return beat_eligible(
            np.ascontiguousarray(receivers, dtype=np.int64),
            np.ascontiguousarray(tags, dtype=np.int64),
            np.ascontiguousarray(times, dtype=np.float64),
            self._cap,
            (self._rec_id, self._rec_digest, self._rec_count, self._rec_token, self._rec_age),
            (self.ready, self.digest, self.count, self.token, self.boot, self.slack, self.blind),
        )

    def apply(
        self,
        receivers: NDArray[np.int64],
        tags: NDArray[np.int64],
        times: NDArray[np.float64],
    ) -> None:
        """Record the effect of copies that :meth:`eligible` accepted (in time order, with
        no other event of their receivers in between)."""
        r = np.ascontiguousarray(receivers, dtype=np.int64)  # as warm() compiles it
        if not r.size:
            return
        # one compiled pass (encircle.protocol._board): every effect is a maximum or an OR
        from encircle.protocol._board import beat_apply

        beat_apply(
            r,
            np.asarray(tags, dtype=np.int64) % _REC_CAP,
            np.ascontiguousarray(times, dtype=np.float64),
            self._beats,
            (
                self._rec_sender,
                self._rec_beat,
                self._rec_rank,
                self._rec_age,
                self._rec_top,
                self._rec_alive,
            ),
            (self.beating, self.count, self.boot, self.slack),
            (
                self._has_beats,
                self._has_bits,
                self._direct,
                self._alive,
                self._full,
                self._whole,
                self._gmax,
            ),
            self._lv,
        )
        self.bulk_delivered += int(r.size)

    def flush(self, agent: GossipRankAgent) -> None:
        """Apply the pending bits and join sequence of ``agent`` (before its next event)."""
        row = agent._row
        if self._has_bits[row]:
            pending = self._alive[row]
            if not self._lv or self._full[row]:  # whole alive bits: so is every level above
                levels = [int.from_bytes(pending[0].tobytes(), "little")]
            elif self._whole[row]:
                levels = [
                    int.from_bytes(pending[0].tobytes(), "little"),
                    (1 << int(self.count[row])) - 1,
                ]
            else:
                raw, size = pending.tobytes(), 8 * self._w
                levels = [
                    int.from_bytes(raw[k : k + size], "little") for k in range(0, len(raw), size)
                ]
            or_levels(agent._relay_cur, levels, agent._p_hops - 1)
            agent._direct_cur |= int.from_bytes(self._direct[row].tobytes(), "little")
            self._alive[row] = 0
            self._direct[row] = 0
            self._has_bits[row] = False
            self._full[row] = self._whole[row] = False
        g = int(self._gmax[row])
        if g >= 0:
            if agent._group_max is None or g > agent._group_max:
                agent._group_max = g
            self._gmax[row] = -1

    def flush_beats(self, agent: GossipRankAgent) -> None:
        """Apply the pending heartbeat counters of ``agent`` (before it reads them)."""
        row = agent._row
        if not self._has_beats[row]:
            return
        line = self._beats[row]
        members = agent._members
        cols = np.flatnonzero(line)
        tokens = self._col_token[cols].tolist()
        for t, beat in zip(tokens, line[cols].tolist(), strict=True):
            m = members.get(t)
            if m is not None and beat > m:
                members[t] = beat
        line[cols] = 0
        self._has_beats[row] = False

    def merge_full_beats(self, agent: GossipRankAgent, msg: FullMessage) -> list[Entry]:
        """The heartbeat counters of a FULL's entries for ``agent``, in bulk: recorded as
        pending maxima (like a BEAT's, applied when the agent reads them), except its
        own; returns the entries the agent must still learn one by one - those of
        tokens that are not its members (new keys) or that no column is for, in any
        order (new keys are sorted into the view and hashed into the digest together).

        The same effect as :meth:`GossipRankAgent._learn_many` of every entry: raising a
        counter commutes with everything but reading it, and every reader flushes.  A
        FULL that names a token twice is returned whole (learnt entry by entry)."""
        key = id(msg)
        cached = self._full_cols.get(key)
        if cached is None or cached[0] is not msg or cached[1] != self._col_gen:
            col_of = self._col_of
            found = [col_of.get(e[0], -1) for e in msg.entries]
            cols = np.array(found, dtype=np.intp).reshape(len(found))
            beats = np.array([e[2] for e in msg.entries], dtype=np.int64).reshape(len(found))
            has = cols >= 0
            loose = {e[0] for e, c in zip(msg.entries, found, strict=True) if c < 0}
            if len(self._full_cols) >= 64:
                self._full_cols.clear()
            tokens = frozenset(e[0] for e in msg.entries)
            by_token = {e[0]: e for e in msg.entries} if len(tokens) == len(found) else None
            cached = (msg, self._col_gen, cols[has], beats[has], tokens, loose, by_token)
            self._full_cols[key] = cached
        _, _, cols, beats, tokens, loose, by_token = cached
        if by_token is None:
            return list(msg.entries)
        row = agent._row
        if cols.size:
            line = self._beats[row]
            own = line[row]
            cur = line[cols]
            np.maximum(cur, beats, out=cur)
            line[cols] = cur
            line[row] = own  # never the agent's own counter
            self._has_beats[row] = True
        fresh = tokens.difference(agent._members)
        if loose:
            fresh |= loose
        return [by_token[t] for t in fresh]

    def _flush_column(self, col: int) -> None:
        """The sender at ``col`` changes token: apply what is pending for the old one."""
        column = self._beats[:, col]
        rows = np.flatnonzero(column)
        if not rows.size:
            return
        tok = int(self._col_token[col])
        for r, beat in zip(rows.tolist(), column[rows].tolist(), strict=True):
            a = self._agents[r]
            if a is not None:
                m = a._members.get(tok)
                if m is not None and beat > m:
                    a._members[tok] = beat
        column[rows] = 0


# ------------------------------------------------------------------ bulk boot claims

#: the most drones a :class:`ClaimBoard` takes (its (rows, drones) bool matrix: 16 MiB)
CLAIM_BOARD_MAX = 4096


class ClaimBoard:
    """Bulk reception of the first CLAIMs of a fleet that boots together (the simulator).

    At boot every drone of the initial cohort claims ``(0, token)`` once, and each drone
    hears about N claims before it hears anything else: the per-datagram path learns them
    one at a time (a membership test, two dict inserts, a sorted insert and a hash each,
    per receiver: N² facts).  Until a drone hears anything but such a CLAIM, beats, or
    changes its token, its view is exactly the set of cohort keys it has heard (plus its
    own once claimed).  The board keeps that set as a row of a (rows, N) bool matrix whose
    columns are the cohort's keys in sorted order, and takes a poll's CLAIM copies for
    every such receiver at once: new keys are found in numpy, the digest XORs are
    reduced per receiver in numpy, and each receiver's agent gets its new members by
    C-level dict updates and its sorted view rebuilt from its row, then one
    ``_changed`` (once claimed) - the state that :meth:`GossipRankAgent._on_messages`'
    fast path (or one ``_on_message`` per CLAIM) gives it.

    Lifecycle: :meth:`attach` the cohort's agents (before any is claimed), then
    :meth:`record` every CLAIM when it is sent (its tag goes with the copies: ``-2 - i``
    for cohort key ``i``); a host asks :meth:`take` which copies of a poll the board may
    take (every live copy of their receiver must be a cohort CLAIM), :meth:`apply` them
    and :meth:`materialise` each receiver, in the order the per-datagram path would
    deliver to it.  :meth:`quit` a receiver that gets anything through the per-datagram
    path: it never comes back.  A cohort larger than :data:`CLAIM_BOARD_MAX` is not
    taken (:attr:`active` is False).
    """

    def __init__(self) -> None:
        self._open = True
        self._attached: list[tuple[int, GossipRankAgent]] = []
        self.active = False
        self._agents: list[GossipRankAgent | None] = []
        self._mode = np.zeros(0, dtype=bool)  # row -> in claim mode
        self._own = np.zeros(0, dtype=np.int64)  # row -> its cohort key (column)
        self._own_token: list[int] = []
        self._count = np.zeros(0, dtype=np.int64)  # row -> keys set in its row
        self._known = np.zeros((0, 0), dtype=bool)  # [row, column]
        self._col_of: dict[int, int] = {}  # token -> column
        self._tok = np.zeros(0, dtype=object)  # column -> token (Python int)
        self._key = np.zeros(0, dtype=object)  # column -> (0, token)
        self._hash = np.zeros(0, dtype=np.uint64)  # column -> key_hash(0, token)
        self._beat = np.zeros(0, dtype=np.int64)  # column -> its CLAIM's beat (-1: none yet)
        self._beat_obj = np.zeros(0, dtype=object)
        # the last apply: the new keys' tokens and beats, and per receiver its (first,
        # end) into them and its index among the receivers
        self._new_tokens: list[int] = []
        self._new_beats: list[int] = []
        self._span: dict[int, tuple[int, int, int]] = {}
        self._digests: list[int] = []  # the last apply, per receiver: XOR of its new keys
        #: copies taken in bulk
        self.bulk_delivered = 0

    def attach(self, agent: GossipRankAgent, row: int) -> None:
        """Count ``agent`` (at host row ``row``) in the cohort, if it has not claimed yet
        and no CLAIM was recorded yet (the cohort is then closed)."""
        if self._open and agent._seq is None and not agent._members:
            self._attached.append((row, agent))

    def _close(self) -> None:
        self._open = False
        cohort = self._attached
        self._attached = []
        tokens = sorted(a._token for _, a in cohort)
        if not cohort or len(cohort) > CLAIM_BOARD_MAX or len(set(tokens)) != len(tokens):
            return
        m = len(tokens)
        rows = 1 + max(r for r, _ in cohort)
        self._col_of = {t: i for i, t in enumerate(tokens)}
        self._tok = np.empty(m, dtype=object)
        self._tok[:] = tokens
        self._key = np.empty(m, dtype=object)
        for i, t in enumerate(tokens):  # element by element: a list of pairs would be 2-D
            self._key[i] = (0, t)
        self._hash = np.array([key_hash(0, t) for t in tokens], dtype=np.uint64)
        self._beat = np.full(m, -1, dtype=np.int64)
        self._beat_obj = np.empty(m, dtype=object)
        self._agents = [None] * rows
        self._own = np.full(rows, -1, dtype=np.int64)
        self._own_token = [-1] * rows
        self._mode = np.zeros(rows, dtype=bool)
        self._count = np.zeros(rows, dtype=np.int64)
        self._known = np.zeros((rows, m), dtype=bool)
        for r, a in cohort:
            self._agents[r] = a
            self._own[r] = self._col_of[a._token]
            self._own_token[r] = a._token
            self._mode[r] = True
        self.active = True

    def record(self, msg: ClaimMessage, sender_row: int) -> int:
        """Register a CLAIM about to be broadcast from ``sender_row``; returns the tag of
        its copies (``-2 - column`` for a cohort member's first claim, -1 otherwise)."""
        if self._open:
            self._close()
        if not self.active or not 0 <= sender_row < len(self._agents):
            return -1
        col = self._col_of.get(msg.token, -1)
        if col < 0 or col != self._own[sender_row] or msg.seq != 0 or msg.settled_age_s:
            return -1
        b = int(self._beat[col])
        if b < 0:
            self._beat[col] = msg.beat
            self._beat_obj[col] = msg.beat
        elif b != msg.beat:
            return -1
        return -2 - col

    def quit(self, row: int) -> None:
        """The agent at ``row`` got something through the per-datagram path: its view
        is no longer the board's row."""
        if 0 <= row < self._mode.size:
            self._mode[row] = False

    def _fits(self, row: int) -> bool:
        """Whether the agent at ``row`` is still in claim mode (checked before each take:
        its view is its row, and a CLAIM would take the fast path)."""
        a = self._agents[row]
        if a is None or not self._mode[row]:
            return False
        own = int(self._own[row])
        if a._seq is not None and not self._known[row, own]:
            self._known[row, own] = True  # it claimed (a tick): its own key is in its view
            self._count[row] += 1
        ok = (
            not a._left
            and a._first_settled is None
            and a._group_max is None
            and a._token == self._own_token[row]
            and not a._dead
            and len(a._members) == self._count[row]
            and len(a._keys) == self._count[row]
        )
        if not ok:
            self._mode[row] = False
        return ok

    def take(
        self, receivers: NDArray[np.int64], tags: NDArray[np.int64], live: NDArray[np.bool_]
    ) -> NDArray[np.bool_]:
        """(K,) mask of the copies of a poll (receiver row, tag, receiver live) the board
        takes: all live copies of receivers whose every live copy is a cohort CLAIM and
        whose agent is in claim mode."""
        r = np.asarray(receivers, dtype=np.int64)
        g = np.asarray(tags, dtype=np.int64)
        if not self.active:
            return np.zeros(r.size, dtype=bool)
        claim = live & (g <= -2) & (r < self._mode.size)
        if not claim.any():
            if not self._mode.any():
                self.active = False  # nobody left in claim mode: the board is done
            return claim
        claim &= self._mode[np.where(claim, r, 0)]
        other = live & ~claim
        if other.any():
            claim &= ~np.isin(r, r[other])
        if claim.any():
            rows = np.unique(r[claim])
            bad = [row for row in rows.tolist() if not self._fits(row)]
            if bad:
                claim &= ~np.isin(r, np.array(bad, dtype=np.int64))
        return np.asarray(claim)

    def apply(self, receivers: NDArray[np.int64], tags: NDArray[np.int64]) -> list[tuple[int, int]]:
        """Record the copies that :meth:`take` accepted; returns their receivers (sorted)
        with the number of copies each, each to :meth:`materialise` (in the host's
        delivery order)."""
        r = np.asarray(receivers, dtype=np.int64)
        self._span = {}
        if not r.size:
            return []
        self.bulk_delivered += int(r.size)
        cols = -2 - np.asarray(tags, dtype=np.int64)
        m = self._known.shape[1]
        mine = cols == self._own[r]  # its own CLAIM looped back: ignored, as by the agent
        flat = np.unique((r * m + cols)[~mine])  # by receiver, then column: the key order
        known = self._known.reshape(-1)
        new = flat[~known[flat]]
        known[new] = True
        nr, nc = new // m, new % m
        rows, first, counts = np.unique(nr, return_index=True, return_counts=True)
        self._count[rows] += counts
        self._new_tokens = self._tok[nc].tolist()  # Python ints, sliced per receiver
        self._new_beats = self._beat_obj[nc].tolist()
        self._digests = np.bitwise_xor.reduceat(self._hash[nc], first).tolist() if nc.size else []
        self._span = {
            row: (int(a), int(a + c), k)
            for k, (row, a, c) in enumerate(zip(rows.tolist(), first, counts, strict=True))
        }
        got, copies = np.unique(r, return_counts=True)
        return list(zip(got.tolist(), copies.tolist(), strict=True))

    def materialise(self, row: int, now: float) -> None:
        """Give the agent at ``row`` the keys the last :meth:`apply` found new for it."""
        a = self._agents[row]
        if a is None:
            return
        a._now = max(a._now, now)
        board = a._board
        if board is not None:  # as at every event of the agent: pending BEAT effects first
            board.flush(a)
        span = self._span.get(row)
        if span is not None:
            lo, hi, k = span
            tokens = self._new_tokens[lo:hi]
            a._members.update(zip(tokens, self._new_beats[lo:hi], strict=True))
            a._seqs.update(dict.fromkeys(tokens, 0))
            a._keys = self._key[self._known[row]].tolist()
            a._digest ^= int(self._digests[k])
            if a._seq is not None:
                a._changed(a._now)
        if board is not None:
            board.touch(row)

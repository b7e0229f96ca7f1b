"""``paper-static``: the paper's Algorithm A1 (known fleet size N) with the timeout of §3.1.

Each drone holds ``Positions[N]`` (here an int bitset) and ``myPosition``; it broadcasts
both whenever its array changed, merges received arrays by OR, and re-chooses a free
position on a conflict.  §3.1's timeout: a drone that has heard nothing for
``timeout_s`` while its array still has a false cell repeats its broadcast.

Resolutions of the pseudo-code's ambiguities (all documented in docs/protocol.md):

1. *Who re-chooses on a conflict.*  A1 lets every drone that receives its own position
   re-choose, so both conflicting drones move and the cell they vacate stays true forever
   under the OR-merge (a leaked slot: the array fills up although a slot is empty, and
   line 17 then has no free cell).  Here every message carries a random 64-bit ``nonce``
   drawn at each choice; of two drones on one position only the one with the smaller
   nonce re-chooses (equal nonces: both, as written).  Invariant: a position that was
   ever claimed stays occupied by its highest-nonce claimant, so a full array implies a
   bijection, and line 17 always finds a free cell.
2. *"if Positions[] != receivedPositions[]"* is read as "the received array has a true
   cell that ours lacks" (line 13's comment): read literally (any difference), every
   drone answers every older array and the event-driven simulation storms (over 200
   broadcasts per drone at N = 10); the merge itself is the OR of line 13.
3. *After the loop.*  A drone whose array is full broadcasts once more (line 24) and is
   settled, but keeps answering arrays that lack cells it has; otherwise a drone that
   lost the last messages would time out forever with nobody listening.
4. *Asynchrony and the mailbox.*  The paper ran one thread per drone; here each drone
   starts its loop at a uniform random offset in ``[0, start_jitter_s)`` and its loop
   runs every ``loop_s``: the messages that arrived since the last iteration are merged
   (and conflicts resolved) on arrival, and one broadcast per iteration carries the
   change - A2's mailbox structure.  With ``loop_s = 0`` every message that changes the
   array is answered at once (A1 read one message per iteration); in an event simulation
   with network delays that costs O(N) broadcasts per drone instead of the paper's 2.5
   (see docs/protocol.md for the measured figures).
"""

from __future__ import annotations

import random

from encircle.errors import ProtocolError
from encircle.protocol.base import Agent
from encircle.protocol.messages import Message, StaticMessage, bitset_to_int, int_to_bitset
from encircle.protocol.parameters import Parameter

_U64 = (1 << 64) - 1

#: The tunable parameters of :class:`PaperStaticAgent` (see
#: :mod:`encircle.protocol.parameters`).  A timeout of 0 would repeat the broadcast at the
#: same instant forever; ``loop_s = 0`` answers every message at once (documented above).
PARAMETERS: dict[str, Parameter] = {
    "timeout_s": Parameter(
        0.25,
        "§3.1 timeout: silence after which an unfinished drone rebroadcasts (s)",
        low_open=True,
    ),
    "start_jitter_s": Parameter(0.01, "spread of the loops' start after boot (s)"),
    "loop_s": Parameter(0.05, "loop period: one broadcast per iteration (0: answer at once) (s)"),
}


class PaperStaticAgent(Agent):
    """Algorithm A1 + timeout rebroadcast (known fleet size)."""

    name = "paper-static"

    def __init__(
        self,
        *,
        rng: random.Random,
        fleet_size: int | None,
        now: float = 0.0,
        timeout_s: float = 0.25,
        start_jitter_s: float = 0.01,
        loop_s: float = 0.05,
    ) -> None:
        if fleet_size is None or fleet_size < 1:
            raise ProtocolError("paper-static needs the fleet size (an integer >= 1)")
        super().__init__(rng=rng, fleet_size=fleet_size, now=now)
        self._n = int(fleet_size)
        self._full = (1 << self._n) - 1
        self._timeout = float(timeout_s)
        self._positions = 0
        self._my = rng.randrange(self._n)
        self._nonce = rng.getrandbits(64)
        self._change = True
        self._started = False
        self._start_at = self._boot + rng.uniform(0.0, start_jitter_s)
        self._last_rx = self._start_at
        self._done = False
        self._loop = float(loop_s)
        self._next_loop: float | None = None

    # ------------------------------------------------------------------ properties
    @property
    def slot(self) -> int | None:
        return self._my if self._started else None

    @property
    def fleet_size(self) -> int | None:
        return self._n

    @property
    def settled(self) -> bool:
        return self._done

    @property
    def next_deadline(self) -> float | None:
        if self._left:
            return None
        if not self._started:
            return self._start_at
        if self._next_loop is not None:
            return self._next_loop
        if self._done:
            return None
        return self._last_rx + self._timeout

    @property
    def positions(self) -> tuple[bool, ...]:
        """This drone's ``Positions[]`` array."""
        return int_to_bitset(self._positions, self._n)

    # ------------------------------------------------------------------ behaviour
    def _message(self) -> StaticMessage:
        return StaticMessage(self._my, int_to_bitset(self._positions, self._n), self._nonce)

    def _flush(self) -> list[Message]:
        """One pass of A1's loop after an event: broadcast on change / on completion."""
        if self._done and self._change:
            self._change = False
            return [self._message()]  # deviation 3: answer a drone that knows less
        if self._positions == self._full and not self._done:
            self._done = True  # loop exits; line 24 broadcasts once more
            self._change = False
            return [self._message()]
        if self._change:
            self._change = False
            return [self._message()]
        return []

    def _on_tick(self, now: float) -> list[Message]:
        if self._next_loop is not None:
            if now < self._next_loop:
                return []
            self._next_loop = None
            return self._flush()
        if not self._started:
            if now < self._start_at:
                return []
            self._started = True
            self._last_rx = now
            self._positions |= 1 << self._my  # line 6
            return self._flush()
        if not self._done and now >= self._last_rx + self._timeout:
            self._last_rx = now  # §3.1: "if change OR timeout"
            return [self._message()]
        return []

    def _on_message(self, msg: Message, now: float) -> list[Message]:
        if not isinstance(msg, StaticMessage):
            self._ignored += 1
            return []
        if len(msg.positions) != self._n:
            raise ProtocolError("array of another fleet size")
        if not self._started:
            # The drone's loop has not started; the paper's mailbox keeps the message.
            self._started = True
            self._positions |= 1 << self._my
            self._change = True
        self._last_rx = now
        received = bitset_to_int(msg.positions) | (1 << msg.position)
        if received & ~self._positions:  # line 11: the received array brings new cells
            self._positions |= received  # line 12-13 (OR merge)
            self._change = True
        elif self._done and self._positions & ~received:
            self._change = True  # deviation 3: a finished drone answers one that knows less
        if msg.position == self._my and msg.nonce >= self._nonce:  # conflict, line 16
            free = [i for i in range(self._n) if not (self._positions >> i) & 1]
            if free:
                self._my = self._rng.choice(free)  # line 17
            else:  # unreachable by the invariant above; keep the drone moving anyway
                self._my = self._rng.choice([i for i in range(self._n) if i != self._my])
            self._nonce = self._rng.getrandbits(64)
            self._positions |= 1 << self._my  # line 18
            self._change = True
            self._done = False
        elif msg.position == self._my:
            self._change = True  # we keep the position: make sure the loser hears us
        if self._loop > 0.0:
            if (self._change or self._positions == self._full) and self._next_loop is None:
                self._next_loop = now + self._loop  # broadcast at the next loop iteration
            return []
        return self._flush()

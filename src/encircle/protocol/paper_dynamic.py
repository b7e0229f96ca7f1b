"""``paper-dynamic``: the paper's Algorithms A2/A3 (unknown, changing fleet; JOIN/LEAVE/UPDATE).

A reception process fills a FIFO mailbox; the main loop (one iteration every ``loop_s``)
processes the whole mailbox with Algorithm A3, and broadcasts an UPDATE when something
changed - or, with an empty mailbox, whenever its array still has a false cell.

Resolutions of the pseudo-code's ambiguities (see docs/protocol.md):

* positions are 0-based here (the paper's are 1-based);
* A2 line 13 assigns ``change`` for every message; the OR over the batch is used (a
  change caused by the first message of a batch must still be broadcast);
* "update Positions[]" adopts the received array (resized to the larger fleet), with the
  sender's position and our own marked true: the array is the group's shared picture, so
  the *false* of a vacated cell (A2 §3.2: "false in the cell of its former position")
  propagates; a drone that sees *false* at its own position re-claims it (A3 l. 27-28);
* a newcomer (A3 l. 16-19) adopts the first multi-cell array it hears and takes the last
  cell, as §3.2 states ("positions any newly arriving drone at the last position");
* on LEAVE every drone deletes the leaver's cell (so all arrays shrink by one) and only
  drones above the leaver decrement their position (A3 l. 9-10);
* both conflicting drones re-choose, as written; the vacated cell is sent as false.

The paper assumes reliable, totally ordered delivery and no crashes; under loss or
crashes this protocol may not converge, and the runner counts that as a failure.
"""

from __future__ import annotations

import random
from collections import deque

from encircle.errors import ProtocolError
from encircle.protocol.base import Agent
from encircle.protocol.messages import DynamicMessage, DynamicType, Message
from encircle.protocol.parameters import Parameter

#: The tunable parameters of :class:`PaperDynamicAgent` (see
#: :mod:`encircle.protocol.parameters`).  A loop period of 0 would run an unfinished
#: drone's loop (and broadcast) at the same instant forever.
PARAMETERS: dict[str, Parameter] = {
    "loop_s": Parameter(
        0.02, "main-loop period: one UPDATE per iteration at most (s)", low_open=True
    ),
    "start_jitter_s": Parameter(0.05, "spread of the first loop (the JOIN) after boot (s)"),
}


class PaperDynamicAgent(Agent):
    """Algorithms A2/A3 of the paper."""

    name = "paper-dynamic"

    def __init__(
        self,
        *,
        rng: random.Random,
        fleet_size: int | None = None,
        now: float = 0.0,
        loop_s: float = 0.02,
        start_jitter_s: float = 0.05,
    ) -> None:
        super().__init__(rng=rng, fleet_size=fleet_size, now=now)
        self._loop = float(loop_s)
        self._n = 1  # A2 l. 2
        self._positions = [True]  # A2 l. 3 (the JOIN carries one true cell)
        self._my = 0  # A2 l. 4
        self._new = True  # A2 l. 7
        self._mailbox: deque[DynamicMessage] = deque()
        self._started = False
        self._next_loop = self._boot + rng.uniform(0.0, start_jitter_s)
        self._complete = False

    @property
    def slot(self) -> int | None:
        return self._my if self._started and not self._left else None

    @property
    def fleet_size(self) -> int | None:
        return self._n if self._started and not self._left else None

    @property
    def settled(self) -> bool:
        return self._complete and not self._left

    @property
    def next_deadline(self) -> float | None:
        if self._left:
            return None
        if not self._started or self._mailbox or not self._complete:
            return self._next_loop
        return None

    @property
    def positions(self) -> tuple[bool, ...]:
        """This drone's ``Positions[]`` array."""
        return tuple(self._positions)

    def _update(self, kind: DynamicType) -> DynamicMessage:
        return DynamicMessage(kind, self._my, tuple(self._positions))

    def _on_message(self, msg: Message, now: float) -> list[Message]:
        if not isinstance(msg, DynamicMessage):
            self._ignored += 1
            return []
        self._mailbox.append(msg)
        if self._next_loop < now:
            self._next_loop = now
        return []

    def _on_tick(self, now: float) -> list[Message]:
        if now < self._next_loop:
            return []
        self._next_loop = now + self._loop
        if not self._started:
            self._started = True
            return [self._update(DynamicType.JOIN)]  # A2 l. 6
        change = False
        if self._mailbox:  # A2 l. 9-14
            while self._mailbox:
                change = self._process(self._mailbox.popleft()) or change
            self._complete = False
        elif all(self._positions):  # A2 l. 16-17
            self._complete = True
        else:
            change = True  # A2 l. 19
        if change:
            self._complete = False
            return [self._update(DynamicType.UPDATE)]  # A2 l. 23
        return []

    def _free_position(self, msg: DynamicMessage) -> int:
        free = [i for i, taken in enumerate(self._positions) if not taken]
        if free:
            return self._rng.choice(free)
        # Every cell is marked although two drones share one: a cell vacated by an earlier
        # conflict is still marked (OR-merge never clears).  Forget the hearsay: keep only
        # what this message says and pick any other cell.
        self._positions = [False] * self._n
        for i, taken in enumerate(msg.positions[: self._n]):
            self._positions[i] = taken
        self._positions[msg.position] = True
        others = [i for i in range(self._n) if not self._positions[i]]
        if not others:
            others = [i for i in range(self._n) if i != msg.position] or [0]
        return self._rng.choice(others)

    def _adopt(self, msg: DynamicMessage) -> None:
        """ "update Positions[]": OR-merge the received array (resized to the larger
        fleet) and mark the sender's position."""
        received = msg.positions
        if len(received) > self._n:
            self._positions.extend([False] * (len(received) - self._n))
            self._n = len(received)
        for i, taken in enumerate(received):
            if taken:
                self._positions[i] = True
        if msg.position < self._n:
            self._positions[msg.position] = True

    def _process(self, msg: DynamicMessage) -> bool:
        """Algorithm A3 for one message; returns ``change``."""
        change = False
        if msg.type == DynamicType.JOIN:  # l. 2-6
            self._n += 1
            self._positions.append(False)
            change = True
        elif msg.type == DynamicType.LEAVE:  # l. 7-14
            if self._n > 1 and msg.position < self._n:
                self._n -= 1
                if msg.position < self._my:
                    self._my -= 1
                del self._positions[msg.position]
                if self._my >= self._n:
                    self._my = self._n - 1
                self._positions[self._my] = True
            change = True
        elif msg.type == DynamicType.UPDATE:  # l. 15-32
            if self._new and len(msg.positions) > 1:
                self._n = len(msg.positions)
                self._positions = list(msg.positions)
                self._my = self._n - 1  # the newcomer takes the last position
                self._positions[self._my] = True
                change = True
            elif self._my == msg.position:  # conflict
                old = self._my
                self._adopt(msg)
                self._positions[old] = False  # §3.2: false in the cell of the former position
                self._my = self._free_position(msg)
                self._positions[self._my] = True
                change = True
            else:
                own_false = self._my >= len(msg.positions) or not msg.positions[self._my]
                self._adopt(msg)
                if own_false:
                    change = True
        else:  # pragma: no cover - decode() only produces the three types
            raise ProtocolError(f"unknown dynamic message type {msg.type!r}")
        self._new = False  # l. 33
        return change

    def _on_leave(self, now: float) -> list[Message]:
        if not self._started:
            return []
        self._positions[self._my] = False  # A2 l. 27
        return [self._update(DynamicType.LEAVE)]  # A2 l. 28

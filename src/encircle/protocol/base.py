"""The sans-IO agent interface shared by every allocation protocol.

An agent is a pure state machine (modelled on h11): the host hands it datagrams and the
current time, and sends whatever messages it returns.  It owns no socket, clock, thread
or sleep; its only randomness is the injected :class:`random.Random`.

Host obligations (the simulator and the real runtime both follow them):

* call :meth:`Agent.tick` at (or soon after) :attr:`Agent.next_deadline` and broadcast the
  returned messages;
* hand every received datagram to :meth:`Agent.receive` and broadcast what it returns;
* never deliver a drone's own broadcasts back to it;
* times are seconds on one monotonic clock per drone (only differences matter).
"""

from __future__ import annotations

import abc
import random

from encircle.errors import ProtocolError
from encircle.protocol.messages import ALLOCATION_KINDS, Message, decode_cached


class Agent(abc.ABC):
    """Base class: bookkeeping common to every protocol (rejects, inert state, time)."""

    #: Registry name of the protocol (set by subclasses).
    name: str = ""

    def __init__(self, *, rng: random.Random, fleet_size: int | None, now: float) -> None:
        self._rng = rng
        self._fleet_hint = fleet_size
        self._now = float(now)
        self._boot = float(now)
        self._rejected = 0
        self._ignored = 0
        self._left = False

    # ------------------------------------------------------------------ read-only state
    @property
    def rejected(self) -> int:
        """Number of malformed datagrams received (counted and dropped)."""
        return self._rejected

    @property
    def ignored(self) -> int:
        """Number of well-formed datagrams of kinds this protocol does not use."""
        return self._ignored

    @property
    def left(self) -> bool:
        """True once :meth:`leave` was called (the agent is inert)."""
        return self._left

    @property
    @abc.abstractmethod
    def slot(self) -> int | None:
        """The slot (0..fleet_size-1) this drone flies at, or None if not yet known."""

    @property
    @abc.abstractmethod
    def fleet_size(self) -> int | None:
        """The number of drones this agent believes are in the fleet, or None."""

    @property
    @abc.abstractmethod
    def settled(self) -> bool:
        """True when the agent believes the allocation is final (it may still change)."""

    @property
    @abc.abstractmethod
    def next_deadline(self) -> float | None:
        """Earliest time (s) at which :meth:`tick` has work to do, or None."""

    # ------------------------------------------------------------------ entry points
    def receive(self, datagram: bytes | Message, now: float) -> list[Message]:
        """Process one datagram (bytes or an already decoded message); never raises.

        Malformed bytes are counted in :attr:`rejected` and dropped; the flight-layer kinds
        (:class:`StateMessage`, :class:`PoseMessage`) and other protocols' kinds are
        counted in :attr:`ignored`.  Returns the messages to broadcast now.
        """
        if self._left:
            return []
        self._now = max(self._now, float(now))
        if isinstance(datagram, (bytes, bytearray, memoryview)):
            try:
                msg = decode_cached(bytes(datagram))
            except ProtocolError:
                self._rejected += 1
                return []
        else:
            msg = datagram
        if not isinstance(msg, ALLOCATION_KINDS):
            self._ignored += 1
            return []
        try:
            return self._on_message(msg, self._now)
        except (ProtocolError, ValueError, IndexError, KeyError):
            # A well-formed but inconsistent message (e.g. a position outside our array)
            # is a bad datagram too: count it, never crash the drone.
            self._rejected += 1
            return []

    def receive_many(self, messages: list[Message], now: float) -> list[Message]:
        """Process decoded messages received at the same instant, in order: the same as
        one :meth:`receive` each (a protocol may take them faster together)."""
        if self._left:
            return []
        self._now = max(self._now, float(now))
        try:
            return self._on_messages(messages, self._now)
        except (ProtocolError, ValueError, IndexError, KeyError):  # as in receive()
            self._rejected += 1
            return []

    def _on_messages(self, messages: list[Message], now: float) -> list[Message]:
        """Handle messages received together (default: one by one)."""
        out: list[Message] = []
        for m in messages:
            out += self.receive(m, now)
        return out

    def tick(self, now: float) -> list[Message]:
        """Run the timers that are due at ``now``; returns the messages to broadcast."""
        if self._left:
            return []
        self._now = max(self._now, float(now))
        return self._on_tick(self._now)

    def leave(self, now: float) -> list[Message]:
        """Announce departure; the agent is inert afterwards (returns the goodbye)."""
        if self._left:
            return []
        self._now = max(self._now, float(now))
        out = self._on_leave(self._now)
        self._left = True
        return out

    # ------------------------------------------------------------------ subclass hooks
    @abc.abstractmethod
    def _on_message(self, msg: Message, now: float) -> list[Message]:
        """Handle one decoded allocation message."""

    @abc.abstractmethod
    def _on_tick(self, now: float) -> list[Message]:
        """Handle timers."""

    def _on_leave(self, now: float) -> list[Message]:
        """Produce the goodbye message(s); default: none."""
        return []

"""The runtime's view of :mod:`encircle.protocol`: agents, codec and the two host kinds.

A thin adapter (no protocol logic here): the runtime hosts exactly the sans-IO agents and
the wire format of :mod:`encircle.protocol`, and needs one extra predicate,
:func:`is_leave`, to tell an announced departure from a silent failure.
"""

from __future__ import annotations

import random
from typing import Any

from encircle.drone.core import is_leave
from encircle.protocol import DEFAULT_PROTOCOL, decode, encode
from encircle.protocol import create_agent as _create_agent
from encircle.protocol.messages import PoseMessage, StateMessage

__all__ = [
    "DEFAULT_PROTOCOL",
    "PoseMessage",
    "StateMessage",
    "create_agent",
    "decode",
    "encode",
    "is_leave",
]


def create_agent(name: str | None, *, rng: random.Random, now: float) -> Any:
    """A protocol agent of ``name`` (default protocol if None) that discovers the fleet."""
    return _create_agent(name or DEFAULT_PROTOCOL, rng=rng, fleet_size=None, now=now)

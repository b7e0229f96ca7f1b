"""Sans-IO agents that let anonymous drones agree on distinct slots 0..N-1 by broadcast.

    from encircle.protocol import create_agent, PROTOCOLS, DEFAULT_PROTOCOL, encode, decode
    agent = create_agent("gossip-rank", rng=random.Random(seed), fleet_size=None, now=0.0)
    out = agent.tick(now)                    # timers; call at agent.next_deadline
    out = agent.receive(datagram, now)       # bytes or Message; never raises
    out = agent.leave(now)                   # announced departure; inert afterwards
    agent.slot, agent.fleet_size, agent.settled, agent.next_deadline, agent.rejected
    options = check_options("gossip-rank", {"relay_hops": 4})   # ((name, value), ...)

Slot ``k`` of a fleet of ``N`` flies at bearing ``β = 2πk/N`` (see
``encircle.shapes.slot_bearings``).  Protocols:

* ``paper-static``  - Algorithm A1 of the paper + the §3.1 timeout (needs ``fleet_size``).
* ``paper-dynamic`` - Algorithms A2/A3 (JOIN / LEAVE / UPDATE), discovers the fleet.
* ``gossip-rank``   - the default: rank of random claims in a gossiped, leased view;
  handles loss, duplication, reordering, crashes, partitions, joins and leaves.
"""

from __future__ import annotations

import random
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

from encircle.errors import ProtocolError
from encircle.protocol import gossip_rank, paper_dynamic, paper_static
from encircle.protocol.base import Agent
from encircle.protocol.gossip_rank import GossipRankAgent
from encircle.protocol.messages import (
    MAX_PAYLOAD,
    WIRE_VERSION,
    BeatMessage,
    ClaimMessage,
    DynamicMessage,
    DynamicType,
    FullMessage,
    Kind,
    LeaveMessage,
    Message,
    PoseMessage,
    StateMessage,
    StaticMessage,
    decode,
    encode,
    largest_fleet,
)
from encircle.protocol.paper_dynamic import PaperDynamicAgent
from encircle.protocol.paper_static import PaperStaticAgent
from encircle.protocol.parameters import (
    OptionError,
    Options,
    OptionValue,
    Parameter,
    check_table,
)


@dataclass(frozen=True)
class ProtocolInfo:
    """Registry entry: ``needs_fleet_size`` for static protocols; ``handles_faults`` when
    the protocol is designed for loss, crashes and partitions; ``parameters``: the
    agent's tunable keyword parameters (name -> :class:`Parameter`, the table every host
    checks options against, see :func:`check_options`); ``sizing_kind``: the message
    kind whose size bounds the fleet (see :attr:`max_fleet`)."""

    name: str
    factory: Callable[..., Agent]
    needs_fleet_size: bool
    dynamic: bool
    handles_faults: bool
    summary: str
    parameters: Mapping[str, Parameter]
    sizing_kind: Kind

    @property
    def max_fleet(self) -> int:
        """The largest fleet whose every message fits one datagram (:data:`MAX_PAYLOAD`
        bytes): a larger one could not fly on real radios, so hosts refuse it."""
        return largest_fleet(self.sizing_kind)

    @property
    def assumes_total_order(self) -> bool:
        """True for the paper's dynamic protocol, which assumes (§3.2) that every drone
        receives all broadcasts in one global order; hosts simulate it on such a medium."""
        return self.dynamic and not self.handles_faults


PROTOCOLS: dict[str, ProtocolInfo] = {
    "gossip-rank": ProtocolInfo(
        "gossip-rank",
        GossipRankAgent,
        needs_fleet_size=False,
        dynamic=True,
        handles_faults=True,
        summary="rank of random claims in a gossiped, leased view (default; all faults)",
        parameters=gossip_rank.PARAMETERS,
        sizing_kind=Kind.BEAT,
    ),
    "paper-static": ProtocolInfo(
        "paper-static",
        PaperStaticAgent,
        needs_fleet_size=True,
        dynamic=False,
        handles_faults=False,
        summary="paper Algorithm A1 + §3.1 timeout (known N; survives loss)",
        parameters=paper_static.PARAMETERS,
        sizing_kind=Kind.STATIC,
    ),
    "paper-dynamic": ProtocolInfo(
        "paper-dynamic",
        PaperDynamicAgent,
        needs_fleet_size=False,
        dynamic=True,
        handles_faults=False,
        summary="paper Algorithms A2/A3, JOIN/LEAVE/UPDATE (reliable links assumed)",
        parameters=paper_dynamic.PARAMETERS,
        sizing_kind=Kind.DYNAMIC,
    ),
}

DEFAULT_PROTOCOL = "gossip-rank"


def check_options(name: str, options: Mapping[str, object]) -> Options:
    """The options ``options`` of protocol ``name`` checked against its parameter table.

    Returns ``((name, value), ...)`` sorted by name, each value as the agent takes it
    (``int`` for an integer parameter, else ``float``).  Raises :class:`OptionError`
    (``str``: ``"KEY: why"``; ``.key`` and ``.what``) for a name the protocol does not
    have or a value of the wrong type or out of bounds, and :class:`ProtocolError` for an
    unknown protocol.  Every host calls it before it creates agents, so that all of them
    accept the same options.
    """
    info = PROTOCOLS.get(name)
    if info is None:
        known = ", ".join(sorted(PROTOCOLS))
        raise ProtocolError(f"unknown protocol {name!r} (known: {known})")
    return check_table(name, info.parameters, options)


def parse_option(name: str, text: str) -> tuple[str, OptionValue]:
    """One option of protocol ``name`` written ``KEY=VALUE`` (a command-line option),
    checked as :func:`check_options` does; raises :class:`OptionError` (or
    :class:`ProtocolError` for an unknown protocol)."""
    key, sep, value = text.partition("=")
    key = key.strip()
    if not sep or not key:
        raise OptionError(text, "must be KEY=VALUE")
    check_options(name, {})  # the protocol's name
    p = PROTOCOLS[name].parameters.get(key)
    if p is None:
        check_options(name, {key: value})  # raises: not a parameter of the protocol
        raise AssertionError("unreachable")  # pragma: no cover
    return key, p.parse(key, value)


def create_agent(
    name: str = DEFAULT_PROTOCOL,
    *,
    rng: random.Random,
    fleet_size: int | None = None,
    now: float = 0.0,
    **options: Any,
) -> Agent:
    """Create one drone's agent of protocol ``name`` booting at time ``now`` (s).

    Static protocols need ``fleet_size``; dynamic ones take None and discover the fleet
    (a value is accepted and ignored).  ``options`` are protocol parameters (keyword
    arguments of the agent class, e.g. ``loop_s`` of ``paper-static``), checked with
    :func:`check_options`.  Raises ProtocolError for an unknown name or a missing fleet
    size, :class:`OptionError` for an option the protocol does not take.
    """
    info = PROTOCOLS.get(name)
    if info is None:
        known = ", ".join(sorted(PROTOCOLS))
        raise ProtocolError(f"unknown protocol {name!r} (known: {known})")
    if info.needs_fleet_size and (fleet_size is None or fleet_size < 1):
        raise ProtocolError(f"protocol {name!r} needs the fleet size (an integer >= 1)")
    if options:
        options = dict(check_table(name, info.parameters, options))
    return info.factory(rng=rng, fleet_size=fleet_size, now=now, **options)


__all__ = [
    "DEFAULT_PROTOCOL",
    "MAX_PAYLOAD",
    "PROTOCOLS",
    "WIRE_VERSION",
    "Agent",
    "BeatMessage",
    "ClaimMessage",
    "DynamicMessage",
    "DynamicType",
    "FullMessage",
    "GossipRankAgent",
    "Kind",
    "LeaveMessage",
    "Message",
    "OptionError",
    "OptionValue",
    "Options",
    "PaperDynamicAgent",
    "PaperStaticAgent",
    "Parameter",
    "PoseMessage",
    "ProtocolError",
    "ProtocolInfo",
    "StateMessage",
    "StaticMessage",
    "check_options",
    "create_agent",
    "decode",
    "encode",
    "parse_option",
]

"""Replay a tapped simulated drone's inputs into a fresh drone core.

``World(..., tap=[d])`` records every input drone ``d``'s :class:`~encircle.drone.DroneCore`
gets, in order (``World.taps[d]``: ``(kind, time_s, data)``).  :func:`replay_tap` feeds
them to a new core with the same seed, as a runtime agent would feed its core, and yields
the actions of each: the check that the simulated drone is the drone that flies (the tests
compare the datagrams, slots and failsafes of both).
"""

from __future__ import annotations

import random
from collections.abc import Iterator
from typing import Any

from encircle.drone import Action, CoreConfig, DroneCore
from encircle.mission import Mission

#: One tap entry: (kind, time s, data)
TapEntry = tuple[str, float, Any]


def replay_tap(
    mission: Mission, config: CoreConfig, log: list[TapEntry]
) -> Iterator[tuple[TapEntry, list[Action], DroneCore]]:
    """Feed ``log`` (a ``World.taps`` list, beginning with its ``"boot"`` entry) to a
    fresh core of ``mission`` and ``config``; yields each entry, the actions the core
    returned for it, and the core (the same object throughout).

    Kinds: ``boot`` (data: (seed, first vehicle report)), ``start``, ``datagram``
    (payload bytes), ``tick``, ``relieve``, ``state`` ((sender, StateMessage)), ``fix``
    ((position m, time s, heights apart since s or None): the host's record of the last
    accepted fix, :meth:`~encircle.drone.DroneCore.last_fix`) and ``vehicle``
    (a :class:`~encircle.vehicle.base.VehicleState`).
    """
    seed, first = log[0][2]
    core = DroneCore(mission, config, rng=random.Random(seed), now=log[0][1])
    for entry in log:
        kind, t, data = entry
        actions: list[Action]
        if kind == "boot":
            actions = core.on_vehicle(first, t)
        elif kind == "start":
            actions = core.start(t)
        elif kind == "datagram":
            actions = core.on_datagram(data, None, t)
        elif kind == "tick":
            actions = core.tick(t)
        elif kind == "relieve":
            actions = core.relieve(t)
        elif kind == "state":
            sender, msg = data
            actions = core.on_message(msg, b"", sender, t)
        elif kind == "fix":
            core.last_fix(*data)
            actions = []
        elif kind == "vehicle":
            actions = core.on_vehicle(data, t)
        else:
            raise ValueError(f"unknown tap entry kind {kind!r}")
        yield entry, actions, core


__all__ = ["TapEntry", "replay_tap"]

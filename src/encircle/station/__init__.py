"""The operator station: a live web map of the fleet, a JSON API and signed commands.

``encircle station`` runs one asyncio process with two sides (see docs/station.md):

* :mod:`encircle.station.view` - the observer's picture of the fleet (sans-IO): every
  drone's position, velocity, slot, target and error, epoch, phase, failsafe, link age
  and battery; the fleet's size, formation error, separation, message rate, rejections
  and alarms;
* :mod:`encircle.station.control` - validation of operator commands and the signed,
  epoch-numbered messages they become (pose, whole mission in chunks, hold / land /
  return / resume, border-following speed);
* :mod:`encircle.station.server` - the multicast observer and the aiohttp server (page,
  ``/api/state``, ``/api/stream``, ``/api/command``), token auth and rate limiting;
* :mod:`encircle.station.replay` - the same page over a recorded run.
"""

from __future__ import annotations

from encircle.station.control import CommandError, Plan, plan_command
from encircle.station.replay import Replay, ReplayError, load_replay
from encircle.station.server import Station, StationConfig, StationError
from encircle.station.view import FleetView

__all__ = [
    "CommandError",
    "FleetView",
    "Plan",
    "Replay",
    "ReplayError",
    "Station",
    "StationConfig",
    "StationError",
    "load_replay",
    "plan_command",
]

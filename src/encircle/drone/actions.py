"""What a drone core asks its host to do: the outputs of :class:`~encircle.drone.DroneCore`.

A host executes each action with its own I/O: the runtime multicasts a ``Broadcast`` on the
signed group and sends a ``Setpoint`` to the autopilot over MAVLink; the simulator puts the
bytes on its seeded medium and the setpoint into the vectorised vehicle model.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class Broadcast:
    """Send these bytes (an encoded :mod:`encircle.protocol` message) to the group.

    ``message``: the message the bytes encode, equal to what a receiver decodes (a host
    may use it instead of decoding its own datagram), or None."""

    payload: bytes
    message: Any = None


@dataclass(frozen=True)
class Setpoint:
    """Fly this velocity (3,) m/s NED with this yaw (rad from north) until the next one."""

    velocity_ned: FloatArray
    yaw_rad: float


@dataclass(frozen=True)
class Takeoff:
    """Arm and climb ``height_m`` above the take-off point, then hover."""

    height_m: float


@dataclass(frozen=True)
class Hold:
    """Hold position with the vehicle's own position hold (no more setpoints)."""

    reason: str = ""


@dataclass(frozen=True)
class Land:
    """Land where the vehicle is."""

    reason: str = ""


@dataclass(frozen=True)
class ReturnHome:
    """Return to the launch point and land there."""

    reason: str = ""


@dataclass(frozen=True)
class Log:
    """Record this event (name and JSON-ready fields) in the drone's log."""

    event: str
    fields: Mapping[str, Any] = field(default_factory=dict)


Action = Broadcast | Setpoint | Takeoff | Hold | Land | ReturnHome | Log

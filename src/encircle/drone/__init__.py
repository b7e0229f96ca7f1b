"""The drone core: one sans-IO object per drone that makes all of its decisions.

Both hosts run it: the simulator (:mod:`encircle.sim.world`, all drones in one process)
and the runtime (:mod:`encircle.runtime.agent`, one drone per process over UDP multicast
and MAVLink).  See :mod:`encircle.drone.core`.
"""

from encircle.drone.actions import (
    Action,
    Broadcast,
    Hold,
    Land,
    Log,
    ReturnHome,
    Setpoint,
    Takeoff,
)
from encircle.drone.core import (
    CommandKind,
    CoreConfig,
    DirectAgent,
    DroneCore,
    LinkHealth,
    Neighbour,
    OperatorCommand,
    is_leave,
    pose_from_message,
)
from encircle.drone.phase import Failsafe, Phase
from encircle.drone.telemetry import fix_plausible, heights_agree

__all__ = [
    "Action",
    "Broadcast",
    "CommandKind",
    "CoreConfig",
    "DirectAgent",
    "DroneCore",
    "Failsafe",
    "Hold",
    "Land",
    "LinkHealth",
    "Log",
    "Neighbour",
    "OperatorCommand",
    "Phase",
    "ReturnHome",
    "Setpoint",
    "Takeoff",
    "fix_plausible",
    "heights_agree",
    "is_leave",
    "pose_from_message",
]

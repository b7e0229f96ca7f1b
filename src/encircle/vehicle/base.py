"""One interface for every vehicle: the simulated quadrotor and the MAVLink backend.

A host (the simulator's single-drone wrapper, a real-drone process) flies any
:class:`Vehicle` the same way: read :meth:`Vehicle.state`, compute a command with
:mod:`encircle.control`, :meth:`Vehicle.send` it.  Positions are NED in metres relative to
the mission reference point C; angles in rad.
"""

from __future__ import annotations

import abc
import enum
import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class VehicleState:
    """What a vehicle reports about itself.

    ``time_s``: the vehicle's clock (s); ``position_ned`` (3,) m and ``velocity_ned`` (3,)
    m/s as measured (GPS / the flight controller's estimate), NED relative to C;
    ``attitude_rad`` (3,) roll, pitch, yaw; ``armed`` and ``in_air`` flags; ``fresh_fix``
    True when the position is a new GPS fix since the previous ``state()``.  ``mode``: the
    generic flight mode the vehicle is in (:class:`Mode` value, "" unknown);
    ``height_m``: height above the take-off point (m, NaN unknown); ``link_ok``: the
    vehicle is heard; ``battery_pct``: state of charge (%), None unknown; ``refused``:
    the reason the vehicle refused the latest request, None if it did not;
    ``gnss_down_m``: the GNSS fix's own down coordinate (m, the frame of ``position_ned``;
    GPS_RAW_INT's altitude), whose height the estimate's (from the baro) is checked
    against (NaN: unknown).
    """

    time_s: float
    position_ned: FloatArray
    velocity_ned: FloatArray
    attitude_rad: FloatArray
    armed: bool
    in_air: bool
    fresh_fix: bool = True
    mode: str = ""
    height_m: float = math.nan
    link_ok: bool = True
    battery_pct: float | None = None
    refused: str | None = None
    gnss_down_m: float = math.nan


class Mode(enum.Enum):
    """Generic flight modes (each backend maps them to its flight stack's modes).

    ``READY``: the mode the vehicle arms and takes off in (ArduPilot GUIDED, PX4 Hold);
    ``GUIDED``: flies our velocity setpoints (ArduPilot GUIDED, PX4 OFFBOARD);
    ``HOLD``: the autopilot holds position itself (ArduPilot BRAKE, PX4 Hold);
    ``LAND`` and ``RTL`` (return to launch and land).
    """

    READY = "ready"
    GUIDED = "guided"
    HOLD = "hold"
    LAND = "land"
    RTL = "rtl"


@dataclass(frozen=True)
class VelocitySetpoint:
    """Outer-loop command: ``velocity_ned`` (3,) m/s NED and ``yaw_rad`` (toward C)."""

    velocity_ned: FloatArray
    yaw_rad: float


@dataclass(frozen=True)
class AttitudeSetpoint:
    """Inner-loop command: roll, pitch, yaw (rad), upward specific thrust (m/s², hover = g)."""

    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    az_ms2: float


Command = VelocitySetpoint | AttitudeSetpoint


class Vehicle(abc.ABC):
    """A drone that can be armed, take off, be commanded and land: sans-IO requests.

    Every method returns at once: a request (``arm``, ``takeoff``, ``set_mode``, ``land``,
    ``return_home``) is sent, and its effect shows in :meth:`state` later (``armed``,
    ``height_m``, ``mode``, or ``refused`` with the reason).  The waiting is the host's,
    with its own clock: :mod:`encircle.vehicle.sequences` does it with asyncio for the
    runtime.  Implementations: the MAVLink backend
    (:class:`encircle.vehicle.mavlink.MavlinkVehicle`) and the in-process model
    (:class:`encircle.vehicle.model.SimulatedQuadrotor`, advanced in simulated time).
    Positions are NED in metres relative to the mission reference point C; angles in rad.
    """

    @abc.abstractmethod
    def state(self) -> VehicleState:
        """The latest state (never blocks)."""

    @abc.abstractmethod
    def send(self, command: Command) -> None:
        """Send one setpoint; it holds until the next one."""

    def hold(self) -> None:
        """Hover in place: a zero-velocity setpoint at the current yaw."""
        yaw = float(self.state().attitude_rad[2])
        self.send(VelocitySetpoint(np.zeros(3), yaw if math.isfinite(yaw) else 0.0))

    @abc.abstractmethod
    def set_mode(self, mode: Mode) -> None:
        """Request a generic flight mode."""

    @abc.abstractmethod
    def mode_name(self, mode: Mode) -> str:
        """This vehicle's own name of a generic mode (what ``state().mode`` shows)."""

    @abc.abstractmethod
    def arm(self) -> None:
        """Request arming (on the ground, in :attr:`Mode.READY`)."""

    @abc.abstractmethod
    def takeoff(self, height_m: float) -> None:
        """Request a climb to ``height_m`` above the take-off point (armed)."""

    def land(self) -> None:
        """Request landing where the vehicle is."""
        self.set_mode(Mode.LAND)

    def return_home(self) -> None:
        """Request return to launch and landing there."""
        self.set_mode(Mode.RTL)

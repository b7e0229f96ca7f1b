"""One interface for every vehicle: the simulated quadrotor and the MAVLink backend.

A host (the simulator's single-drone wrapper, a real-drone process) flies any
:class:`Vehicle` the same way: read :meth:`Vehicle.state`, compute a command with
:mod:`encircle.control`, :meth:`Vehicle.send` it.  Positions are NED in metres relative to
the mission reference point C; angles in rad.
"""

from __future__ import annotations

import abc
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
    True when the position is a new GPS fix since the previous ``state()``.
    """

    time_s: float
    position_ned: FloatArray
    velocity_ned: FloatArray
    attitude_rad: FloatArray
    armed: bool
    in_air: bool
    fresh_fix: bool = True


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
    """A drone that can be armed, take off, be commanded and land.

    Implementations: :class:`encircle.vehicle.model.SimulatedQuadrotor` (the vectorised
    model for one drone, driven in simulated time by :meth:`advance`) and the MAVLink
    backend of the runtime.  ``send`` accepts a :class:`VelocitySetpoint` (the velocity
    loop then runs in the vehicle: in the companion computer for the simulated model, in
    the autopilot for MAVLink) or an :class:`AttitudeSetpoint`; a backend that supports only
    one of them raises ``NotImplementedError`` for the other.
    """

    @abc.abstractmethod
    def state(self) -> VehicleState:
        """The latest state (never blocks)."""

    @abc.abstractmethod
    def send(self, command: Command) -> None:
        """Send one setpoint; it holds until the next one."""

    @abc.abstractmethod
    def arm(self) -> None:
        """Arm the motors (on the ground)."""

    @abc.abstractmethod
    def takeoff(self, altitude_m: float) -> None:
        """Climb to ``altitude_m`` above the takeoff point and hover."""

    @abc.abstractmethod
    def land(self) -> None:
        """Descend and disarm on the ground."""

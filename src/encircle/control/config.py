"""Typed, frozen configuration of the cascade controller and of collision avoidance.

All values are SI (m, s, rad, m/s, m/s²).  The defaults were tuned on
:class:`encircle.vehicle.model.QuadrotorModel` with its default parameters (attitude time
constant 0.15 s, thrust time constant 0.10 s, linear drag 0.25 1/s), see ``docs/flight.md``:

* inner (velocity) loop: the slope of the saturation ``Θ̄/V̄x`` is the proportional gain
  λ in rad per m/s.  For the attitude lag τ the velocity loop is ``τ s² + s + g λ``; λ =
  0.25 rad/(m/s) gives damping ζ ≈ 0.8 (no overshoot to speak of, 90 % rise in ≈ 0.7 s);
* outer (position) loop: the slope ``V̄/D̄`` is γ in 1/s; γ = 0.5 1/s keeps the outer loop
  about 5× slower than the inner loop, as the paper prescribes (§4.1), with no overshoot.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

#: Standard gravity (m/s²), the offset of the vertical-acceleration saturation (eq. 9).
GRAVITY = 9.80665


@dataclass(frozen=True)
class PIDWeights:
    """The three weights ``k_1, k_2, k_3`` of eq. (9)/(13) on error, integral and derivative.

    The paper sums three weighted error terms before the saturation ``f``; its text garbles
    which terms they are.  We read them as the error itself, its time integral (s·unit)
    and its time derivative (unit/s).  The integral is only accumulated while the axis is in
    the linear region of ``f`` (conditional integration, the usual anti-windup) and is
    clipped to ``integral_limit`` (same unit as the error times seconds).
    """

    proportional: float = 1.0
    integral: float = 0.0
    derivative: float = 0.0
    integral_limit: float = 5.0

    def __post_init__(self) -> None:
        for name in ("proportional", "integral", "derivative", "integral_limit"):
            value = getattr(self, name)
            if not math.isfinite(value) or value < 0.0:
                raise ValueError(f"PIDWeights.{name} must be finite and >= 0, got {value!r}")


@dataclass(frozen=True)
class VelocityLoopConfig:
    """Inner loop (eq. 7–10): velocity error -> pitch, roll and vertical acceleration.

    ``max_pitch_rad``/``max_roll_rad`` are Θ̄ and Φ̄, reached when the weighted velocity
    error is at least ``lim_vx_ms``/``lim_vy_ms`` (V̄x, V̄y).  ``max_az_ms2`` is Āz, the
    largest deviation of the commanded thrust acceleration from g, reached at V̄z.
    Defaults hold a drone in 10 m/s of mean wind with 2 m/s gusts
    (``benchmarks/bench_wind_hold.py``): 35° of tilt (holding against 10 m/s needs 19.6°,
    29° with a 2σ gust on top), reached at 1.75 m/s of weighted velocity error (slope
    λ = 0.35 rad/(m/s), damping ζ ≈ 0.7 with the 0.15 s attitude lag), and an integrator
    that may hold the steady wind's share (limit 4).  The integral weight k_i = 1.0 1/s
    places the loop's integral pole: with the attitude lag τ the closed velocity loop is
    ``τ s³ + s² + g λ s + g λ k_i``, whose real pole sits at 1.5 rad/s for k_i = 1 (0.46
    rad/s for 0.4) while the oscillatory pair keeps ζ ≈ 0.66 (0.69); gusts of a 2 s
    correlation time (0.5 rad/s) are then rejected by the integrator instead of being
    left to the slower position loop (docs/flight.md, "Formation accuracy in strong air").
    """

    max_pitch_rad: float = math.radians(35.0)
    max_roll_rad: float = math.radians(35.0)
    max_az_ms2: float = 4.0
    lim_vx_ms: float = 1.75
    lim_vy_ms: float = 1.75
    lim_vz_ms: float = 1.0
    weights_xy: PIDWeights = field(default_factory=lambda: PIDWeights(1.0, 1.0, 0.0, 4.0))
    weights_z: PIDWeights = field(default_factory=lambda: PIDWeights(1.0, 0.5, 0.0, 2.0))

    def __post_init__(self) -> None:
        for name in (
            "max_pitch_rad",
            "max_roll_rad",
            "max_az_ms2",
            "lim_vx_ms",
            "lim_vy_ms",
            "lim_vz_ms",
        ):
            value = getattr(self, name)
            if not math.isfinite(value) or value <= 0.0:
                raise ValueError(f"VelocityLoopConfig.{name} must be finite and > 0, got {value!r}")


@dataclass(frozen=True)
class PositionLoopConfig:
    """Outer loop (eq. 11–14): polar position error -> velocity setpoint.

    ``max_v*_ms`` are V̄x, V̄y, V̄z (radial, tangential, vertical), reached when the weighted
    position error is at least ``lim_d*_m`` (D̄x, D̄y, D̄z).  ``max_speed_ms`` bounds the
    norm of the final horizontal velocity setpoint (attraction + repulsion, eq. 16) and
    ``max_avoid_vz_ms`` its vertical part; the attraction alone is bounded by the cruise
    speed ``min(V̄x, V̄y)`` horizontally (the polar axes would otherwise add up to √2·V̄).
    Both may be ``math.inf``: no cap and no avoidance priority, the repulsion is simply
    added to the attraction as in eq. (16) (the paper's configuration).
    """

    max_vx_ms: float = 5.0
    max_vy_ms: float = 5.0
    max_vz_ms: float = 2.0
    lim_dx_m: float = 10.0
    lim_dy_m: float = 10.0
    lim_dz_m: float = 4.0
    weights_xy: PIDWeights = field(default_factory=PIDWeights)
    weights_z: PIDWeights = field(default_factory=PIDWeights)
    max_speed_ms: float = 8.0
    max_avoid_vz_ms: float = 3.0

    def __post_init__(self) -> None:
        for name in (
            "max_vx_ms",
            "max_vy_ms",
            "max_vz_ms",
            "lim_dx_m",
            "lim_dy_m",
            "lim_dz_m",
        ):
            value = getattr(self, name)
            if not math.isfinite(value) or value <= 0.0:
                raise ValueError(f"PositionLoopConfig.{name} must be finite and > 0, got {value!r}")
        for name in ("max_speed_ms", "max_avoid_vz_ms"):
            value = getattr(self, name)
            if math.isnan(value) or value <= 0.0:
                raise ValueError(
                    f"PositionLoopConfig.{name} must be > 0 (inf: no cap), got {value!r}"
                )


@dataclass(frozen=True)
class SmoothingConfig:
    """Holt double exponential smoothing of distance and bearing (§4).

    ``alpha`` weighs a new measurement in the level, ``beta`` a new slope in the trend;
    both in (0, 1] and applied per GPS fix.  ``lead_s`` is how far ahead the filtered value
    is predicted (to compensate the GPS latency); 0 gives the filtered value itself.
    """

    alpha: float = 0.5
    beta: float = 0.1
    lead_s: float = 0.0

    def __post_init__(self) -> None:
        if not (0.0 < self.alpha <= 1.0):
            raise ValueError(f"SmoothingConfig.alpha must be in (0, 1], got {self.alpha!r}")
        if not (0.0 <= self.beta <= 1.0):
            raise ValueError(f"SmoothingConfig.beta must be in [0, 1], got {self.beta!r}")
        if not math.isfinite(self.lead_s) or self.lead_s < 0.0:
            raise ValueError(f"SmoothingConfig.lead_s must be >= 0, got {self.lead_s!r}")


@dataclass(frozen=True)
class AvoidanceConfig:
    """Repulsive avoidance (eq. 16–18).

    ``threshold_m`` is D̄_j: below it a neighbour repels with speed
    ``max_repulsion_ms · cos(π D / (2 D̄))`` (eq. 18).  ``safety_radius_m`` is the distance
    below which two drones count as a collision in the metrics.  ``swirl`` adds a sideways
    component (fraction of the repulsion, turned 90° to the right in the horizontal plane);
    it keeps the pair antisymmetric (``v_ij = -v_ji``) and breaks head-on deadlocks.
    ``target_aware`` shrinks the threshold of a pair whose targets are close once both
    drones are within ``settled_radius_m`` of their targets, see
    :func:`encircle.control.avoidance.shrunk_thresholds`: ``min_threshold_m`` is the
    smallest threshold so used, ``target_fraction`` the fraction of the distance between
    the two targets.  ``lookahead_s`` (s) treats a pair closing at speed c as
    ``lookahead_s · c`` closer (needs the velocities).  ``guard_radius_m`` is the radius
    of :func:`encircle.control.avoidance.nearest_guard` (0 disables it).
    ``approach_decel_ms2`` (m/s²) and ``approach_lag_s`` (s) set the approach cap,
    :func:`encircle.control.avoidance.approach_cap`: closer than ``threshold_m``, a drone
    approaches a neighbour no faster than it can stop from, braking at
    ``approach_decel_ms2`` after its next control step plus ``approach_lag_s``, in half
    the room beyond ``safety_radius_m`` (0 disables it).
    ``extrapolate_max_s`` (s): a neighbour's state received ``a`` seconds ago is avoided
    at its dead-reckoned position ``p + v · min(a, extrapolate_max_s)``
    (:func:`encircle.control.avoidance.extrapolated`; 0: as last heard).  ``kdtree_above``
    is the fleet
    size from which neighbour search uses ``scipy.spatial.cKDTree`` instead of the dense
    O(N²) distance matrix.
    """

    threshold_m: float = 6.0
    safety_radius_m: float = 1.0
    max_repulsion_ms: float = 8.0
    swirl: float = 0.3
    target_aware: bool = True
    min_threshold_m: float = 2.0
    target_fraction: float = 0.75
    settled_radius_m: float = 3.0
    vertical_weight: float = 1.0
    lookahead_s: float = 0.5
    guard_radius_m: float = 2.5
    approach_decel_ms2: float = 3.0
    approach_lag_s: float = 0.2
    extrapolate_max_s: float = 0.25
    kdtree_above: int = 64

    def __post_init__(self) -> None:
        for name in (
            "threshold_m",
            "max_repulsion_ms",
            "min_threshold_m",
            "target_fraction",
            "settled_radius_m",
        ):
            value = getattr(self, name)
            if not math.isfinite(value) or value <= 0.0:
                raise ValueError(f"AvoidanceConfig.{name} must be finite and > 0, got {value!r}")
        for name in (
            "safety_radius_m",
            "swirl",
            "vertical_weight",
            "lookahead_s",
            "guard_radius_m",
            "approach_decel_ms2",
            "approach_lag_s",
            "extrapolate_max_s",
        ):
            value = getattr(self, name)
            if not math.isfinite(value) or value < 0.0:
                raise ValueError(f"AvoidanceConfig.{name} must be finite and >= 0, got {value!r}")
        if self.kdtree_above < 0:
            raise ValueError(f"AvoidanceConfig.kdtree_above must be >= 0, got {self.kdtree_above}")


@dataclass(frozen=True)
class ControllerConfig:
    """Everything the cascade controller needs: both loops, the smoother, avoidance."""

    velocity: VelocityLoopConfig = field(default_factory=VelocityLoopConfig)
    position: PositionLoopConfig = field(default_factory=PositionLoopConfig)
    smoothing: SmoothingConfig = field(default_factory=SmoothingConfig)
    avoidance: AvoidanceConfig = field(default_factory=AvoidanceConfig)
    gravity_ms2: float = GRAVITY

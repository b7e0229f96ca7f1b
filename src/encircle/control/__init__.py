"""The cascade controller of the paper's §4 and its collision avoidance (pure, vectorised).

Everything here is a pure function of (N, 3) NED arrays in metres relative to the
reference point C (or of a frozen state returned by the previous call): no I/O, no clock,
no randomness.  Typical use for N drones::

    from encircle.control import (ControllerConfig, PIDState, PositionLoopState,
                                  position_step, repulsion_velocity, velocity_step)
    cfg = ControllerConfig()
    pos_state, vel_state = PositionLoopState.start(gps_ned), PIDState.zeros(n)
    rep = repulsion_velocity(known_positions_ned, cfg.avoidance, targets_ned=targets)
    vcmd, pos_state = position_step(pos_state, gps_ned, targets, dt, cfg, repulsion_ned=rep)
    att, vel_state = velocity_step(vel_state, vcmd.velocity_ned, velocity_ned, yaw,
                                   vcmd.yaw_rad, dt, cfg)
"""

from encircle.control.avoidance import (
    approach_cap,
    approach_speed_limit,
    candidate_pairs,
    nearest_guard,
    obstacle_repulsion,
    pair_offsets,
    pair_thresholds,
    repulsion_speed,
    repulsion_velocity,
    search_radius,
    shrunk_thresholds,
)
from encircle.control.cascade import (
    AttitudeCommand,
    PIDState,
    PositionLoopState,
    VelocityCommand,
    polar_errors,
    position_step,
    velocity_step,
)
from encircle.control.config import (
    GRAVITY,
    AvoidanceConfig,
    ControllerConfig,
    PIDWeights,
    PositionLoopConfig,
    SmoothingConfig,
    VelocityLoopConfig,
)
from encircle.control.formation import Obstacles, formation_step
from encircle.control.saturation import in_linear_region, saturate
from encircle.control.smoothing import DoubleExponentialSmoother, HoltState, wrap_angle

__all__ = [
    "GRAVITY",
    "AttitudeCommand",
    "AvoidanceConfig",
    "ControllerConfig",
    "DoubleExponentialSmoother",
    "HoltState",
    "Obstacles",
    "PIDState",
    "PIDWeights",
    "PositionLoopConfig",
    "PositionLoopState",
    "SmoothingConfig",
    "VelocityCommand",
    "VelocityLoopConfig",
    "approach_cap",
    "approach_speed_limit",
    "candidate_pairs",
    "formation_step",
    "in_linear_region",
    "nearest_guard",
    "obstacle_repulsion",
    "pair_offsets",
    "pair_thresholds",
    "polar_errors",
    "position_step",
    "repulsion_speed",
    "repulsion_velocity",
    "saturate",
    "search_radius",
    "shrunk_thresholds",
    "velocity_step",
    "wrap_angle",
]

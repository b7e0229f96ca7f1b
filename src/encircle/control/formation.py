"""The formation step: the one place that composes the formation control law.

Both hosts call :func:`formation_step`: the simulator once per control step for all N
drones (rows of (N, 3) arrays), a real drone's core once per control step with its own row
first and its neighbour table after it.  The law, in order:

0. with a keep-out, references that would lead across the shape's interior are routed
   along an offset of its curve (:mod:`encircle.control.keepout`);
1. avoidance (eq. 16–18) with look-ahead on the neighbours' velocities, target-aware
   priority and static obstacles (:func:`encircle.control.repulsion_velocity`);
2. the outer position loop toward each drone's reference point, polar errors around the
   reference point C the drone believes in, with the repulsion taking priority in the
   speed caps (:func:`encircle.control.position_step`);
3. the nearest-neighbour guard, which no crowd can cancel
   (:func:`encircle.control.nearest_guard`).

The result is a velocity setpoint (m/s NED) and a yaw toward C (rad) per commanded drone,
which the vehicle's velocity loop flies (the companion computer's loop in the simulator,
the autopilot's over MAVLink).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from encircle.control.avoidance import (
    PairArray,
    approach_cap,
    nearest_guard,
    repulsion_velocity,
)
from encircle.control.cascade import PositionLoopState, VelocityCommand, position_step
from encircle.control.config import ControllerConfig
from encircle.control.keepout import KeepOut, keep_out_push, route_around

FloatArray = NDArray[np.float64]

#: Stand-in targets for drones without one are this far apart (m): never "settled", so
#: pairs involving them keep the full avoidance threshold.
_FAR_M = 1e9


@dataclass(frozen=True)
class Obstacles:
    """Static obstacles: centres (K, 3) m NED (same frame as the positions) and radii (K,) m."""

    centres_ned: FloatArray
    radii_m: FloatArray

    @staticmethod
    def none() -> Obstacles:
        """No obstacle."""
        return Obstacles(np.zeros((0, 3)), np.zeros(0))

    def __len__(self) -> int:
        return len(self.radii_m)


def _priority_targets(slot_targets_ned: FloatArray) -> FloatArray:
    """Targets with NaN rows replaced by distinct points 1e9 m apart."""
    unknown = np.isnan(slot_targets_ned[:, 0])
    if not np.any(unknown):
        return slot_targets_ned
    idx = np.flatnonzero(unknown)
    out = slot_targets_ned.copy()
    out[idx] = (_FAR_M * (1.0 + idx.astype(np.float64)))[:, None]
    return out


def formation_step(
    state: PositionLoopState,
    positions_ned: NDArray[np.float64],
    velocities_ned: NDArray[np.float64],
    references_ned: NDArray[np.float64],
    slot_targets_ned: NDArray[np.float64],
    dt: float,
    config: ControllerConfig,
    *,
    centre_ned: NDArray[np.float64] | None = None,
    fresh: NDArray[np.bool_] | None = None,
    obstacles: Obstacles | None = None,
    pairs: PairArray | None = None,
    guard_pairs: PairArray | None = None,
    keep_out: KeepOut | None = None,
    keep_out_rows: NDArray[np.bool_] | None = None,
) -> tuple[VelocityCommand, PositionLoopState]:
    """Velocity + yaw setpoints for the first K of M drones.

    Parameters
    ----------
    state : PositionLoopState
        The position loop state of the K commanded drones.
    positions_ned, velocities_ned : (M, 3) arrays
        Measured positions (m) and velocities (m/s), NED, of the K commanded drones (rows
        0..K-1) followed by the other drones they know of (their state broadcasts).  All in
        one frame (e.g. NED relative to the mission's original C).
    references_ned : (K, 3) array
        Where each commanded drone's position loop goes: its slot target in formation, its
        take-off point while climbing (m, same frame).
    slot_targets_ned : (M, 3) array
        Every drone's slot target, NaN where unknown (climbing, unallocated); sets the
        target-aware avoidance thresholds.
    dt : float
        Time since the previous step (s).
    config : ControllerConfig
        Gains, caps and avoidance settings.
    centre_ned : (K, 3) array, optional
        The reference point C each commanded drone believes in (polar errors and yaw are
        taken around it); default the frame's origin.
    fresh : (K,) bool array, optional
        Which commanded drones have a new position fix this step.
    obstacles : Obstacles, optional
    pairs : (P, 2) int array, optional
        Candidate pairs (i < j) among the M rows covering the avoidance search radius (e.g. a
        Verlet list); computed when omitted.
    guard_pairs : (Q, 2) int array, optional
        Candidate pairs covering the nearest guard's radius; computed when omitted.
    keep_out : KeepOut, optional
        A shape interior not to cross: references whose straight way crosses it are
        replaced by a point along the offset curve (:func:`encircle.control.keepout.route_around`).
    keep_out_rows : (K,) bool array, optional
        Which commanded drones the keep-out acts on (default: all).  A drone still climbing
        from its take-off point is left out: it climbs straight up, and the keep-out's wall
        would push it sideways near the ground, into the drones parked there.

    Returns
    -------
    (VelocityCommand, PositionLoopState)
        Setpoints (K, 3) m/s NED and yaw (K,) rad for the commanded drones, and the new
        loop state.  Inputs are not modified.
    """
    p = np.asarray(positions_ned, dtype=np.float64)
    v = np.asarray(velocities_ned, dtype=np.float64)
    ref = np.asarray(references_ned, dtype=np.float64)
    k = len(ref)
    cfg = config.avoidance
    targets = np.asarray(slot_targets_ned, dtype=np.float64)
    obs = obstacles if obstacles is not None and len(obstacles) else None
    # the pairs the repulsion found within D̄: the approach cap's (measured once)
    near: list[PairArray] = []
    rep = repulsion_velocity(
        p,
        cfg,
        targets_ned=_priority_targets(targets) if cfg.target_aware else None,
        obstacles_ned=obs.centres_ned if obs is not None else None,
        obstacle_radii_m=obs.radii_m if obs is not None else None,
        pairs=pairs,
        velocities_ned=v,
        near_out=near,
        rows=k,
    )
    own = p[:k]
    if keep_out is not None:
        if keep_out_rows is None:
            ref = route_around(keep_out, own, ref)
            rep = rep.copy()
            rep[:k] += keep_out_push(keep_out, own, cfg.max_repulsion_ms)
        elif np.any(keep_out_rows):
            rows = np.flatnonzero(keep_out_rows)
            ref = ref.copy()
            ref[rows] = route_around(keep_out, own[rows], ref[rows])
            rep = rep.copy()
            rep[rows] += keep_out_push(keep_out, own[rows], cfg.max_repulsion_ms)
    if centre_ned is not None:
        c = np.asarray(centre_ned, dtype=np.float64)
        own = own - c
        ref = ref - c
    # the vehicle holds a setpoint until the next step (dt), then takes a while to follow
    # the next one: the approach cap's latency
    latency = dt + cfg.approach_lag_s
    cap_pairs = near[0] if near else np.zeros((0, 2), dtype=np.intp)

    def cap(attraction: NDArray[np.float64]) -> NDArray[np.float64]:
        # the attraction only: the repulsion (an escape from one neighbour) is never cut
        # for the sake of another; the rows beyond k (neighbours) hold no setpoint here
        return approach_cap(attraction, p, cfg, latency_s=latency, pairs=cap_pairs)

    cmd, new_state = position_step(
        state,
        own,
        ref,
        dt,
        config,
        repulsion_ned=rep[:k],
        fresh=fresh,
        attraction_filter=cap if cfg.approach_decel_ms2 > 0.0 else None,
    )
    # the guard looks at every drone (the neighbours' rows too); only the commanded
    # rows have setpoints
    guarded = nearest_guard(cmd.velocity_ned, p, cfg, pairs=guard_pairs)
    return VelocityCommand(guarded, cmd.yaw_rad), new_state

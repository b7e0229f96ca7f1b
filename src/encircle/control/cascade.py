"""The cascade controller of §4.1: position loop (outer) and velocity loop (inner).

Frames and conventions: every position is NED (x north, y east, z down) in metres
relative to the reference point C; velocities in m/s NED; angles in rad; bearing and yaw
measured from north towards east.  Arrays are vectorised over N drones: positions (N, 3),
yaw (N,).  Every function is pure: it returns new arrays and a new state and never
modifies its inputs.

Position loop (eq. 11–14) in the paper's polar form.  For a target point M (from the
Fourier shape) with horizontal distance ``d_M = |M_xy|`` and horizontal bearing ``β_M``
from C, and the drone's smoothed horizontal distance ``d̂`` and bearing ``ψ̂`` from C::

    ep_x = d̂ cos(ψ̂ - β_M) - d_M        radial error  (along β_M, outward positive)
    ep_y = d̂ sin(ψ̂ - β_M)              tangential error (towards east of β_M positive)
    ep_z = Z - Z_M                     vertical error (NED, down positive)

i.e. the drone's offset from M written in the frame turned by β_M.  The paper prints
``d̂ cos(β-ψ̂) cos γ - d_β`` and ``d̂ sin(β-ψ̂) sin γ``: the ``cos γ`` belongs to the target
(``d_M = d_β cos γ`` is the horizontal projection of the tilted target) and the ``sin γ``
of the tangential error is read as a typo (it would make the tangential error vanish on
an untilted shape).  Each axis gets ``V = -f(Σ k_j ε_j, V̄, D̄, 0)`` (eq. 13–14) and the
result is turned back to NED by ``β_M``.

Velocity loop (eq. 7–10): the NED velocity error is turned into the yaw frame of the
drone (forward, right, down) and saturated into pitch, roll and a vertical acceleration::

    pitch = -f(Σ kv_j εv_forward, Θ̄, V̄x, 0)     (nose down to speed up forward)
    roll  = +f(Σ kv_j εv_right,   Φ̄, V̄y, 0)     (right wing down to go right)
    Az    =  f(-Σ kv_j εv_down,   Āz, V̄z, g)    (upward specific thrust, hover = g)

The yaw setpoint (``Ψ = β`` in the paper, "towards C" in its figures) is the bearing from
the drone to C: the camera keeps pointing at the reference point.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from encircle.control.config import (
    ControllerConfig,
    PIDWeights,
    PositionLoopConfig,
    VelocityLoopConfig,
)
from encircle.control.saturation import in_linear_region, saturate
from encircle.control.smoothing import DoubleExponentialSmoother, HoltState, wrap_angle

FloatArray = NDArray[np.float64]

#: Fleets of at least this many drones run :func:`velocity_step` (and the quadrotor
#: model's :meth:`~encircle.vehicle.model.QuadrotorModel.step` and, with the default
#: sensors, its ``gps_step``) through compiled loops of the same arithmetic
#: (:mod:`encircle.vehicle._kernels`): the fleet simulator.  A single simulated copter,
#: and a drone process, stay in numpy and never load numba.
FLEET_FROM = 8


@dataclass(frozen=True)
class AttitudeCommand:
    """The inner loop's output for N drones (the flight controller's inputs).

    ``roll_rad``, ``pitch_rad``, ``yaw_rad`` (N,) and ``az_ms2`` (N,): the upward vertical
    component of the specific thrust (m/s², hover = g), the "vertical acceleration" of the
    paper's flight-controller API.
    """

    roll_rad: FloatArray
    pitch_rad: FloatArray
    yaw_rad: FloatArray
    az_ms2: FloatArray


@dataclass(frozen=True)
class VelocityCommand:
    """The outer loop's output for N drones: ``velocity_ned`` (N, 3) m/s, ``yaw_rad`` (N,)."""

    velocity_ned: FloatArray
    yaw_rad: FloatArray


@dataclass(frozen=True)
class PIDState:
    """Integral (N, 3) and previous error (N, 3) of a three-axis weighted loop."""

    integral: FloatArray
    previous_error: FloatArray
    started: bool = False

    @staticmethod
    def zeros(n: int) -> PIDState:
        """A fresh state for ``n`` drones."""
        return PIDState(np.zeros((n, 3)), np.zeros((n, 3)), False)


@dataclass(frozen=True)
class PositionLoopState:
    """State of the outer loop: Holt filters of distance and bearing, and the PID terms."""

    distance: HoltState
    bearing: HoltState
    pid: PIDState

    @staticmethod
    def start(position_ned: NDArray[np.float64]) -> PositionLoopState:
        """Start the filters at the current positions (N, 3) NED relative to C."""
        p = np.asarray(position_ned, dtype=np.float64)
        d = np.hypot(p[:, 0], p[:, 1])
        b = np.arctan2(p[:, 1], p[:, 0])
        return PositionLoopState(HoltState.start(d), HoltState.start(b), PIDState.zeros(len(p)))


@functools.lru_cache(maxsize=64)
def _weight_arrays(
    weights: tuple[PIDWeights, PIDWeights, PIDWeights],
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, bool, bool, bool]:
    """kp, ki, kd, integral limits (3,) of three axes and whether any kp != 1, ki, kd != 0.

    The weights are frozen, so the arrays are built once per configuration; they are
    read-only so that no caller can change the cached values.
    """
    kp = np.array([w.proportional for w in weights])
    ki = np.array([w.integral for w in weights])
    kd = np.array([w.derivative for w in weights])
    ilim = np.array([w.integral_limit for w in weights])
    for a in (kp, ki, kd, ilim):
        a.flags.writeable = False
    return (
        kp,
        ki,
        kd,
        ilim,
        bool(np.any(kp != 1.0)),
        bool(np.any(ki != 0.0)),
        bool(np.any(kd != 0.0)),
    )


def _weighted(
    error: FloatArray,
    state: PIDState,
    dt: float,
    weights: tuple[PIDWeights, PIDWeights, PIDWeights],
    limits: FloatArray,
) -> tuple[FloatArray, PIDState]:
    """Σ k_j ε_j per axis for errors (N, 3) and the new PID state (conditional integration).

    Terms whose weights are all zero are skipped (their state is carried unchanged).
    ``error`` must be an array the caller owns and does not modify afterwards: it becomes
    the state's ``previous_error`` (and, with unit proportional weights, the sum itself).
    """
    kp, ki, kd, ilim, any_kp, any_ki, any_kd = _weight_arrays(weights)
    total = kp * error if any_kp else error
    if any_kd and state.started and dt > 0.0:
        total = total + kd * ((error - state.previous_error) / dt)
    integral = state.integral
    if any_ki:
        linear = in_linear_region(total + ki * state.integral, limits)
        integral = np.where(linear, state.integral + error * dt, state.integral)
        np.minimum(np.maximum(integral, -ilim, out=integral), ilim, out=integral)
        total = total + ki * integral
    return total, PIDState(integral, error, True)


def polar_errors(
    distance_m: FloatArray, bearing_rad: FloatArray, target_ned: NDArray[np.float64]
) -> tuple[FloatArray, FloatArray]:
    """Eq. (11): errors (N, 3) (radial, tangential, down) and the target bearings β_M (N,).

    ``distance_m``/``bearing_rad`` (N,) are the (smoothed) horizontal distance and bearing
    of the drones from C; the vertical component of the returned error is filled with 0
    (the caller knows the altitude).  ``target_ned`` (N, 3) in metres relative to C.
    """
    m = np.asarray(target_ned, dtype=np.float64)
    d_m = np.hypot(m[:, 0], m[:, 1])
    beta_m = np.arctan2(m[:, 1], m[:, 0])
    delta = bearing_rad - beta_m
    err = np.zeros((len(m), 3))
    err[:, 0] = distance_m * np.cos(delta) - d_m
    err[:, 1] = distance_m * np.sin(delta)
    return err, beta_m


def position_step(
    state: PositionLoopState,
    position_ned: NDArray[np.float64],
    target_ned: NDArray[np.float64],
    dt: float,
    config: ControllerConfig | None = None,
    *,
    repulsion_ned: NDArray[np.float64] | None = None,
    fresh: NDArray[np.bool_] | None = None,
    attraction_filter: Callable[[NDArray[np.float64]], NDArray[np.float64]] | None = None,
) -> tuple[VelocityCommand, PositionLoopState]:
    """One step of the outer loop for N drones.

    Parameters
    ----------
    state : PositionLoopState
        From :meth:`PositionLoopState.start` or the previous call.
    position_ned : (N, 3) array
        Measured (GPS) positions, m, NED relative to C.
    target_ned : (N, 3) array
        Target points M(β) on the shape, m, NED relative to C.
    dt : float
        Time since the previous call, s.
    config : ControllerConfig, optional
    repulsion_ned : (N, 3) array, optional
        Repulsive velocity of eq. (16), m/s NED, already signed (it points away from the
        neighbours; :func:`encircle.control.repulsion_velocity` computes it).  Eq. (16)
        subtracts ``Σ |V_ij| u_ij`` from the attraction; this argument is that difference's
        second term with its sign.
    fresh : (N,) bool array, optional
        Which drones have a new GPS fix this step (the smoothers only predict otherwise).
    attraction_filter : callable, optional
        Applied to the attraction ((N, 3) m/s NED, after its speed limits) before the
        repulsion is added; returns a new (N, 3) array (the formation step's approach cap,
        :func:`encircle.control.avoidance.approach_cap`).

    Returns
    -------
    (VelocityCommand, PositionLoopState)
        Velocity setpoints (N, 3) m/s NED and yaw toward C (N,) rad.  The attraction's
        horizontal norm is at most ``min(V̄x, V̄y)`` (the cruise speed), its vertical part
        ``V̄z``; the repulsion has priority: the attraction is scaled down so that the
        horizontal sum stays within ``max_speed_ms``; vertical within ``max_avoid_vz_ms``.
    """
    cfg = config if config is not None else ControllerConfig()
    pcfg: PositionLoopConfig = cfg.position
    p = np.asarray(position_ned, dtype=np.float64)
    dist_f = DoubleExponentialSmoother(cfg.smoothing)
    bear_f = DoubleExponentialSmoother(cfg.smoothing, angular=True)
    raw_d = np.hypot(p[:, 0], p[:, 1])
    raw_b = np.arctan2(p[:, 1], p[:, 0])
    d_state = dist_f.step(state.distance, raw_d, dt, fresh)
    b_state = bear_f.step(state.bearing, raw_b, dt, fresh)
    d_hat = np.maximum(dist_f.estimate(d_state), 0.0)
    psi_hat = bear_f.estimate(b_state)

    target = np.asarray(target_ned, dtype=np.float64)
    # polar_errors, with the targets' own polar form reused while the targets are unchanged
    d_m, beta_m, c, s = _target_polar(target)
    delta = psi_hat - beta_m
    err = np.empty((len(target), 3))
    err[:, 0] = d_hat * np.cos(delta) - d_m
    err[:, 1] = d_hat * np.sin(delta)
    err[:, 2] = p[:, 2] - target[:, 2]
    limits, maxima = _position_arrays(pcfg)
    weighted, pid = _weighted(
        err, state.pid, dt, (pcfg.weights_xy, pcfg.weights_xy, pcfg.weights_z), limits
    )
    v_polar = saturate(weighted, maxima, limits)
    np.negative(v_polar, out=v_polar)
    v = np.empty_like(v_polar)
    v[:, 0] = v_polar[:, 0] * c - v_polar[:, 1] * s
    v[:, 1] = v_polar[:, 0] * s + v_polar[:, 1] * c
    v[:, 2] = v_polar[:, 2]
    cruise = min(pcfg.max_vx_ms, pcfg.max_vy_ms)
    v_h = _limit_speed_inplace(v, cruise, pcfg.max_vz_ms)
    if repulsion_ned is not None:
        rep = np.array(repulsion_ned, dtype=np.float64)
        rep_h = _limit_speed_inplace(rep, pcfg.max_speed_ms, pcfg.max_avoid_vz_ms)
        # avoidance first: the attraction only gets the horizontal speed left over
        budget = np.maximum(pcfg.max_speed_ms - rep_h, 0.0)
        _limit_speed_inplace(v, budget, pcfg.max_vz_ms, v_h)
        if attraction_filter is not None:
            v = attraction_filter(v)
        v += rep
        vmax = pcfg.max_avoid_vz_ms
        np.minimum(np.maximum(v[:, 2], -vmax), vmax, out=v[:, 2])
    elif attraction_filter is not None:
        v = attraction_filter(v)
    # yaw toward C, with the target's opposite bearing within 0.5 m of C
    yaw = np.arctan2(-p[:, 1], -p[:, 0])
    near = np.hypot(p[:, 0], p[:, 1]) < 0.5
    if np.any(near):
        yaw = np.where(near, wrap_angle(beta_m + np.pi), yaw)
    return VelocityCommand(v, yaw), PositionLoopState(d_state, b_state, pid)


#: The last targets (N, 3) seen by position_step and their polar form (see _target_polar)
_TARGET_POLAR: tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray] | None = None


def _target_polar(target: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """Horizontal distance d_M, bearing β_M and cos/sin β_M (N,) of targets (N, 3) NED.

    The targets rarely change between two control steps, so the last result is kept
    with a private copy of its targets, compared bit for bit (so -0.0 differs from 0.0,
    as it does for arctan2).  The returned arrays are read-only.
    """
    global _TARGET_POLAR
    cached = _TARGET_POLAR
    bits = np.ascontiguousarray(target).view(np.uint64)
    if (
        cached is not None
        and cached[0].shape == target.shape
        and np.array_equal(cached[0].view(np.uint64), bits)
    ):
        return cached[1], cached[2], cached[3], cached[4]
    d_m = np.hypot(target[:, 0], target[:, 1])
    beta_m = np.arctan2(target[:, 1], target[:, 0])
    c, s = np.cos(beta_m), np.sin(beta_m)
    kept = target.copy()
    for a in (kept, d_m, beta_m, c, s):
        a.flags.writeable = False
    _TARGET_POLAR = (kept, d_m, beta_m, c, s)
    return d_m, beta_m, c, s


@functools.lru_cache(maxsize=16)
def _position_arrays(pcfg: PositionLoopConfig) -> tuple[FloatArray, FloatArray]:
    """The (read-only) limits D̄ and maxima V̄ (3,) of the position loop's three axes."""
    limits = np.array([pcfg.lim_dx_m, pcfg.lim_dy_m, pcfg.lim_dz_m])
    maxima = np.array([pcfg.max_vx_ms, pcfg.max_vy_ms, pcfg.max_vz_ms])
    limits.flags.writeable = False
    maxima.flags.writeable = False
    return limits, maxima


@functools.lru_cache(maxsize=16)
def _velocity_limits(vcfg: VelocityLoopConfig) -> FloatArray:
    """The (read-only) limits V̄x, V̄y, V̄z (3,) of the velocity loop."""
    limits = np.array([vcfg.lim_vx_ms, vcfg.lim_vy_ms, vcfg.lim_vz_ms])
    limits.flags.writeable = False
    return limits


def _limit_speed_inplace(
    out: FloatArray,
    max_horizontal: float | FloatArray,
    max_vertical: float,
    horizontal: FloatArray | None = None,
) -> FloatArray:
    """Limit the horizontal norm to ``h_max`` and the vertical part to ``v_max``, in place.

    ``horizontal`` (N,) is ``hypot(out[:, 0], out[:, 1])`` if the caller has it.  Returns
    that norm after the scaling (recomputed only for the rows that were scaled).
    """
    h = np.hypot(out[:, 0], out[:, 1]) if horizontal is None else horizontal
    scale = np.minimum(1.0, max_horizontal / np.maximum(h, 1e-12))
    out[:, 0] *= scale
    out[:, 1] *= scale
    np.minimum(np.maximum(out[:, 2], -max_vertical), max_vertical, out=out[:, 2])
    scaled = np.flatnonzero(scale < 1.0)
    if len(scaled):
        h = h.copy()
        h[scaled] = np.hypot(out[scaled, 0], out[scaled, 1])
    return h


def velocity_step(
    state: PIDState,
    velocity_setpoint_ned: NDArray[np.float64],
    velocity_ned: NDArray[np.float64],
    yaw_rad: NDArray[np.float64],
    yaw_setpoint_rad: NDArray[np.float64],
    dt: float,
    config: ControllerConfig | None = None,
) -> tuple[AttitudeCommand, PIDState]:
    """One step of the inner loop for N drones.

    From :data:`FLEET_FROM` drones on, the same arithmetic runs as one compiled loop
    (:mod:`encircle.vehicle._kernels`): the same values, bit for bit.

    Parameters
    ----------
    state : PIDState
        ``PIDState.zeros(N)`` or the previous call's.
    velocity_setpoint_ned, velocity_ned : (N, 3) arrays
        Setpoint and measured velocity, m/s NED.
    yaw_rad : (N,) array
        Measured yaw (rad), used to turn the error into the drone's frame.
    yaw_setpoint_rad : (N,) array
        Passed through as the yaw command Ψ.
    dt : float
        Time step, s.

    Returns
    -------
    (AttitudeCommand, PIDState)
        ``|pitch| <= Θ̄``, ``|roll| <= Φ̄``, ``|Az - g| <= Āz`` always.
    """
    cfg = config if config is not None else ControllerConfig()
    vcfg: VelocityLoopConfig = cfg.velocity
    yaw_cmd = np.array(yaw_setpoint_rad, dtype=np.float64)
    if len(state.integral) >= FLEET_FROM:  # the compiled loop: the same values
        from encircle.vehicle import _kernels

        kp, ki, kd, ilim, any_kp, any_ki, any_kd = _weight_arrays(
            (vcfg.weights_xy, vcfg.weights_xy, vcfg.weights_z)
        )
        roll, pitch, az, body, integral = _kernels.velocity_loop(  # (made contiguous there)
            np.asarray(velocity_setpoint_ned),
            np.asarray(velocity_ned),
            np.asarray(yaw_rad),
            state.integral,
            state.previous_error,
            (kp, ki, kd, ilim, any_kp, any_kd and state.started and dt > 0.0, any_ki),
            _velocity_limits(vcfg),
            (
                dt,
                vcfg.max_pitch_rad,
                vcfg.lim_vx_ms,
                vcfg.max_roll_rad,
                vcfg.lim_vy_ms,
                vcfg.max_az_ms2,
                vcfg.lim_vz_ms,
                cfg.gravity_ms2,
            ),
        )
        return AttitudeCommand(roll, pitch, yaw_cmd, az), PIDState(integral, body, True)
    e = np.asarray(velocity_setpoint_ned, dtype=np.float64) - np.asarray(
        velocity_ned, dtype=np.float64
    )
    psi = np.asarray(yaw_rad, dtype=np.float64)
    c, s = np.cos(psi), np.sin(psi)
    body = np.empty_like(e)
    body[:, 0] = c * e[:, 0] + s * e[:, 1]
    body[:, 1] = -s * e[:, 0] + c * e[:, 1]
    body[:, 2] = e[:, 2]
    limits = _velocity_limits(vcfg)
    weighted, new_state = _weighted(
        body, state, dt, (vcfg.weights_xy, vcfg.weights_xy, vcfg.weights_z), limits
    )
    pitch = -saturate(weighted[:, 0], vcfg.max_pitch_rad, vcfg.lim_vx_ms)
    roll = saturate(weighted[:, 1], vcfg.max_roll_rad, vcfg.lim_vy_ms)
    az = saturate(-weighted[:, 2], vcfg.max_az_ms2, vcfg.lim_vz_ms, cfg.gravity_ms2)
    return AttitudeCommand(roll, pitch, yaw_cmd, az), new_state

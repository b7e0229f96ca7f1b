"""Compiled loops of the simulated vehicles of a fleet (numba, compiled once and cached).

The fleet simulator steps every vehicle's velocity loop and closed-loop dynamics at each
physics step (50 Hz): :func:`encircle.control.velocity_step` and
:meth:`encircle.vehicle.model.QuadrotorModel.step`.  As numpy passes these are some 70
array operations a step, whose per-call overhead dominates up to a few thousand drones.
Here each is one pass over the drones.

Each loop computes *exactly* what the numpy function computes, in the same order: the
same float expressions and associations (``((cr·sp)·cy) + sr·sy``), numpy's NaN rules
for ``minimum``/``maximum`` (:func:`_lo`, :func:`_hi`), the same wrap of angles, and no
random draw (the caller draws the gusts with numpy, as the numpy function does, and hands
them in).  ``cos``/``sin`` are the C library's, which numpy's float64 ``cos``/``sin``
also are on the platforms encircle is tested on.  The numpy functions stay the reference
and the path of small fleets (below
:data:`encircle.control.cascade.FLEET_FROM` drones: a single simulated
copter, and a drone process, never load numba); ``tests/flight/test_vehicle_kernels.py``
checks the two against each other.

These are simulated vehicles only: nothing here runs on a drone.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from encircle._numba import jit as _jit

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

_TWO_PI = 2.0 * math.pi


@_jit
def _hi(a: float, b: float) -> float:
    """``np.maximum`` of two floats (NaN if either is)."""
    return a if (a >= b or a != a) else b


@_jit
def _lo(a: float, b: float) -> float:
    """``np.minimum`` of two floats (NaN if either is)."""
    return a if (a <= b or a != a) else b


@_jit
def _wrap(a: float) -> float:
    """:func:`encircle.control.smoothing.wrap_angle` of one angle (rad, to [-π, π))."""
    out: float = np.fmod(a + math.pi, _TWO_PI)
    if out < 0.0:
        out += _TWO_PI
    return out - math.pi


@_jit
def _quad(
    pos: FloatArray,
    vel: FloatArray,
    att: FloatArray,
    thrust: FloatArray,
    gust: FloatArray,
    armed: BoolArray,
    roll_c: FloatArray,
    pitch_c: FloatArray,
    yaw_c: FloatArray,
    az_c: FloatArray,
    draws: FloatArray,
    mean: FloatArray,
    consts: FloatArray,
    out_pos: FloatArray,
    out_vel: FloatArray,
    out_att: FloatArray,
    out_thrust: FloatArray,
    out_gust: FloatArray,
) -> None:
    k_att, tilt, tau_yaw, rate, dt = consts[0], consts[1], consts[2], consts[3], consts[4]
    max_thrust, k_t, gust_a, sigma, vertical = consts[5], consts[6], consts[7], consts[8], consts[9]
    drag_lin, drag_q, g, ground = consts[10], consts[11], consts[12], consts[13]
    new_gust = draws.shape[0] == pos.shape[0]
    grounded_model = math.isfinite(ground)
    for i in range(pos.shape[0]):
        roll = att[i, 0] + (_lo(_hi(roll_c[i], -tilt), tilt) - att[i, 0]) * k_att
        pitch = att[i, 1] + (_lo(_hi(pitch_c[i], -tilt), tilt) - att[i, 1]) * k_att
        yaw_rate = _lo(_hi(_wrap(yaw_c[i] - att[i, 2]) / tau_yaw, -rate), rate)
        yaw = _wrap(att[i, 2] + yaw_rate * dt)
        out_att[i, 0] = roll
        out_att[i, 1] = pitch
        out_att[i, 2] = yaw
        cr, sr = math.cos(roll), math.sin(roll)
        cp, sp = math.cos(pitch), math.sin(pitch)
        cy, sy = math.cos(yaw), math.sin(yaw)
        crcp = cr * cp
        t_cmd = _lo(_hi(az_c[i] / _hi(crcp, 0.3), 0.0), max_thrust)
        t = thrust[i] + (t_cmd - thrust[i]) * k_t
        if not armed[i]:
            t = 0.0
        out_thrust[i] = t
        if new_gust:
            gx = gust[i, 0] * gust_a + draws[i, 0] * sigma
            gy = gust[i, 1] * gust_a + draws[i, 1] * sigma
            gz = gust[i, 2] * gust_a + draws[i, 2] * sigma * vertical
            out_gust[i, 0] = gx
            out_gust[i, 1] = gy
            out_gust[i, 2] = gz
        else:
            gx, gy, gz = gust[i, 0], gust[i, 1], gust[i, 2]
        ax = vel[i, 0] - (mean[0] + gx)
        ay = vel[i, 1] - (mean[1] + gy)
        az = vel[i, 2] - (mean[2] + gz)
        crsp = cr * sp
        mt = -t
        acc_x = mt * (crsp * cy + sr * sy) - drag_lin * ax
        acc_y = mt * (crsp * sy - sr * cy) - drag_lin * ay
        acc_z = (mt * crcp + g) - drag_lin * az
        if drag_q > 0.0:
            k = drag_q * math.sqrt(ax * ax + ay * ay + az * az)
            acc_x -= k * ax
            acc_y -= k * ay
            acc_z -= k * az
        vx = vel[i, 0] + acc_x * dt
        vy = vel[i, 1] + acc_y * dt
        vz = vel[i, 2] + acc_z * dt
        px = pos[i, 0] + vx * dt
        py = pos[i, 1] + vy * dt
        pz = pos[i, 2] + vz * dt
        if grounded_model and pz >= ground:
            pz = ground
            vx = _lo(vx, 0.0) * 0.0
            vy = _lo(vy, 0.0) * 0.0
            vz = _lo(vz, 0.0) * 1.0
        out_vel[i, 0] = vx
        out_vel[i, 1] = vy
        out_vel[i, 2] = vz
        out_pos[i, 0] = px
        out_pos[i, 1] = py
        out_pos[i, 2] = pz


def _plain(x: FloatArray | float, n: int) -> FloatArray:
    """``x`` as a writable C-contiguous float64 (n,) array (one type for the loop: no
    signature is compiled in flight), without a copy when it is one."""
    a = np.asarray(x, dtype=np.float64)
    if a.shape == (n,) and a.flags.c_contiguous and a.flags.writeable:
        return a
    return np.array(np.broadcast_to(a, (n,)))


def quad_step(
    pos: FloatArray,
    vel: FloatArray,
    att: FloatArray,
    thrust: FloatArray,
    gust: FloatArray,
    armed: BoolArray,
    command: tuple[FloatArray, FloatArray, FloatArray, FloatArray],
    draws: FloatArray | None,
    mean: FloatArray,
    consts: tuple[float, ...],
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]:
    """The closed-loop dynamics of :meth:`encircle.vehicle.model.QuadrotorModel.step`.

    ``pos``/``vel``/``att``/``gust`` (N, 3), ``thrust`` (N,), ``armed`` (N,) the state;
    ``command`` roll, pitch, yaw (rad) and Az (m/s²), each (N,); ``draws`` (N, 3) the
    gusts' standard normal draws (None: the gusts are held); ``mean`` (3,) the mean wind
    (m/s NED); ``consts`` k_att, max tilt, τ_yaw, max yaw rate, dt, T_max, k_T, the
    gusts' a, σ and vertical fraction, the two drag coefficients, g and the ground's z
    (inf: none).  Returns new (position, velocity, attitude, thrust, gust) arrays (the
    gust array is ``gust`` itself when it is held).
    """
    n = pos.shape[0]
    out = (np.empty((n, 3)), np.empty((n, 3)), np.empty((n, 3)), np.empty(n))
    new_gust = np.empty((n, 3)) if draws is not None else gust
    c = [_plain(x, n) for x in command]
    _quad(
        pos,
        vel,
        att,
        thrust,
        gust,
        np.ascontiguousarray(armed, dtype=np.bool_),
        c[0],
        c[1],
        c[2],
        c[3],
        draws if draws is not None else np.empty((0, 3)),
        mean,
        np.array(consts, dtype=np.float64),
        *out,
        new_gust,
    )
    return out[0], out[1], out[2], out[3], new_gust


@_jit
def _velocity(
    sp: FloatArray,
    v: FloatArray,
    psi: FloatArray,
    integral: FloatArray,
    previous: FloatArray,
    kp: FloatArray,
    ki: FloatArray,
    kd: FloatArray,
    ilim: FloatArray,
    limits: FloatArray,
    flags: NDArray[np.bool_],
    consts: FloatArray,
    out_cmd: FloatArray,
    out_body: FloatArray,
    out_integral: FloatArray,
) -> None:
    any_kp, use_kd, any_ki = flags[0], flags[1], flags[2]
    dt, max_pitch, lim_x, max_roll = consts[0], consts[1], consts[2], consts[3]
    lim_y, max_az, lim_z, g = consts[4], consts[5], consts[6], consts[7]
    top_x, top_y, top_z = max_pitch / lim_x, max_roll / lim_y, max_az / lim_z
    total = np.empty(3)
    for i in range(sp.shape[0]):
        e0 = sp[i, 0] - v[i, 0]
        e1 = sp[i, 1] - v[i, 1]
        e2 = sp[i, 2] - v[i, 2]
        c, s = math.cos(psi[i]), math.sin(psi[i])
        out_body[i, 0] = c * e0 + s * e1
        out_body[i, 1] = -s * e0 + c * e1
        out_body[i, 2] = e2
        for k in range(3):
            b = out_body[i, k]
            t = kp[k] * b if any_kp else b
            if use_kd:
                t = t + kd[k] * ((b - previous[i, k]) / dt)
            if any_ki:
                w = integral[i, k]
                if abs(t + ki[k] * w) <= limits[k]:
                    w = w + b * dt
                w = _lo(_hi(w, -ilim[k]), ilim[k])
                out_integral[i, k] = w
                t = t + ki[k] * w
            total[k] = t
        out_cmd[0, i] = _lo(_hi(total[1] * top_y, -max_roll), max_roll) + 0.0
        out_cmd[1, i] = -(_lo(_hi(total[0] * top_x, -max_pitch), max_pitch) + 0.0)
        out_cmd[2, i] = _lo(_hi(-total[2] * top_z, -max_az), max_az) + g


def velocity_loop(
    setpoint: FloatArray,
    velocity: FloatArray,
    yaw: FloatArray,
    integral: FloatArray,
    previous: FloatArray,
    weights: tuple[FloatArray, FloatArray, FloatArray, FloatArray, bool, bool, bool],
    limits: FloatArray,
    consts: tuple[float, ...],
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]:
    """The velocity loop of :func:`encircle.control.velocity_step` for N drones.

    ``setpoint``/``velocity`` (N, 3) m/s NED, ``yaw`` (N,) rad, ``integral``/``previous``
    (N, 3) the PID state; ``weights`` kp, ki, kd, the integral limits (3,) and whether
    any kp != 1, the derivative is on (some kd != 0, a started state, dt > 0) and any
    ki != 0; ``limits`` (3,) the loop's V̄; ``consts`` dt, Θ̄, V̄x, Φ̄, V̄y, Āz, V̄z, g.
    Returns roll, pitch, Az (N,) and the error in the body frame (N, 3), which is the
    new previous error, and the new integral (``integral`` itself without ki).
    """
    n = setpoint.shape[0]
    kp, ki, kd, ilim, any_kp, use_kd, any_ki = weights
    cmd = np.empty((3, n))
    body = np.empty((n, 3))
    new_integral = np.empty((n, 3)) if any_ki else integral
    _velocity(
        setpoint,
        velocity,
        np.ascontiguousarray(yaw, dtype=np.float64),
        integral,
        previous,
        kp,
        ki,
        kd,
        ilim,
        limits,
        np.array([any_kp, use_kd, any_ki]),
        np.array(consts, dtype=np.float64),
        cmd,
        body,
        new_integral,
    )
    return cmd[0], cmd[1], cmd[2], body, new_integral


def warm() -> None:
    """Load (or, on a machine's first run, compile) both loops now, on inputs of the
    types the simulator passes, so that a flight's first step does not pay for it."""
    a = np.zeros((1, 3))
    f = np.zeros(1)
    fixed = np.ones(3)  # the mean wind and the loop's weights and limits: read-only
    fixed.flags.writeable = False
    armed = np.zeros(1, dtype=np.bool_)
    consts = (1.0,) * 13 + (math.inf,)
    for draws in (None, a):
        quad_step(a, a, a, f, a, armed, (f, f, f, f), draws, fixed, consts)
    weights = (fixed, fixed, fixed, fixed, True, True, True)
    velocity_loop(a, a, f, a, a, weights, fixed, (1.0,) * 8)


__all__ = ["quad_step", "velocity_loop", "warm"]

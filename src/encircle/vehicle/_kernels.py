"""Compiled loops of the simulated vehicles of a fleet (numba, compiled once and cached).

The fleet simulator steps every vehicle's velocity loop, closed-loop dynamics and
sensors at each physics step (50 Hz): :func:`encircle.control.velocity_step`,
:meth:`encircle.vehicle.model.QuadrotorModel.step` and, with the default sensors (the
baro as the height source, the fused estimate), :meth:`~encircle.vehicle.model.
QuadrotorModel.gps_step`.  As numpy passes these are over a hundred array operations a step,
whose per-call overhead dominates up to a few thousand drones.  Here each is one or two
passes over the drones.

Each loop computes *exactly* what the numpy function computes, in the same order: the
same float expressions and associations (``((cr·sp)·cy) + sr·sy``), numpy's NaN rules
for ``minimum``/``maximum`` (:func:`_lo`, :func:`_hi`), the same wrap of angles, and no
random draw (the caller draws with numpy, the same draws in the same order as the numpy
function, and hands them in).  ``cos``/``sin`` are the C library's, which numpy's
float64 ``cos``/``sin`` also are on the platforms encircle is tested on.  The numpy
functions stay the reference and the path of small fleets (below
:data:`encircle.control.cascade.FLEET_FROM` drones: a single simulated copter, and a
drone process, never load numba); ``tests/flight/test_vehicle_kernels.py`` checks the
two against each other, bit for bit.

These are simulated vehicles only: nothing here runs on a drone.
"""

from __future__ import annotations

import math
from typing import Any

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


def _c(a: NDArray[Any], dtype: type[np.generic] = np.float64) -> NDArray[Any]:
    """``a`` as a writable C-contiguous ``dtype`` array (one type per argument for the
    loops: no signature is compiled in flight), without a copy when it is one."""
    if a.dtype == dtype and a.flags.c_contiguous and a.flags.writeable:
        return a
    return np.array(a, dtype=dtype, order="C")


def _plain(x: FloatArray | float, n: int) -> FloatArray:
    """``x`` (a scalar or (n,)) as :func:`_c` makes it, broadcast to (n,)."""
    a = np.asarray(x, dtype=np.float64)
    return _c(a) if a.shape == (n,) else np.array(np.broadcast_to(a, (n,)))


def quad_step(
    state: tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray, BoolArray],
    command: tuple[FloatArray, FloatArray, FloatArray, FloatArray],
    draws: FloatArray | None,
    mean: FloatArray,
    consts: tuple[float, ...],
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]:
    """The closed-loop dynamics of :meth:`encircle.vehicle.model.QuadrotorModel.step`.

    ``state`` position, velocity, attitude (N, 3), thrust (N,), gust (N, 3) and armed
    (N,) bool; ``command`` roll, pitch, yaw (rad) and Az (m/s²), each (N,); ``draws``
    (N, 3) the gusts' standard normal draws (None: the gusts are held); ``mean`` (3,) the
    mean wind (m/s NED); ``consts`` k_att, max tilt, τ_yaw, max yaw rate, dt, T_max,
    k_T, the gusts' a, σ and vertical fraction, the two drag coefficients, g and the
    ground's z (inf: none).  Returns new (position, velocity, attitude, thrust, gust)
    arrays (the gust array is the state's own when it is held).
    """
    pos, vel, att, thrust, gust, armed = state
    n = pos.shape[0]
    out = (np.empty((n, 3)), np.empty((n, 3)), np.empty((n, 3)), np.empty(n))
    new_gust = np.empty((n, 3)) if draws is not None else gust
    roll, pitch, yaw, az = (_plain(x, n) for x in command)
    _quad(
        _c(pos),
        _c(vel),
        _c(att),
        _c(thrust),
        _c(gust),
        _c(np.asarray(armed), np.bool_),
        roll,
        pitch,
        yaw,
        az,
        draws if draws is not None else np.empty((0, 3)),
        _c(mean),
        np.array(consts, dtype=np.float64),
        out[0],
        out[1],
        out[2],
        out[3],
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
        _c(setpoint),
        _c(velocity),
        _c(yaw),
        _c(integral),
        _c(previous),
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


@_jit
def _gps_schedule(
    phase: FloatArray,
    outage: FloatArray,
    b_phase: FloatArray,
    u: FloatArray,
    consts: FloatArray,
    out_phase: FloatArray,
    out_outage: FloatArray,
    out_b_phase: FloatArray,
    fresh: BoolArray,
    due: BoolArray,
) -> tuple[int, int]:
    dt, period, p_start, duration, b_period = consts[0], consts[1], consts[2], consts[3], consts[4]
    dropouts = u.shape[0] == phase.shape[0]
    k = kb = 0
    for i in range(phase.shape[0]):
        ph = phase[i] - dt
        f = ph <= 0.0
        if f:
            ph += period
        out_phase[i] = ph
        o = _hi(outage[i] - dt, 0.0)
        if dropouts and u[i] < p_start and o <= 0.0:
            o = duration
        out_outage[i] = o
        f = f and o <= 0.0
        fresh[i] = f
        k += f
        bp = b_phase[i] - dt
        d = bp <= 0.0
        if d:
            bp += b_period
        out_b_phase[i] = bp
        due[i] = d
        kb += d
    return k, kb


@_jit
def _gps_fuse(
    pos: FloatArray,
    vel: FloatArray,
    bias: FloatArray,
    bias_draws: FloatArray,
    fix: FloatArray,
    noise: FloatArray,
    glitch: FloatArray,
    vel_draws: FloatArray,
    age: FloatArray,
    fresh: BoolArray,
    due: BoolArray,
    drift: FloatArray,
    reading: FloatArray,
    baro_draws: FloatArray,
    estimate: FloatArray,
    variance: FloatArray,
    consts: FloatArray,
    out_bias: FloatArray,
    out_fix: FloatArray,
    out_vel: FloatArray,
    out_age: FloatArray,
    out_drift: FloatArray,
    out_reading: FloatArray,
    out_estimate: FloatArray,
    out_variance: FloatArray,
) -> None:
    dt, bias_a, bias_std, bias_s = consts[0], consts[1], consts[2], consts[3]
    nh, nv, vn, drift_a, drift_c = consts[4], consts[5], consts[6], consts[7], consts[8]
    noise_b, qdt, r_h, r_b = consts[9], consts[10], consts[11], consts[12]
    new_bias = bias_draws.shape[0] == pos.shape[0]
    noisy_vel = vel_draws.shape[0] == pos.shape[0]
    glitching = glitch.shape[0] == pos.shape[0]
    kf = kb = 0
    for i in range(pos.shape[0]):
        for a in range(3):
            b = bias[i, a]
            if new_bias:
                b = b * bias_a + bias_draws[i, a] * bias_std * bias_s
                out_bias[i, a] = b
            v = vel_draws[i, a] * vn + vel[i, a] if noisy_vel else vel[i, a]
            out_vel[i, a] = v
            out_estimate[i, a] = estimate[i, a] + v * dt
        if fresh[i]:
            out_fix[i, 0] = (pos[i, 0] + out_bias[i, 0]) + noise[kf, 0] * nh
            out_fix[i, 1] = (pos[i, 1] + out_bias[i, 1]) + noise[kf, 1] * nh
            out_fix[i, 2] = (pos[i, 2] + out_bias[i, 2]) + noise[kf, 2] * nv
            if glitching:
                for a in range(3):
                    out_fix[i, a] += glitch[i, a]
            kf += 1
            out_age[i] = 0.0
        else:
            for a in range(3):
                out_fix[i, a] = fix[i, a]
            out_age[i] = age[i] + dt
        var_h = variance[i, 0] + qdt
        var_v = variance[i, 1] + qdt
        if fresh[i]:
            total = var_h + r_h
            gain = var_h / total if total > 0.0 else 1.0
            var_h = (1.0 - gain) * var_h
            for a in range(2):
                p = out_estimate[i, a]
                out_estimate[i, a] = p + gain * (out_fix[i, a] - p)
        d = drift[i]
        z_b = reading[i]
        if due[i]:
            d = d * drift_a + baro_draws[kb, 0] * drift_c
            z_b = (pos[i, 2] + d) + baro_draws[kb, 1] * noise_b
            kb += 1
            total = var_v + r_b
            gain = var_v / total if total > 0.0 else 1.0
            var_v = (1.0 - gain) * var_v
            z = out_estimate[i, 2]
            out_estimate[i, 2] = z + gain * (z_b - z)
        out_drift[i] = d
        out_reading[i] = z_b
        out_variance[i, 0] = var_h
        out_variance[i, 1] = var_v


def gps_schedule(
    phase: FloatArray,
    outage: FloatArray,
    b_phase: FloatArray,
    u: FloatArray | None,
    consts: tuple[float, ...],
) -> tuple[FloatArray, FloatArray, FloatArray, BoolArray, BoolArray, int, int]:
    """The receivers' and baros' schedules of one step of
    :meth:`encircle.vehicle.model.QuadrotorModel.gps_step` (baro height, fused estimate).

    ``phase``/``outage``/``b_phase`` (N,) s the time to the next fix, left in a dropout
    and to the next baro reading; ``u`` (N,) the dropouts' uniform draws (None: no
    dropouts are drawn); ``consts`` dt, the fix period, a dropout's onset probability in
    the step, its duration and the baro's period (s).  Returns the new three (N,), the
    fresh fixes and the baro readings due (N,) bool, and their counts.
    """
    n = phase.shape[0]
    out = (np.empty(n), np.empty(n), np.empty(n))
    fresh = np.empty(n, dtype=np.bool_)
    due = np.empty(n, dtype=np.bool_)
    k, kb = _gps_schedule(
        _c(phase),
        _c(outage),
        _c(b_phase),
        u if u is not None else np.empty(0),
        np.array(consts, dtype=np.float64),
        *out,
        fresh,
        due,
    )
    return out[0], out[1], out[2], fresh, due, int(k), int(kb)


def gps_fuse(
    arrays: tuple[FloatArray, ...],
    fresh: BoolArray,
    due: BoolArray,
    draws: tuple[FloatArray | None, FloatArray, FloatArray | None, FloatArray],
    glitch: FloatArray | None,
    consts: tuple[float, ...],
) -> tuple[FloatArray, ...]:
    """The fixes, sensors and estimate of one step of
    :meth:`encircle.vehicle.model.QuadrotorModel.gps_step` (baro height, fused estimate).

    ``arrays``: the true position and velocity (N, 3), then the receivers' bias (N, 3),
    held fixes (N, 3) and fix ages (N,), the baros' drift and reading (N,), the estimate
    (N, 3) and its variance (N, 2); ``fresh``/``due`` (N,) from :func:`gps_schedule`;
    ``draws`` the standard normal draws of the bias (N, 3) or None, the fixes' noise
    (K, 3), the velocity noise (N, 3) or None and the baros (KB, 2); ``glitch`` (N, 3) m
    the glitches' offsets while glitching, else None; ``consts`` dt, the bias's a, σ and
    sqrt(1 - a²), σ_h, σ_v, the velocity noise σ, the drift's a and σ·sqrt(1 - a²), the
    baro's σ, q·dt, σ_h² and σ_b².  Returns the new bias (``arrays``' own when it is not
    drawn), fixes, velocity estimate, ages, drift, readings, estimate and variance.
    """
    pos, vel, bias, fix, age, drift, reading, estimate, variance = (_c(a) for a in arrays)
    n = pos.shape[0]
    empty3 = np.empty((0, 3))
    bias_draws, noise, vel_draws, baro_draws = draws
    out = (
        np.empty((n, 3)) if bias_draws is not None else bias,
        np.empty((n, 3)),
        np.empty((n, 3)),
        np.empty(n),
        np.empty(n),
        np.empty(n),
        np.empty((n, 3)),
        np.empty((n, 2)),
    )
    _gps_fuse(
        pos,
        vel,
        bias,
        bias_draws if bias_draws is not None else empty3,
        fix,
        noise,
        _c(glitch) if glitch is not None else empty3,
        vel_draws if vel_draws is not None else empty3,
        age,
        _c(fresh, np.bool_),
        _c(due, np.bool_),
        drift,
        reading,
        baro_draws,
        estimate,
        variance,
        np.array(consts, dtype=np.float64),
        *out,
    )
    return out


def warm() -> None:
    """Load (or, on a machine's first run, compile) every loop now, on inputs of the
    types the simulator passes, so that a flight's first step does not pay for it."""
    a = np.zeros((1, 3))
    f = np.zeros(1)
    fixed = np.ones(3)  # the mean wind and the loop's weights and limits: read-only
    fixed.flags.writeable = False
    armed = np.zeros(1, dtype=np.bool_)
    consts = (1.0,) * 13 + (math.inf,)
    for draws in (None, a):
        quad_step((a, a, a, f, a, armed), (f, f, f, f), draws, fixed, consts)
    weights = (fixed, fixed, fixed, fixed, True, True, True)
    velocity_loop(a, a, f, a, a, weights, fixed, (1.0,) * 8)
    for u in (None, f):
        gps_schedule(f, f, f, u, (1.0,) * 5)
    b = np.zeros(1, dtype=np.bool_)
    arrays = (a, a, a, a, f, f, f, a, np.zeros((1, 2)))
    for maybe in (None, a):
        gps_fuse(arrays, b, b, (maybe, a, maybe, np.zeros((1, 2))), maybe, (1.0,) * 13)


__all__ = ["gps_fuse", "gps_schedule", "quad_step", "velocity_loop", "warm"]

"""Position hold of the vehicle model in strong wind, with the default controller and variants.

Run: ``python benchmarks/bench_wind_hold.py`` — prints one JSON document (about 1 minute).

64 drones hold fixed targets on a 20 m circle, 10 m above C, yawed toward C (so the wind
hits each drone at a different body angle), for 80 s; the first 30 s are not measured.
The air: a mean wind of 6, 8 or 10 m/s blowing toward 40° (north-east) plus Dryden gusts
of 2 m/s std (scale length 100 m, :meth:`encircle.vehicle.model.WindConfig.dryden`).  The
loop is the simulator's control path without avoidance: ``position_step`` →
``velocity_step`` → ``QuadrotorModel.step`` on true positions (no GPS error, to isolate
the wind).  Reported: horizontal error RMS, 95th percentile and max (m), and the largest tilt (deg).

Controllers: the defaults of ``encircle.control.config``; the defaults with the velocity
loop's integral weight at its previous 0.4 (1/s, now 1.0); the defaults with the velocity
loop's integral limit raised (2 → 4 m/s·s); and with the attitude limits raised as well
(Θ̄ = Φ̄ 25° → 35°), once with the saturation slope kept (V̄x = V̄y 1.75 → 2.45 m/s).
(The defaults already have the limit 4 and 35°: those variants are the defaults now.)
Also a steady 10 m/s wind without gusts, for the first two (the integral limit alone).
Target ("pass"): the default controller holds at 6 m/s and the 35° variant at 10 m/s,
where "holds" is p95 <= 1 m and max <= 2 m.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import json  # noqa: E402
import math  # noqa: E402
from dataclasses import replace  # noqa: E402
from typing import Any  # noqa: E402

import numpy as np  # noqa: E402

from encircle.control import ControllerConfig, PIDState  # noqa: E402
from encircle.control.cascade import PositionLoopState, position_step, velocity_step  # noqa: E402
from encircle.vehicle.model import QuadrotorModel, QuadrotorParams, QuadState, WindConfig  # noqa: E402

N = 64
DURATION_S = 80.0
SETTLE_S = 30.0
DT = 0.02
GUST_MS = 2.0
SCALE_LENGTH_M = 100.0
WIND_FROM_RAD = 0.7


def hold(
    speed_ms: float, config: ControllerConfig, seed: int = 0, gust_ms: float = GUST_MS
) -> dict[str, float]:
    """Fly the hold of the module docstring; errors in m, tilt in degrees."""
    rng = np.random.default_rng(seed)
    ang = np.linspace(0.0, 2.0 * math.pi, N, endpoint=False)
    target = np.c_[20.0 * np.cos(ang), 20.0 * np.sin(ang), np.full(N, -10.0)]
    mean = (speed_ms * math.cos(WIND_FROM_RAD), speed_ms * math.sin(WIND_FROM_RAD), 0.0)
    model = QuadrotorModel(
        QuadrotorParams(wind=WindConfig.dryden(mean, gust_ms / speed_ms, SCALE_LENGTH_M))
    )
    state = QuadState.at_rest(target, np.arctan2(-target[:, 1], -target[:, 0]), hovering=True)
    pos_loop = PositionLoopState.start(state.position_ned)
    vel_loop = PIDState.zeros(N)
    errors: list[np.ndarray[Any, np.dtype[np.float64]]] = []
    tilt = 0.0
    for k in range(round(DURATION_S / DT)):
        vcmd, pos_loop = position_step(pos_loop, state.position_ned, target, DT, config)
        att, vel_loop = velocity_step(
            vel_loop,
            vcmd.velocity_ned,
            state.velocity_ned,
            state.attitude_rad[:, 2],
            vcmd.yaw_rad,
            DT,
            config,
        )
        state = model.step(state, att, DT, rng)
        if k * DT >= SETTLE_S:
            d = state.position_ned[:, :2] - target[:, :2]
            errors.append(np.hypot(d[:, 0], d[:, 1]))
            tilt = max(
                tilt, float(np.hypot(state.attitude_rad[:, 0], state.attitude_rad[:, 1]).max())
            )
    e = np.array(errors)
    return {
        "rms_m": float(np.sqrt(np.mean(e * e))),
        "p95_m": float(np.percentile(e, 95)),
        "max_m": float(e.max()),
        "max_tilt_deg": math.degrees(tilt),
    }


def variants() -> dict[str, ControllerConfig]:
    base = ControllerConfig()
    vel = base.velocity
    integral = replace(vel, weights_xy=replace(vel.weights_xy, integral_limit=4.0))
    tilt = replace(integral, max_pitch_rad=math.radians(35.0), max_roll_rad=math.radians(35.0))
    slope = replace(tilt, lim_vx_ms=2.45, lim_vy_ms=2.45)
    previous = replace(vel, weights_xy=replace(vel.weights_xy, integral=0.4))
    return {
        "default": base,
        "integral_weight_0.4": replace(base, velocity=previous),
        "integral_limit_4": replace(base, velocity=integral),
        "integral_limit_4_tilt_35deg": replace(base, velocity=tilt),
        "integral_limit_4_tilt_35deg_same_slope": replace(base, velocity=slope),
    }


def _holds(r: dict[str, float]) -> bool:
    return r["p95_m"] <= 1.0 and r["max_m"] <= 2.0


def main() -> None:
    out: dict[str, Any] = {
        "setup": {
            "drones": N,
            "duration_s": DURATION_S,
            "measured_after_s": SETTLE_S,
            "gust_std_ms": GUST_MS,
            "scale_length_m": SCALE_LENGTH_M,
        }
    }
    for name, cfg in variants().items():
        out[name] = {f"{speed:g}_ms": hold(speed, cfg) for speed in (6.0, 8.0, 10.0)}
    for name in ("default", "integral_limit_4"):
        out[name]["10_ms_no_gusts"] = hold(10.0, variants()[name], gust_ms=0.0)
    out["target_default_holds_6_ms"] = {"pass": _holds(out["default"]["6_ms"])}
    out["target_tilt_35deg_holds_10_ms"] = {
        "pass": _holds(out["integral_limit_4_tilt_35deg"]["10_ms"])
    }
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()

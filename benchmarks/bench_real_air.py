"""Formation accuracy in strong air: the real-air issue's 30-drone astroid over 3 seeds.

Run: ``python benchmarks/bench_real_air.py [--seeds 1 2 3] [--state medium|direct]
[--height baro|gps]``; prints one JSON document with the measured figures and a ``pass``
boolean per target.

The flight: 30 drones on an astroid of scale 40 m, a mean wind of 6.7 m/s (6 m/s north,
3 m/s east) with 2 m/s Ornstein-Uhlenbeck (Dryden first-order) gusts, GPS white noise
σ 0.5 m horizontal and vertical with a 0.3 m Gauss-Markov bias per axis, the height from
the barometer (``[baro]`` defaults: 0.1 m noise, 0.1 m drift over 1800 s, zeroed at
take-off; ``--height gps``: from the fix, the model before the baro), 20 % loss on the
protocol and on the state datagrams (state on the medium by default), 3 drones leaving
(announced) at 50 s, one crashing silently at 60 s, 4 joining at 75 s; 130 s in all.
Figures over the last 10 s (formation error against the true positions, the spacing error
of :mod:`encircle.sim.metrics`), minimum separation and collisions over the whole run.

Targets: formation RMS <= 0.5 m and spacing error <= 2° on every seed, 0 collisions.
Besides the summary each run reports the part of the error that is the sensors' bias, the
floor no filter can remove (a drone that holds its *estimated* position on its target sits
at minus its bias): the GPS bias north and east and, down, the baro's drift (the GPS bias
with ``--height gps``).  ``bias_rms_m`` (3D, the formation error's floor),
``horizontal_bias_rms_m`` beside ``horizontal_error_rms_m``, ``vertical_bias_rms_m``
beside ``vertical_error_rms_m``, and ``spacing_bias_floor_max_deg``, the spacing error of
the targets moved by minus the biases; ``spacing_bias_expected_mean_deg`` and
``spacing_bias_expected_p_le_2deg``, the mean spacing error of the final targets under
2000 fresh draws of independent biases (one instant each) and the fraction of draws at or
below 2° (what the bias alone makes of the spacing target), and
``spacing_bias_expected_by_common`` the same if a fraction 0.5, 0.8 or 0.9 of each
axis's bias variance were common to all drones (an analysis of the final targets only:
the simulator's bias is independent per drone); ``estimate_error_rms_m`` is
the RMS error of the position estimate the drones control on, ``spacing_median_deg`` the
median over the window of the spacing error (the summary's figure is its maximum).
``--bias-m 0`` flies the same air without the GPS bias.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from typing import Any

import numpy as np
from numpy.typing import NDArray

from encircle.sim.scenario import parse_scenario
from encircle.sim.world import World


def real_air_document(
    seed: int, state: str = "medium", bias_m: float = 0.3, height: str = "baro"
) -> dict[str, Any]:
    """The issue's strong-air astroid (a scenario document) for ``seed``."""
    return {
        "shape": {"kind": "astroid", "harmonics": 64, "scale_m": 40.0},
        "fleet": {"drones": 30, "takeoff": "grid", "spacing_m": 3.0},
        "network": {"loss": 0.2, "delay_ms": [1.0, 20.0], "state": state},
        "avoidance": {"threshold_m": 6.0, "safety_radius_m": 1.0},
        "wind": {"mean_ms": [6.0, 3.0], "gust_std_ms": 2.0, "gust_tau_s": 2.0},
        "gps": {"noise_m": 0.5, "noise_vertical_m": 0.5, "bias_m": bias_m},
        "baro": {"height": height},
        "events": [
            {"t_s": 50.0, "leave": 3},
            {"t_s": 60.0, "leave": 1, "silent": True},
            {"t_s": 75.0, "join": 4},
        ],
        "run": {"duration_s": 130.0, "dt_s": 0.02, "seed": seed, "log_rate_hz": 0.0},
    }


def expected_bias_spacing_deg(
    world: World, bias_m: float, seed: int, draws: int = 2000, common: float = 0.0
) -> tuple[float, float]:
    """The spacing error (°) of the final targets moved by the biases alone.

    ``draws`` sets of biases, N(0, ``bias_m``²) per drone and axis (the GPS's
    stationary spread), each at one instant: the mean spacing error and the fraction of
    draws at or below 2°.  ``common``: the fraction of each axis's bias variance that all
    drones share (0: independent, the simulator's model; receivers tens of metres apart
    share most of their slow error: the satellites' orbits and clocks, the atmosphere),
    ``b_i = bias_m (√(1 − c) e_i + √c g)``.  (nan, nan) when the fleet has no distinct
    slots.
    """
    member = world._members()
    slots, sizes = world._slots[member], world._sizes[member]
    n = int(np.count_nonzero(member))
    if n < 2 or not (np.all(slots >= 0) and np.all(sizes == n) and len(np.unique(slots)) == n):
        return math.nan, math.nan
    targets = world.targets[member]
    rng = np.random.default_rng(1000 + seed)

    def draw() -> NDArray[np.float64]:
        own = rng.standard_normal(targets.shape)
        if common <= 0.0:
            return own * bias_m  # (the draws of the independent model, as before)
        shared = rng.standard_normal(3)
        return (math.sqrt(1.0 - common) * own + math.sqrt(common) * shared) * bias_m

    errors = np.degrees(
        [world.spacing_error(targets - draw(), slots, sizes, member) for _ in range(draws)]
    )
    return float(np.mean(errors)), float(np.mean(errors <= 2.0))


#: Common-mode fractions of the bias for ``spacing_bias_expected_by_common``
COMMON_FRACTIONS = (0.5, 0.8, 0.9)


def run_one(seed: int, state: str, bias_m: float = 0.3, height: str = "baro") -> dict[str, Any]:
    """Fly one seed; the summary's figures plus the bias floor and the estimate's error."""
    doc = real_air_document(seed, state, bias_m, height)
    world = World(parse_scenario(doc, origin="real-air"), record=False)
    baro = world.model.params.gps.baro.fused
    est_sq: list[float] = []
    vert_sq: list[float] = []
    bias_v_sq: list[float] = []
    bias_sq: list[float] = []
    bias_spacing: list[float] = []
    horiz_sq: list[float] = []
    bias_h_sq: list[float] = []
    true_spacing: list[float] = []

    def sample(w: World) -> None:
        member = w._members()
        if len(member) != len(w.fleet.ids) or not np.any(member):
            return
        f = w.fleet
        est = f.gps.position_ned[member] - f.quad.position_ned[member]
        est_sq.append(float(np.mean(np.einsum("ij,ij->i", est, est))))
        b = f.gps.bias_ned[member].copy()
        if baro:  # the height comes from the baro: its drift is the floor down
            b[:, 2] = f.gps.baro_drift_m[member]
        bias_sq.append(float(np.mean(np.einsum("ij,ij->i", b, b))))
        err = f.quad.position_ned[member] - w.targets[member]
        if np.all(np.isfinite(err)):
            horiz_sq.append(float(np.mean(np.einsum("ij,ij->i", err[:, :2], err[:, :2]))))
            bias_h_sq.append(float(np.mean(np.einsum("ij,ij->i", b[:, :2], b[:, :2]))))
            vert_sq.append(float(np.mean(err[:, 2] ** 2)))
            bias_v_sq.append(float(np.mean(b[:, 2] ** 2)))
        slots, sizes = w._slots[member], w._sizes[member]
        n = int(np.count_nonzero(member))
        if np.all(slots >= 0) and np.all(sizes == n) and len(np.unique(slots)) == n:
            # where perfect control on a perfect estimate would hold them: minus the bias
            floor = w.targets[member] - b
            bias_spacing.append(w.spacing_error(floor, slots, sizes, member))
            true_spacing.append(w.spacing_error(f.quad.position_ned[member], slots, sizes, member))

    start = time.perf_counter()
    end = world.scenario.run.duration_s
    world.run(until_s=end - 10.0)
    for k in range(1, 101):  # the summary's window: the last 10 s, sampled at 10 Hz
        world.run(until_s=end - 10.0 + 0.1 * k)
        sample(world)
    s = world.summary()
    expected = expected_bias_spacing_deg(world, bias_m, seed)
    by_common = {
        str(c): expected_bias_spacing_deg(world, bias_m, seed, common=c) for c in COMMON_FRACTIONS
    }
    rms = float(s["formation_error_m"]["rms"])
    spacing = float(s["spacing_error_deg"]["max"])
    return {
        "seed": seed,
        "formation_error_rms_m": rms,
        "formation_error_max_m": float(s["formation_error_m"]["max"]),
        "spacing_error_max_deg": spacing,
        "bias_rms_m": math.sqrt(float(np.mean(bias_sq))) if bias_sq else math.nan,
        "horizontal_error_rms_m": math.sqrt(float(np.mean(horiz_sq))) if horiz_sq else math.nan,
        "horizontal_bias_rms_m": math.sqrt(float(np.mean(bias_h_sq))) if bias_h_sq else math.nan,
        "vertical_error_rms_m": math.sqrt(float(np.mean(vert_sq))) if vert_sq else math.nan,
        "vertical_bias_rms_m": math.sqrt(float(np.mean(bias_v_sq))) if bias_v_sq else math.nan,
        "spacing_bias_floor_max_deg": math.degrees(max(bias_spacing, default=math.nan)),
        "spacing_bias_expected_mean_deg": expected[0],
        "spacing_bias_expected_p_le_2deg": expected[1],
        # the same floor if that fraction of the bias were common to all drones:
        # {fraction: (mean spacing error °, fraction of draws <= 2°)}
        "spacing_bias_expected_by_common": by_common,
        "spacing_median_deg": math.degrees(float(np.median(true_spacing)))
        if true_spacing
        else math.nan,
        "estimate_error_rms_m": math.sqrt(float(np.mean(est_sq))) if est_sq else math.nan,
        "min_separation_m": float(s["min_separation_m"]),
        "collisions": int(s["collisions"]),
        "drones_final": int(s["drones_final"]),
        "slots_distinct": bool(s["slots_distinct"]),
        "time_to_formation_s": s["time_to_formation_s"],
        "wall_s": time.perf_counter() - start,
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    ap.add_argument("--state", choices=["direct", "medium"], default="medium")
    ap.add_argument("--bias-m", type=float, default=0.3, help="GPS bias std per axis (m)")
    ap.add_argument(
        "--height", choices=["baro", "gps"], default="baro", help="the estimate's height source"
    )
    args = ap.parse_args()
    runs = []
    for seed in args.seeds:
        row = run_one(seed, args.state, args.bias_m, args.height)
        print(f"real air: {row}", file=sys.stderr)
        runs.append(row)
    rms_ok = all(r["formation_error_rms_m"] <= 0.5 for r in runs)
    spacing_ok = all(r["spacing_error_max_deg"] <= 2.0 for r in runs)
    safe = all(r["collisions"] == 0 for r in runs)
    result = {
        "scenario": "30-drone astroid, 6.7 m/s wind, 2 m/s gusts, GPS 0.5 m + 0.3 m bias",
        "state": args.state,
        "gps_bias_m": args.bias_m,
        "height": args.height,
        "runs": runs,
        "formation_error_rms_max_m": max(r["formation_error_rms_m"] for r in runs),
        "spacing_error_max_deg": max(r["spacing_error_max_deg"] for r in runs),
        "min_separation_m": min(r["min_separation_m"] for r in runs),
        "collisions": sum(r["collisions"] for r in runs),
        "pass": {
            "formation_rms_le_0.5_m": rms_ok,
            "spacing_le_2_deg": spacing_ok,
            "no_collision": safe,
            "all": rms_ok and spacing_ok and safe,
        },
    }
    print(json.dumps(result, indent=2, allow_nan=False, default=float))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""What a compiled avoidance pair kernel would buy: numba against the numpy pair terms.

Run: ``python benchmarks/bench_pair_kernel.py [--drones 200] [--steps 40]`` - prints one
JSON document.  numba is a dependency of encircle for the simulator's state channel
(``encircle.sim.kernels``), not for the avoidance the drones run, which this compares;
without numba the document says so and nothing is timed.

The inputs are real: the ``_fleet_pairs`` calls (positions, velocities, priority targets
and candidate pairs, own rows and heard rows) of ``encircle bench sim``'s run (a 3 m
take-off grid to a circle, gossip-rank at 20 % loss, state on the medium), copied at
``--steps`` control steps spread over its first 8 s.  The kernel below is eq. (16)-(18)
with the look-ahead, the target-aware thresholds and the swirl, one loop over the pairs
in float64; it is checked against :func:`encircle.control.avoidance._fleet_pairs` on every
captured call (which computes in float32 above ``kdtree_above`` drones, hence a tolerance)
before anything is timed.  It is a measurement for a design decision, not a code path of
encircle: the drone's avoidance is the numpy function.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from collections.abc import Callable
from typing import Any

import numpy as np

import encircle.control.avoidance as avoidance
from encircle.sim.library import bench_document
from encircle.sim.scenario import parse_scenario
from encircle.sim.world import World


def _capture(drones: int, steps: int, duration_s: float = 8.0) -> list[tuple[Any, ...]]:
    """Copies of the arguments of ``steps`` ``_fleet_pairs`` calls of the bench run."""
    doc = bench_document(drones, duration_s)
    doc["network"] = {"loss": 0.2, "state": "medium"}
    world = World(parse_scenario(doc, origin="bench"), record=False)
    every = max(1, round(duration_s / world.dt) // steps)
    calls: list[tuple[Any, ...]] = []
    original = avoidance._fleet_pairs
    count = 0

    def spy(*args: Any) -> Any:
        nonlocal count
        if count % every == 0 and len(calls) < steps:
            # the world hands its own buffers, rewritten at the next step: copy them
            calls.append(tuple(a.copy() if isinstance(a, np.ndarray) else a for a in args))
        count += 1
        return original(*args)

    avoidance._fleet_pairs = spy
    try:
        world.run()
    finally:
        avoidance._fleet_pairs = original
    return calls


def _kernel() -> Callable[..., Any]:
    import numba

    @numba.njit(cache=False)
    def pairs_kernel(
        p: Any,
        v: Any,
        t: Any,
        i: Any,
        j: Any,
        threshold: float,
        lookahead: float,
        settled: float,
        fraction: float,
        lower: float,
        vmax: float,
        swirl: float,
        vertical: float,
    ) -> Any:
        n = p.shape[0]
        out = np.zeros((n, 3))
        near = np.zeros(n, dtype=np.bool_)
        for a in range(n):
            ox, oy, oz = p[a, 0] - t[a, 0], p[a, 1] - t[a, 1], p[a, 2] - t[a, 2]
            near[a] = math.sqrt(ox * ox + oy * oy + oz * oz) < settled
        for k in range(i.shape[0]):
            a, b = i[k], j[k]
            dx, dy, dz = p[b, 0] - p[a, 0], p[b, 1] - p[a, 1], p[b, 2] - p[a, 2]
            d = math.sqrt(dx * dx + dy * dy + dz * dz)
            closing = -((v[b, 0] - v[a, 0]) * dx + (v[b, 1] - v[a, 1]) * dy)
            closing -= (v[b, 2] - v[a, 2]) * dz
            eff = max(d - max(closing / max(d, 1e-9), 0.0) * lookahead, 0.0)
            if eff >= threshold:
                continue
            thr = threshold
            if near[a] and near[b]:
                gx, gy, gz = t[b, 0] - t[a, 0], t[b, 1] - t[a, 1], t[b, 2] - t[a, 2]
                thr = min(max(fraction * math.sqrt(gx * gx + gy * gy + gz * gz), lower), threshold)
                if eff >= thr:
                    continue
            speed = vmax * math.cos(0.5 * math.pi * (eff / thr))
            if d < 1e-9:
                vx, vy, vz = -speed, 0.0, 0.0
            else:
                inv = speed / d
                vx = -inv * dx + swirl * inv * dy
                vy = -inv * dy - swirl * inv * dx
                vz = -inv * dz * vertical
            out[a, 0] += vx
            out[a, 1] += vy
            out[a, 2] += vz
            out[b, 0] -= vx
            out[b, 1] -= vy
            out[b, 2] -= vz
        return out

    return pairs_kernel


def measure(drones: int, steps: int, repeats: int = 5) -> dict[str, Any]:
    try:
        kernel = _kernel()
    except ImportError:
        return {"drones": drones, "skipped": "numba is not installed (pip install numba)"}
    calls = _capture(drones, steps)

    def compiled(call: tuple[Any, ...]) -> Any:
        p, pairs, targets, cfg, vel = call
        return kernel(
            p,
            vel,
            targets,
            np.ascontiguousarray(pairs[:, 0], dtype=np.intp),
            np.ascontiguousarray(pairs[:, 1], dtype=np.intp),
            cfg.threshold_m,
            cfg.lookahead_s,
            cfg.settled_radius_m,
            cfg.target_fraction,
            min(cfg.min_threshold_m, cfg.threshold_m),
            cfg.max_repulsion_ms,
            cfg.swirl,
            cfg.vertical_weight,
        )

    t = time.perf_counter()
    compiled(calls[0])
    compile_s = time.perf_counter() - t
    worst = max(float(np.abs(compiled(c) - avoidance._fleet_pairs(*c)).max()) for c in calls)
    if worst > 1e-3:  # float32 pair arithmetic above kdtree_above drones: ~1e-5 m/s
        raise SystemExit(f"the kernel differs from _fleet_pairs by {worst:g} m/s")

    def per_call(fn: Callable[[tuple[Any, ...]], Any]) -> float:
        t = time.perf_counter()
        for _ in range(repeats):
            for c in calls:
                fn(c)
        return (time.perf_counter() - t) / (repeats * len(calls))

    numpy_s = per_call(lambda c: avoidance._fleet_pairs(*c))
    numba_s = per_call(compiled)
    return {
        "drones": drones,
        "calls": len(calls),
        "pairs_mean": round(float(np.mean([len(c[1]) for c in calls])), 1),
        "max_difference_ms": worst,
        "compile_s": round(compile_s, 3),
        "numpy_us_per_call": round(numpy_s * 1e6, 1),
        "numba_us_per_call": round(numba_s * 1e6, 1),
        "speedup": round(numpy_s / numba_s, 2),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--drones", type=int, default=200)
    ap.add_argument("--steps", type=int, default=40)
    args = ap.parse_args()
    print(json.dumps(measure(args.drones, args.steps), indent=2))


if __name__ == "__main__":
    main()

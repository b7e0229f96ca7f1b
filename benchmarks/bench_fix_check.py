"""The cost of the simulator's fix check (``World._check_fixes``) in a flight without glitches.

Run: ``python benchmarks/bench_fix_check.py [--drones 200] [--duration-s 20]``; prints one
JSON document: for the speed benchmark's scenario (``encircle.sim.library.bench_document``,
grid -> circle, dt = 0.02 s) with the slots handed out directly (physics and control
only) and with the protocol on (20 % loss, state on the medium), the time spent in the
check per control step (µs, wall clock around each call) and its share of the run's CPU
time.  A measurement without a target: the check must stay a small part of a step.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from typing import Any

from numpy.typing import NDArray

from encircle.sim.library import bench_document
from encircle.sim.scenario import parse_scenario
from encircle.sim.world import World
from encircle.vehicle.model import GpsState


def measure(drones: int, duration_s: float, allocation: str, loss: float, state: str) -> Any:
    """One run; the check's time per step and share of the run's CPU."""
    doc = bench_document(drones, duration_s)
    doc["network"] = {"loss": loss, "state": state}
    world = World(parse_scenario(doc, origin="bench"), allocation=allocation, record=False)
    check = world._check_fixes
    spent = [0.0, 0]

    def timed(gps: GpsState, fresh: NDArray[Any]) -> bool:
        t = time.perf_counter()
        handed = check(gps, fresh)
        spent[0] += time.perf_counter() - t
        spent[1] += 1
        return handed

    world._check_fixes = timed  # type: ignore[method-assign]
    load = os.getloadavg()[0]
    cpu = time.process_time()
    summary = world.run().summary
    cpu = time.process_time() - cpu
    return {
        "drones": drones,
        "allocation": allocation,
        "steps": spent[1],
        "check_us_per_step": round(1e6 * spent[0] / max(spent[1], 1), 2),
        "run_cpu_s": round(cpu, 3),
        "check_share_of_cpu_pct": round(100.0 * spent[0] / cpu, 2) if cpu > 0 else None,
        "failsafes": sum(1 for _, e in world.event_log if "failsafe (" in e),
        "collisions": summary["collisions"],
        "load_average_1min_before": round(load, 2),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--drones", type=int, default=200)
    ap.add_argument("--duration-s", type=float, default=20.0)
    args = ap.parse_args()
    rows = [
        measure(args.drones, args.duration_s, "direct", 0.0, "direct"),
        measure(args.drones, args.duration_s, "protocol", 0.2, "medium"),
    ]
    print(json.dumps({"fix_check": rows}, indent=2))


if __name__ == "__main__":
    main()

"""Allocation benchmark: every figure of the allocation issue, as one JSON document.

Run:  python benchmarks/bench_allocation.py [--quick]

Figures (broadcasts counted from t = 0 to the first consensus, divided by the initial
fleet size; see docs/protocol.md):
* paper-static without loss vs the paper's ≈ 2.5 (and A1 read one message per loop
  iteration, which explains the difference);
* gossip-rank (default) without loss at N = 100 (target <= 1.2);
* gossip-rank at 50 % loss, N = 10, 50, 200 (target <= 3.0 each, not growing with N);
* >= 1000 seeded runs over loss 0-50 %, 10 % duplication, reordering, 3 silent crashes,
  2 joins, 2 leaves and a 5 s partition: success rate (target 100 %);
* one N = 1000 run without loss: wall time (target < 30 s).
"""

from __future__ import annotations

import json
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from typing import Any

from encircle.protocol import DEFAULT_PROTOCOL
from encircle.sim.allocation import AllocationScenario, RunResult, run_allocation, summarize


def _run(args: tuple[AllocationScenario, int]) -> RunResult:
    return run_allocation(*args)


def _batch(
    pool: ProcessPoolExecutor, scenarios: list[tuple[AllocationScenario, int]]
) -> list[RunResult]:
    return list(pool.map(_run, scenarios, chunksize=max(1, len(scenarios) // 64)))


def _point(
    pool: ProcessPoolExecutor, sc: AllocationScenario, runs: int, seed0: int = 0
) -> dict[str, Any]:
    results = _batch(pool, [(sc, seed0 + s) for s in range(runs)])
    doc = summarize(sc, results)
    return {
        "drones": sc.drones,
        "loss": sc.loss,
        "runs": runs,
        "success_rate": doc["success_rate"],
        "broadcasts_per_drone_mean": doc["broadcasts_per_drone"]["mean"],
        "broadcasts_per_drone_p95": doc["broadcasts_per_drone"]["p95"],
        "bytes_per_drone_mean": doc["bytes_per_drone"]["mean"],
        "time_to_consensus_s_mean": doc["time_to_consensus_s"]["mean"],
    }


def main(argv: list[str]) -> int:
    quick = "--quick" in argv
    runs = 20 if quick else 100
    workers = max(1, len(os.sched_getaffinity(0)))
    out: dict[str, Any] = {"workers": workers, "quick": quick}
    t_start = time.perf_counter()
    with ProcessPoolExecutor(max_workers=workers) as pool:
        # 1. paper-static vs the paper's 2.5
        static = [_point(pool, AllocationScenario("paper-static", n), runs) for n in (10, 50, 100)]
        literal = [
            _point(
                pool,
                AllocationScenario("paper-static", n, agent_options=(("loop_s", 0.0),)),
                runs // 4,
            )
            for n in (10, 50)
        ]
        mean_static = sum(p["broadcasts_per_drone_mean"] for p in static) / len(static)
        out["paper_static_no_loss"] = {
            "points": static,
            "mean_over_points": mean_static,
            "paper_value": 2.5,
            "literal_one_message_per_iteration": literal,
            "pass": all(p["success_rate"] == 1.0 for p in static),
            "note": "pass = always a bijection; the value itself is reported against 2.5",
        }
        # 2. default without loss at N = 100
        d100 = _point(pool, AllocationScenario(DEFAULT_PROTOCOL, 100), runs)
        out["default_no_loss_n100"] = {
            **d100,
            "target": 1.2,
            "pass": d100["broadcasts_per_drone_mean"] <= 1.2 and d100["success_rate"] == 1.0,
        }
        # 3. default at 50 % loss
        lossy = [
            _point(
                pool,
                AllocationScenario(DEFAULT_PROTOCOL, n, loss=0.5),
                runs if n < 200 else runs // 2,
            )
            for n in (10, 50, 200)
        ]
        vals = [p["broadcasts_per_drone_mean"] for p in lossy]
        out["default_loss50"] = {
            "points": lossy,
            "target": 3.0,
            "not_growing": vals[2] <= vals[0] + 0.1,
            "pass": all(v <= 3.0 for v in vals)
            and vals[2] <= vals[0] + 0.1
            and all(p["success_rate"] == 1.0 for p in lossy),
        }
        for proto in ("paper-static",):
            out["paper_static_loss50"] = [
                _point(pool, AllocationScenario(proto, n, loss=0.5), runs // 4) for n in (10, 50)
            ]
        # 4. >= 1000 runs with every fault
        n_runs = 200 if quick else 1000
        losses = [0.0, 0.1, 0.2, 0.3, 0.4, 0.5]
        tasks = []
        for k in range(n_runs):
            sc = AllocationScenario(
                DEFAULT_PROTOCOL,
                6 + k % 15,
                loss=losses[k % len(losses)],
                dup=0.1,
                reorder=True,
                joins=2,
                leaves=2,
                crashes=3,
                partition_s=5.0,
            )
            tasks.append((sc, 10_000 + k))
        t0 = time.perf_counter()
        results = _batch(pool, tasks)
        failed = [
            (t[0].drones, t[0].loss, t[1])
            for t, r in zip(tasks, results, strict=True)
            if not r.success
        ]
        out["fault_mix"] = {
            "runs": n_runs,
            "drones": "6..20",
            "loss": losses,
            "dup": 0.1,
            "reorder": True,
            "joins": 2,
            "leaves": 2,
            "crashes": 3,
            "partition_s": 5.0,
            "successes": n_runs - len(failed),
            "success_rate": (n_runs - len(failed)) / n_runs,
            "failed": failed[:20],
            "wall_s": time.perf_counter() - t0,
            "pass": not failed and n_runs >= 1000,
        }
    # 5. N = 1000 wall time (single process, measured alone)
    t0 = time.perf_counter()
    r = run_allocation(AllocationScenario(DEFAULT_PROTOCOL, 1000), 1)
    wall = time.perf_counter() - t0
    out["default_n1000_no_loss"] = {
        "wall_s": wall,
        "success": r.success,
        "broadcasts_per_drone": r.broadcasts_to_consensus / 1000,
        "target_s": 30.0,
        "pass": wall < 30.0 and r.success,
    }
    out["total_wall_s"] = time.perf_counter() - t_start
    out["pass"] = all(
        v.get("pass", True) for v in out.values() if isinstance(v, dict) and "pass" in v
    )
    print(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))

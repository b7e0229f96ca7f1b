"""Flight benchmarks: safety over 100 seeded scenarios, steady-state accuracy, speed.

Run: ``python benchmarks/bench_sim.py [--quick]``; prints one JSON document with the
measured figures and a ``pass`` boolean per target:

* safety (a Dask LocalCluster of 2 worker processes by default, ``--workers``, or an
  existing cluster with ``--scheduler tcp://HOST:PORT``; the sweep engine of
  ``encircle sweep``): 0 collisions and minimum separation
  >= the safety radius (1 m) over 100 seeded scenarios: 20-50 drones, packet loss
  0-30 %, announced and silent leaves and joins
  (each 30 s long, so that the sweep completes in a few minutes; the leaves and joins
  happen while the fleet is still converging, the hardest moment for avoidance);
* accuracy: calm air (no wind, default GPS noise), formation error RMS < 0.5 m and
  angular spacing error < 1° over the last 10 s of a 60 s run, on the pear, astroid and
  circle with 20 drones;
* speed at dt = 0.02 s on one core, the protocol on first: 200 drones >= 10× real time
  and 1000 drones >= 1× with the gossip-rank agents over the seeded medium at 20 % loss
  and the state datagrams on it (``[network] state = "medium"``), each reaching distinct
  slots with 0 collisions (and again over 60 s and 30 s, ``protocol_on_long``, the run
  lengths of the issue's own table, where the boot weighs less); then, labelled physics
  and control only (slots handed out
  directly, no messages), 1000 drones >= 10× and 10 000 drones >= 1×.  Each speed run is
  made ``--runs`` times (default 2) and the load average of the machine is printed with
  it, because a shared machine slows every figure down.

``--speed`` runs the speed part alone; ``--state direct|medium`` picks the neighbour state
of the safety sweep (default: the scenario default).  ``--air strong`` flies the safety
sweep in the real-air issue's strong air instead: a 6 m/s mean wind from a seeded
direction with 2 m/s gusts, GPS σ 0.5 m (horizontal and vertical) with a 0.3 m bias,
20 % loss on the protocol and the state datagrams, state on the medium; collisions are
counted on true positions and the margin is the minimum separation over all flights.
``--control-hz`` sets the drones' control rate in the safety sweep (``[run] control_hz``,
default the runtime's 10 Hz).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import random
import sys
import time
from collections.abc import Iterable, Iterator
from typing import Any

from encircle.limits import DEFAULT_CONTROL_HZ, MAX_CONTROL_HZ, MIN_CONTROL_HZ
from encircle.sim.scenario import parse_scenario
from encircle.sim.world import World
from encircle.sweep import Task, run_tasks

SHAPES = ("pear", "astroid", "peanut", "circle", "ellipse", "cardioid")


#: The strong air of the real-air issue: mean wind speed (m/s, seeded direction), gust
#: std (m/s), GPS white noise and bias std (m), loss on the protocol and state datagrams
STRONG_AIR = {"wind_ms": 6.0, "gust_ms": 2.0, "gps_noise_m": 0.5, "gps_bias_m": 0.3, "loss": 0.2}


def safety_document(
    seed: int, state: str | None = None, air: str = "mild", control_hz: float | None = None
) -> dict[str, Any]:
    """A random scenario of the safety sweep (seeded); ``state``: ``[network] state``;
    ``air``: ``"mild"`` (winds up to 2 m/s per axis, gusts up to 1 m/s, default GPS) or
    ``"strong"`` (:data:`STRONG_AIR`, state on the medium); ``control_hz``: ``[run]
    control_hz`` (default: the scenario default, the runtime's 10 Hz)."""
    r = random.Random(seed)
    drones = r.randint(20, 50)
    leave = r.randint(1, drones // 3)
    events = [
        {"t_s": round(r.uniform(8.0, 16.0), 2), "leave": leave, "silent": r.random() < 0.5},
        {"t_s": round(r.uniform(12.0, 20.0), 2), "join": r.randint(1, 8)},
    ]
    if r.random() < 0.5:
        events.append(
            {"t_s": round(r.uniform(5.0, 20.0), 2), "leave": 1, "silent": not events[0]["silent"]}
        )
    doc: dict[str, Any] = {
        "shape": {
            "kind": r.choice(SHAPES),
            "harmonics": 64,
            "scale_m": round(r.uniform(20.0, 40.0) * math.sqrt(drones / 20.0), 1),
            "rotation_deg": round(r.uniform(0.0, 360.0), 1),
        },
        "fleet": {
            "drones": drones,
            "takeoff": r.choice(["line", "grid", "random"]),
            "spacing_m": round(r.uniform(2.5, 4.0), 2),
        },
        "network": {
            "loss": round(r.uniform(0.0, 0.30), 3),
            "delay_ms": [1.0, 30.0],
            **({"state": state} if state is not None else {}),
        },
        "avoidance": {"threshold_m": 6.0, "safety_radius_m": 1.0},
        "wind": {
            "mean_ms": [round(r.uniform(-2, 2), 2), round(r.uniform(-2, 2), 2)],
            "gust_std_ms": round(r.uniform(0.0, 1.0), 2),
        },
        "events": events,
        "run": {"duration_s": 30.0, "dt_s": 0.02, "seed": seed, "log_rate_hz": 0.0},
    }
    if air == "strong":
        heading = r.uniform(0.0, 2.0 * math.pi)
        speed = STRONG_AIR["wind_ms"]
        mean = [round(speed * math.cos(heading), 3), round(speed * math.sin(heading), 3)]
        doc["wind"] = {"mean_ms": mean, "gust_std_ms": STRONG_AIR["gust_ms"], "gust_tau_s": 2.0}
        doc["gps"] = {
            "noise_m": STRONG_AIR["gps_noise_m"],
            "noise_vertical_m": STRONG_AIR["gps_noise_m"],
            "bias_m": STRONG_AIR["gps_bias_m"],
        }
        doc["network"] = {"loss": STRONG_AIR["loss"], "delay_ms": [1.0, 30.0], "state": "medium"}
    elif air != "mild":
        raise ValueError(f"air must be 'mild' or 'strong', got {air!r}")
    if control_hz is not None:
        doc["run"]["control_hz"] = control_hz
    return doc


SAFETY_METRICS = ("min_separation_m", "collisions", "drones_final", "slots_distinct")


def safety_tasks(
    count: int, state: str | None = None, air: str = "mild", control_hz: float | None = None
) -> list[Task]:
    """The sweep's tasks: scenario ``seed`` for seed = 0 .. count - 1."""
    tasks = []
    for seed in range(count):
        doc = safety_document(seed, state, air, control_hz)
        params = {"seed": seed, "drones": doc["fleet"]["drones"], "loss": doc["network"]["loss"]}
        tasks.append(Task.make("flight", doc, params, SAFETY_METRICS, index=seed))
    return tasks


def safety(
    count: int,
    workers: int,
    scheduler: str | None = None,
    state: str | None = None,
    air: str = "mild",
    control_hz: float | None = None,
) -> dict[str, Any]:
    """The sweep on the sweep engine (each scenario is seeded and single-threaded, so the
    figures do not depend on the number of workers)."""

    def log(it: Iterable[dict[str, Any]], total: int, desc: str) -> Iterator[dict[str, Any]]:
        for k, row in enumerate(it, 1):
            print(f"{desc} {k}/{total}: seed {row['seed']} {row['status']}", file=sys.stderr)
            yield row

    start = time.perf_counter()
    done = run_tasks(
        safety_tasks(count, state, air, control_hz),
        engine="dask",
        workers=None if scheduler else workers,
        scheduler=scheduler,
        progress=log,
        desc="safety",
    )
    rows = done.rows
    failed = [r for r in rows if r["status"] != "ok"]
    if failed:
        raise RuntimeError(f"safety scenario {failed[0]['seed']} failed: {failed[0]['error']}")
    collisions = sum(int(r["collisions"]) for r in rows)
    worst_row = min(rows, key=lambda r: float(r["min_separation_m"]))
    worst, worst_seed = float(worst_row["min_separation_m"]), worst_row["seed"]
    return {
        "scenarios": count,
        "collisions": collisions,
        "min_separation_m": worst,
        "worst_seed": worst_seed,
        "safety_radius_m": 1.0,
        "slots_distinct_all": all(r["slots_distinct"] for r in rows),
        "workers": done.workers,
        "engine": done.engine,
        "state": "medium" if air == "strong" else (state or "scenario default"),
        "air": STRONG_AIR if air == "strong" else "mild",
        "control_hz": control_hz if control_hz is not None else DEFAULT_CONTROL_HZ,
        "wall_s": time.perf_counter() - start,
        "pass": collisions == 0 and worst >= 1.0,
    }


def accuracy() -> dict[str, Any]:
    out: dict[str, Any] = {"runs": []}
    ok = True
    for kind in ("pear", "astroid", "circle"):
        doc = {
            "shape": {"kind": kind, "harmonics": 250, "scale_m": 20.0},
            "fleet": {"drones": 20, "takeoff": "line", "spacing_m": 3.0},
            "run": {"duration_s": 60.0, "dt_s": 0.02, "seed": 3, "log_rate_hz": 0.0},
        }
        s = World(parse_scenario(doc, origin=kind), record=False).run().summary
        rms = s["formation_error_m"]["rms"]
        spacing = s["spacing_error_deg"]["max"]
        out["runs"].append(
            {
                "shape": kind,
                "formation_error_rms_m": rms,
                "formation_error_max_m": s["formation_error_m"]["max"],
                "spacing_error_max_deg": spacing,
                "time_to_formation_s": s["time_to_formation_s"],
            }
        )
        ok = ok and rms < 0.5 and spacing < 1.0
    out["formation_error_rms_max_m"] = max(r["formation_error_rms_m"] for r in out["runs"])
    out["spacing_error_max_deg"] = max(r["spacing_error_max_deg"] for r in out["runs"])
    out["pass"] = ok
    return out


def speed(
    drones: int,
    duration_s: float,
    allocation: str,
    *,
    loss: float = 0.0,
    state: str = "direct",
) -> dict[str, Any]:
    """One speed run of :func:`encircle.sim.library.bench_document` (grid -> circle)."""
    from encircle.sim.library import bench_document

    doc = bench_document(drones, duration_s)
    doc["network"] = {"loss": loss, "state": state}
    load = os.getloadavg()[0]
    w = World(parse_scenario(doc, origin="bench"), allocation=allocation, record=False)
    cpu = time.process_time()
    s = w.run().summary
    cpu = time.process_time() - cpu
    return {
        "drones": drones,
        "steps": w.step_index,
        "simulated_s": w.time,
        "wall_s": w.wall_s,
        "realtime_factor": s["realtime_factor"],
        "cpu_s": cpu,
        "realtime_factor_cpu": w.time / cpu if cpu > 0 else math.inf,
        "allocation": allocation,
        "loss": loss if allocation == "protocol" or state == "medium" else None,
        "state": state,
        "slots_distinct": s["slots_distinct"],
        "collisions": s["collisions"],
        "min_separation_m": s["min_separation_m"],
        "messages": s["messages"],
        "load_average_1min_before": round(load, 2),
    }


def speed_runs(
    runs: int, target: float, drones: int, duration_s: float, allocation: str, **kw: Any
) -> dict[str, Any]:
    """``runs`` runs of :func:`speed`; passes when the best run reaches ``target``× real
    time (the others show how much the shared machine slowed it) with distinct slots and
    no collision in every run."""
    rows = [speed(drones, duration_s, allocation, **kw) for _ in range(max(1, runs))]
    for row in rows:
        print(f"speed: {row}", file=sys.stderr)
    best = max(r["realtime_factor"] for r in rows)
    return {
        "runs": rows,
        "realtime_factor_best": best,
        "target": target,
        "pass": bool(
            best >= target and all(r["slots_distinct"] and r["collisions"] == 0 for r in rows)
        ),
    }


def speed_section(runs: int, quick: bool) -> dict[str, Any]:
    """Protocol on (20 % loss, state on the medium) first, then physics and control only."""
    short = 2.0 if quick else 1.0
    return {
        "protocol_on": {
            "200": speed_runs(runs, 10.0, 200, 20.0 / short, "protocol", loss=0.2, state="medium"),
            "1000": speed_runs(runs, 1.0, 1000, 10.0 / short, "protocol", loss=0.2, state="medium"),
        },
        # the same at the run lengths of the issue's own table (60 s at 200 drones, 30 s
        # at 500): the boot (the first second, ~3 s of CPU at 1000 drones) weighs less
        "protocol_on_long": {
            "200": speed_runs(runs, 10.0, 200, 60.0 / short, "protocol", loss=0.2, state="medium"),
            "1000": speed_runs(runs, 1.0, 1000, 30.0 / short, "protocol", loss=0.2, state="medium"),
        },
        "physics_and_control_only": {
            "1000": speed_runs(runs, 10.0, 1000, 20.0 / short, "direct"),
            "10000": speed_runs(runs, 1.0, 10_000, 10.0 / short, "direct"),
        },
        # slots handed out, but each drone avoids what it heard over the lossy medium
        # (the real-air issue's budget: the same targets with the state on the medium)
        "physics_and_control_state_on_medium": {
            "1000": speed_runs(runs, 10.0, 1000, 20.0 / short, "direct", loss=0.2, state="medium"),
            "10000": speed_runs(
                runs, 1.0, 10_000, 10.0 / short, "direct", loss=0.2, state="medium"
            ),
        },
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="10 safety scenarios, short speed runs")
    ap.add_argument("--safety", type=int, default=None, help="number of safety scenarios")
    ap.add_argument("--workers", type=int, default=2, help="processes for the safety sweep")
    ap.add_argument("--scheduler", default=None, help="Dask scheduler tcp://HOST:PORT")
    ap.add_argument("--safety-only", action="store_true", help="only the safety sweep")
    ap.add_argument("--runs", type=int, default=2, help="runs of each speed figure")
    ap.add_argument("--speed", action="store_true", help="the speed figures only")
    ap.add_argument("--state", choices=["direct", "medium"], default=None)
    ap.add_argument(
        "--air", choices=["mild", "strong"], default="mild", help="air of the safety sweep"
    )
    ap.add_argument(
        "--control-hz",
        type=float,
        default=None,
        help=f"the drones' control rate in the safety sweep ([run] control_hz, "
        f"{MIN_CONTROL_HZ:g}-{MAX_CONTROL_HZ:g}; default {DEFAULT_CONTROL_HZ:g})",
    )
    args = ap.parse_args()
    if args.control_hz is not None and not MIN_CONTROL_HZ <= args.control_hz <= MAX_CONTROL_HZ:
        ap.error(f"--control-hz must be in [{MIN_CONTROL_HZ:g}, {MAX_CONTROL_HZ:g}]")
    if args.air == "strong" and args.state == "direct":
        ap.error("--air strong flies with the state on the medium")
    n_safety = args.safety if args.safety is not None else (10 if args.quick else 100)
    result: dict[str, Any] = {}
    if args.safety_only:
        result["safety"] = safety(
            n_safety, max(1, args.workers), args.scheduler, args.state, args.air, args.control_hz
        )
        result["pass"] = bool(result["safety"]["pass"])
        print(json.dumps(result, indent=2, allow_nan=False, default=float))
        return 0
    result["speed"] = speed_section(args.runs, args.quick)
    ok = all(v["pass"] for part in result["speed"].values() for v in part.values())
    if not args.speed:
        result["accuracy"] = accuracy()
        result["safety"] = safety(
            n_safety, max(1, args.workers), args.scheduler, args.state, args.air, args.control_hz
        )
        ok = ok and result["safety"]["pass"] and result["accuracy"]["pass"]
    result["pass"] = bool(ok)
    print(json.dumps(result, indent=2, allow_nan=False, default=float))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

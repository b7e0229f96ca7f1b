"""The simulator's cost in CPU instructions, a figure that does not move with the machine.

Run: ``python benchmarks/bench_instructions.py [--drones 200] [--duration-s 20]
[--allocation protocol|direct] [--state medium|direct] [--loss 0.2] [--ref DIR]`` - prints
one JSON document.  Needs valgrind (Debian: ``apt-get install valgrind``).

The real-time factors of ``bench_sim.py --speed`` are wall-clock figures, and a shared
machine's speed wanders: the same code, run minutes apart, has given 7× and 11× real time
for 200 drones.  Comparing two versions of the code then needs interleaved runs and luck.
``valgrind --tool=callgrind`` counts the instructions the process executes instead: the
same count for the same code and inputs whatever else the machine does.  The run is
``bench_sim.py``'s speed scenario (``encircle.sim.library.bench_document``: a 3 m
take-off grid to a circle, dt 0.02 s); the figure is the count of the whole run less the
count of a process that builds the same world and stops (interpreter start, imports,
set-up), so it is the flight alone.  Each counted process compiles the simulator's numba
kernels afresh into a cache of its own (valgrind's CPU is not the one a cache was built
for), in its set-up: the same work in both processes, so it cancels.

``--ref DIR`` also counts the source tree ``DIR`` (a checkout of another commit, its
package under ``DIR/src``) on the same run, and reports the change.  Both runs must give
the same messages and minimum separation when the change claims to be exact: they are
in the output.

An instruction count is a proxy for time, not time: memory stalls and the cost of each
instruction are not in it.  It decides between two versions; the speed figures come from
``bench_sim.py``.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

_COUNT = re.compile(r"Collected\s*:\s*(\d+)")


def child(drones: int, duration_s: float, allocation: str, state: str, loss: float) -> None:
    """The measured process: build the world, fly it (duration 0: only build), print the
    outcome as one JSON line."""
    import encircle
    from encircle.sim.library import bench_document
    from encircle.sim.scenario import parse_scenario
    from encircle.sim.world import World

    doc = bench_document(drones, max(duration_s, 0.02))
    doc["network"] = {"loss": loss, "state": state}
    w = World(parse_scenario(doc, origin="bench"), allocation=allocation, record=False)
    out: dict[str, Any] = {"package": str(Path(encircle.__file__).resolve().parent)}
    if duration_s > 0:
        s = w.run().summary
        out = {
            "messages": s["messages"],
            "min_separation_m": s["min_separation_m"],
            "slots_distinct": s["slots_distinct"],
            "collisions": s["collisions"],
            "steps": w.step_index,
        }
    print(json.dumps(out))


def count(
    src: Path | None, args: argparse.Namespace, duration_s: float
) -> tuple[int, dict[str, Any]]:
    """Instructions of one child process (and its printed outcome), with ``src`` first on
    the import path (None: the installed package)."""
    env = dict(os.environ)
    if src is not None:
        env["PYTHONPATH"] = str(src) + os.pathsep + env.get("PYTHONPATH", "")
    # the same set-up work in the run and in the bare process counted beside it: string
    # hashing seeded alike, and each with a cache of compiled kernels of its own (shared,
    # the one that compiled second could load what the other wrote, and the difference of
    # the two counts would not be the flight)
    env["PYTHONHASHSEED"] = "0"
    with tempfile.TemporaryDirectory() as tmp:
        env["NUMBA_CACHE_DIR"] = str(Path(tmp) / "numba")
        cmd = [
            "valgrind",
            "--tool=callgrind",
            f"--callgrind-out-file={Path(tmp) / 'out'}",
            sys.executable,
            str(Path(__file__).resolve()),
            "--child",
            "--drones",
            str(args.drones),
            "--duration-s",
            str(duration_s),
            "--allocation",
            args.allocation,
            "--state",
            args.state,
            "--loss",
            str(args.loss),
        ]
        run = subprocess.run(cmd, capture_output=True, text=True, env=env, check=False)
    m = _COUNT.search(run.stderr)
    if run.returncode != 0 or m is None:
        tail = run.stderr.strip().splitlines()[-3:]
        raise SystemExit(f"bench_instructions: the measured run failed: {' / '.join(tail)}")
    lines = [ln for ln in run.stdout.splitlines() if ln.startswith("{")]
    return int(m.group(1)), (json.loads(lines[-1]) if lines else {})


def measure(src: Path | None, args: argparse.Namespace) -> dict[str, Any]:
    """The flight's instructions for one source tree (run and set-up counted apart, side
    by side: the counts do not depend on the load)."""
    with ThreadPoolExecutor(max_workers=2) as pool:
        run = pool.submit(count, src, args, args.duration_s)
        bare = pool.submit(count, src, args, 0.0)
        (total, outcome), (setup, _) = run.result(), bare.result()
    flight = total - setup
    steps = int(outcome.get("steps") or 1)
    return {
        "package": outcome.pop("package", None),
        "instructions_total": total,
        "instructions_setup": setup,
        "instructions_flight": flight,
        "instructions_per_step": flight // steps,
        "instructions_per_simulated_s": int(flight / args.duration_s),
        **outcome,
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--drones", type=int, default=200)
    ap.add_argument("--duration-s", type=float, default=20.0)
    ap.add_argument("--allocation", choices=("protocol", "direct"), default="protocol")
    ap.add_argument("--state", choices=("medium", "direct"), default="medium")
    ap.add_argument("--loss", type=float, default=0.2)
    ap.add_argument("--ref", type=Path, help="another source tree to count on the same run")
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        child(args.drones, args.duration_s, args.allocation, args.state, args.loss)
        return 0
    if not (args.drones >= 1 and args.duration_s > 0 and 0.0 <= args.loss < 1.0):
        print("bench_instructions: need --drones >= 1, --duration-s > 0, 0 <= --loss < 1")
        return 2
    if shutil.which("valgrind") is None:
        print("bench_instructions: valgrind not found (Debian: apt-get install valgrind)")
        return 2
    if args.ref is not None and not (args.ref / "src" / "encircle").is_dir():
        print(f"bench_instructions: --ref {args.ref}: no src/encircle in it")
        return 2
    result: dict[str, Any] = {
        "run": {
            "drones": args.drones,
            "duration_s": args.duration_s,
            "allocation": args.allocation,
            "state": args.state,
            "loss": args.loss,
            "dt_s": 0.02,
        },
        "this": measure(None, args),
    }
    if args.ref is not None:
        ref = measure(args.ref.resolve() / "src", args)
        result["ref"] = ref
        this = result["this"]["instructions_flight"]
        result["change"] = round(this / ref["instructions_flight"] - 1.0, 4)
        result["same_outcome"] = all(
            result["this"].get(k) == ref.get(k)
            for k in ("messages", "min_separation_m", "slots_distinct", "collisions")
        )
    print(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

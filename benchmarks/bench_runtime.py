"""Runtime figures: a real 8-process fleet on loopback, measured end to end.

    python benchmarks/bench_runtime.py [--drones 8] [--shape pear] [--scale 14] [--port 14690]

Launches ``--drones`` simulated MAVLink copters and as many agent processes (the code
path of ``encircle fleet``), then measures:

* time until every drone is within 1 m of its target with a consistent allocation
  (target: <= 60 s after launch), and the formation error at the end (RMS < 1 m),
  from the copters' true positions;
* each agent's state broadcast rate (target >= 5 Hz);
* each agent's CPU use in steady flight at 10 Hz control: utime + stime from
  /proc/<pid>/stat over a 10 s window, as a fraction of one core (target < 5 %), with
  its wake-ups per second in that window (voluntary context switches, /proc/<pid>/status),
  the agents' receive modes at its end and the machine's load average (the figure depends
  on what else runs: 8 copters, 8 agents and the observer share the machine's cores);
* fault injection: forged, replayed, truncated, tampered and garbage datagrams sent into
  the group during the run must all be rejected (exact count) and the formation must
  stay (all drones within 1 m, RMS < 1 m afterwards).

Prints one JSON document with the figures; ``targets`` holds, per target figure, its
value, the target and a ``pass`` boolean.
"""

from __future__ import annotations

import argparse
import collections
import json
import os
import random
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from encircle.geo import Reference
from encircle.mission import Mission, save_mission
from encircle.runtime.fleet import Fleet, FleetConfig
from encircle.runtime.inject import attack_datagrams
from encircle.shapes import Pose, builtin


def proc_cpu_s(pid: int) -> float:
    """utime + stime (s) of a process from /proc/<pid>/stat."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    ticks = os.sysconf("SC_CLK_TCK")
    return (int(fields[11]) + int(fields[12])) / ticks  # utime, stime (fields 14, 15)


def proc_wakeups(pid: int) -> int:
    """Voluntary context switches of a process so far (each one a sleep and a wake-up)."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("voluntary_ctxt_switches:"):
            return int(line.split()[1])
    return 0


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--drones", type=int, default=8)
    parser.add_argument("--shape", default="pear")
    parser.add_argument("--scale", type=float, default=14.0)
    parser.add_argument("--port", type=int, default=14690)
    args = parser.parse_args()

    with tempfile.TemporaryDirectory(prefix="bench-runtime-") as tmp:
        mission_path = os.path.join(tmp, "mission.toml")
        shape = builtin(args.shape, pose=Pose(scale=args.scale))
        save_mission(
            Mission(Reference(47.3977, 8.5456, 500.0), shape, {"kind": "builtin"}), mission_path
        )
        cfg = FleetConfig(
            mission_path=mission_path, drones=args.drones, port=args.port, workdir=tmp
        )
        out: dict[str, Any] = {"drones": args.drones, "shape": args.shape, "scale": args.scale}
        t_launch = time.monotonic()
        with Fleet(cfg) as fleet:
            fleet.observe(60.0, until_formed=True)
            formed_s = fleet.formation_time_s
            out["formation_time_s"] = formed_s
            # steady state: CPU of every agent over 10 s
            fleet.observe(3.0)
            pids = [d.agent.pid for d in fleet.drones if d.agent is not None]
            load0 = os.getloadavg()
            c0, w0 = [proc_cpu_s(p) for p in pids], time.monotonic()
            s0 = [proc_wakeups(p) for p in pids]
            fleet.observe(10.0)
            c1, w1 = [proc_cpu_s(p) for p in pids], time.monotonic()
            s1 = [proc_wakeups(p) for p in pids]
            load1 = os.getloadavg()
            cpu = [(b - a) / (w1 - w0) for a, b in zip(c0, c1, strict=True)]
            wakeups = [(b - a) / (w1 - w0) for a, b in zip(s0, s1, strict=True)]
            modes = collections.Counter(str(a.get("receive")) for a in fleet.collect_status()[0])
            sims = [d.sim.pid for d in fleet.drones]
            before = fleet.result()
            out["before_injection"] = before
            # fault injection
            rejected0 = before["datagrams"]["rejected"]
            attacks = attack_datagrams(list(fleet.captured), random.Random(7), per_kind=40)
            sent = 0
            for _ in range(4):  # spread over 2 s
                for kind in attacks:
                    chunk = attacks[kind][:10]
                    attacks[kind] = attacks[kind][10:]
                    sent += fleet.inject(chunk)
                fleet.observe(0.5)
            fleet.observe(8.0)
            after = fleet.result()
            wall = time.monotonic() - t_launch
        n_agents = after["drones"]
        replayed = 40
        expected = n_agents * sent - replayed  # a replay of a drone's own datagram is an echo
        rejected_delta = after["datagrams"]["rejected"] - rejected0
        out.update(
            {
                "after_injection": after,
                "agent_cpu_fraction": cpu,
                "agent_cpu_fraction_max": max(cpu),
                "agent_wakeups_per_s": wakeups,
                "agent_receive_modes": dict(modes),
                "load_average": {"before": list(load0), "after": list(load1)},
                "sim_pids": len(sims),
                "state_rate_hz_min": after["state_rate_hz_min"],
                "injected": sent,
                "rejected_delta": rejected_delta,
                "rejected_expected": expected,
                "wall_s": wall,
            }
        )
        err = after["formation_error_m"]
        rate = after["state_rate_hz_min"] or 0.0

        def target(value: Any, goal: str, ok: bool) -> dict[str, Any]:
            return {"value": value, "target": goal, "pass": bool(ok)}

        out["targets"] = {
            "formation_time_s": target(formed_s, "<= 60", formed_s is not None and formed_s <= 60),
            "formation_rms_m": target(err["rms"], "< 1", err["rms"] is not None and err["rms"] < 1),
            "state_rate_hz": target(rate, ">= 5", rate >= 5.0),
            "agent_cpu_fraction": target(max(cpu), "< 0.05", max(cpu) < 0.05),
            "injected_rejected": target(
                rejected_delta, f"== {expected} (all)", rejected_delta == expected
            ),
            "formation_after_injection": target(
                after["reached"],
                f"== {n_agents} reached, allocation consistent",
                after["reached"] == n_agents and after["allocation_ok"],
            ),
        }
    json.dump(out, sys.stdout, indent=2)
    sys.stdout.write("\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

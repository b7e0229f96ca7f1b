"""Relayed liveness on a kilometre-scale perimeter: does the allocation converge beyond
two radio hops, and how long does a silent crash take to be expired by everybody?

Run:  python benchmarks/bench_relay.py [--seed N] [--crash-at-s T]   (about a minute)

The scenario of docs/flight.md ("radio range"): 40 drones take off from a 3 m grid and
fly out to a 300 m circle (1.9 km perimeter, 47 m between slots) with ``[network]
range_m = 120`` (each drone on the circle hears its two nearest neighbours on each side),
20 % loss, state on the medium, seed 2; one drone crashes silently at ``--crash-at-s``
(default 150 s).  Every 5 s the fleet sizes the live agents believe are sampled.

Prints one JSON document: the sizes over time (``{t_s: {N: drones}}``), whether every
live drone agreed on one N with distinct slots at each sample, the first time they all
agreed on 40 after the drones reached the circle and whether they stayed so until the
crash, the time from the crash until no live drone holds the crashed member any more
(``crash_expiry_s``; the first and the last drone), agreement after the crash, distinct
slots and collisions at the end, the most relayed levels a BEAT carried (and its size),
message counts and the wall time.
"""

from __future__ import annotations

import json
import random
import sys
import time
from collections import Counter
from typing import Any

from encircle.protocol.gossip_rank import GossipRankAgent
from encircle.sim.scenario import parse_scenario
from encircle.sim.world import World

DRONES = 40


def scenario(seed: int, crash_at_s: float, duration_s: float) -> dict[str, Any]:
    return {
        "shape": {"kind": "circle", "scale_m": 300.0},
        "fleet": {"drones": DRONES, "takeoff": "grid", "spacing_m": 3.0},
        "network": {"loss": 0.2, "range_m": 120.0, "state": "medium"},
        "events": [{"t_s": crash_at_s, "leave": 1, "silent": True}],
        "run": {"duration_s": duration_s, "seed": seed, "log_rate_hz": 0.0},
    }


def _arg(argv: list[str], name: str, default: float) -> float:
    if name in argv:
        return float(argv[argv.index(name) + 1])
    return default


def main(argv: list[str]) -> int:
    seed = int(_arg(argv, "--seed", 2))
    crash_at = _arg(argv, "--crash-at-s", 150.0)
    duration = crash_at + 60.0
    doc = scenario(seed, crash_at, duration)
    w = World(parse_scenario(doc, origin="bench_relay"), record=False)
    t0 = time.perf_counter()
    sizes: dict[str, dict[int, int]] = {}
    agreed: dict[str, bool] = {}
    crashed: int | None = None
    first_drop: float | None = None
    last_drop: float | None = None
    t = 0.0
    step = 0.5
    summary: dict[str, Any] = {}
    while t < duration - 1e-9:
        t = min(duration, t + step)
        before = {d: a.token for d, a in w.agents.items() if isinstance(a, GossipRankAgent)}
        summary = w.run(until_s=t).summary
        live = {d: a for d, a in w.agents.items() if isinstance(a, GossipRankAgent)}
        if crashed is None and t >= crash_at:
            gone = [tok for d, tok in before.items() if d not in live]
            crashed = gone[0] if gone else None
        if crashed is not None and last_drop is None:
            holding = sum(1 for a in live.values() if crashed in a._members)
            if holding < len(live) and first_drop is None:
                first_drop = t - crash_at
            if holding == 0:
                last_drop = t - crash_at
        if abs(t / 5.0 - round(t / 5.0)) < 1e-9:
            ns = Counter(a.fleet_size for a in live.values())
            sizes[f"{t:g}"] = {int(k) if k is not None else -1: v for k, v in ns.items()}
            slots = [a.slot for a in live.values()]
            agreed[f"{t:g}"] = (
                len(ns) == 1 and None not in ns and len(set(slots)) == len(slots) == len(live)
            )
    wall = time.perf_counter() - t0
    board = w._board
    times = sorted(float(k) for k in agreed)
    before_crash = [k for k in times if k < crash_at]
    on_circle = [k for k in before_crash if k >= 60.0]
    stayed = all(agreed[f"{k:g}"] and sizes[f"{k:g}"] == {DRONES: DRONES} for k in on_circle)
    first40 = next(
        (k for k in before_crash if agreed[f"{k:g}"] and sizes[f"{k:g}"] == {DRONES: DRONES}),
        None,
    )
    after = [k for k in times if last_drop is not None and k >= crash_at + last_drop + 10.0]
    out = {
        "drones": DRONES,
        "seed": seed,
        "relay_hops": GossipRankAgent(rng=random.Random(0))._p_hops,
        "range_m": 120.0,
        "loss": 0.2,
        "crash_at_s": crash_at,
        "sizes_over_time": sizes,
        "agreed_over_time": agreed,
        "first_agreed_40_s": first40,
        "agreed_40_from_60_s_until_crash": stayed,
        "crash_expiry_s": {"first_drone": first_drop, "last_drone": last_drop},
        "agreed_39_from_10_s_after_expiry": bool(after)
        and all(agreed[f"{k:g}"] and sizes[f"{k:g}"] == {DRONES - 1: DRONES - 1} for k in after),
        "deepest_beat_relayed_levels": board._lv if board is not None else None,
        "largest_beat_bytes": 36 + (1 + board._lv) * ((DRONES + 7) // 8)
        if board is not None
        else None,
        "summary": {
            k: summary.get(k)
            for k in ("slots_distinct", "collisions", "messages", "min_separation_m")
        },
        "wall_s": round(wall, 1),
    }
    print(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))

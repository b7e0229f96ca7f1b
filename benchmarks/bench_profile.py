"""Where the simulator's time goes with the protocol on: CPU time per part of a step.

Run: ``python benchmarks/bench_profile.py [--drones 1000] [--duration-s 10] [--allocation
protocol|direct]`` - prints one JSON document.  The run is ``encircle bench sim``'s
(``encircle.sim.library.bench_document``: a 3 m take-off grid to a circle, dt 0.02 s,
gossip-rank over the seeded medium at 20 % loss, state datagrams on the medium; with
``--allocation direct`` the slots are handed out and only the state is on the medium);
each part is timed with
``time.process_time`` around the functions that make it (a wrapper per call, far cheaper
than a profiler, so the shares are those of the plain run; a part timed inside another,
such as a core decision re-read during a poll, is charged to itself only):

* ``medium``: drawing and filing the copies (``broadcast_many``), taking them out (``peek``,
  ``consume``);
* ``protocol``: the rest of the polls - the cores and agents on deliveries and deadlines,
  bulk reception (``BeatBoard``);
* ``state_channel``: the state datagrams (``StateChannel.send/receive/purge``);
* ``received_rows``: what each drone heard turned into avoidance rows (neighbour targets,
  pairs; the rest of ``World._received_state``);
* ``formation_step``: avoidance, the position loop, the guard;
* ``physics``: the quadrotor model, GPS and the velocity loop;
* ``metrics``: separations, formation error;
* ``decisions``: the cores' decisions re-read into the per-row arrays (``_refresh*``);
* ``other``: the rest of ``World.step``.

It also reports the boot (the first second: CLAIMs and FULL repairs) apart from the rest.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from collections import Counter
from collections.abc import Callable
from typing import Any

import encircle.sim.world as world_module
from encircle.sim.library import bench_document
from encircle.sim.network import BatchedMedium, StateChannel
from encircle.sim.scenario import parse_scenario
from encircle.sim.world import World

#: the timed parts running now, innermost last: each with the time its nested parts took
_OPEN: list[list[float]] = []


def _timed(acc: Counter[str], part: str, fn: Callable[..., Any]) -> Callable[..., Any]:
    """``fn`` charging its CPU time to ``part``, less what the timed parts it calls took
    (each part's own time: a core decision made inside a poll is not also the poll's)."""

    def wrapper(*args: Any, **kwargs: Any) -> Any:
        nested = [0.0]
        _OPEN.append(nested)
        t = time.process_time()
        try:
            return fn(*args, **kwargs)
        finally:
            spent = time.process_time() - t
            _OPEN.pop()
            acc[part] += spent - nested[0]
            if _OPEN:
                _OPEN[-1][0] += spent

    return wrapper


def profile(
    drones: int, duration_s: float, boot_s: float = 1.0, allocation: str = "protocol"
) -> dict[str, Any]:
    doc = bench_document(drones, duration_s)
    doc["network"] = {"loss": 0.2, "state": "medium"}
    w = World(parse_scenario(doc, origin="bench"), allocation=allocation, record=False)
    acc: Counter[str] = Counter()
    med = w.medium
    if allocation == "protocol":
        assert isinstance(med, BatchedMedium)
        for name in ("broadcast_many", "peek", "consume"):
            setattr(med, name, _timed(acc, "medium", getattr(med, name)))
    ch = w.state_channel
    assert isinstance(ch, StateChannel)
    # the sends are made outside the received-state rows, the rest inside them
    ch.send = _timed(acc, "state_send", ch.send)  # type: ignore[method-assign]
    for name in ("receive", "purge"):
        setattr(ch, name, _timed(acc, "state_heard", getattr(ch, name)))
    for name in ("_refresh", "_refresh_dirty", "_refresh_targets"):
        setattr(w, name, _timed(acc, "decisions", getattr(w, name)))
    w._metrics = _timed(acc, "metrics", w._metrics)  # type: ignore[method-assign]
    w.model.step = _timed(acc, "physics", w.model.step)  # type: ignore[method-assign]
    w.model.gps_step = _timed(acc, "physics", w.model.gps_step)  # type: ignore[method-assign]
    saved = (world_module.formation_step, world_module.velocity_step)
    world_module.formation_step = _timed(acc, "formation_step", saved[0])
    world_module.velocity_step = _timed(acc, "physics", saved[1])
    proto = _timed(acc, "_protocol_total", w._run_protocol_until)
    w._run_protocol_until = proto  # type: ignore[method-assign]
    rows = _timed(acc, "_received_total", w._received_state)
    w._received_state = rows  # type: ignore[method-assign]
    load = os.getloadavg()[0]
    try:
        t0 = time.process_time()
        w.run(until_s=boot_s)
        boot = time.process_time() - t0
        boot_parts = dict(acc)
        w.run()
        total = time.process_time() - t0
    finally:
        world_module.formation_step, world_module.velocity_step = saved
    parts = {  # each part's own time (_timed): they add up to the run's, "other" aside
        "medium": acc["medium"],
        "protocol": acc["_protocol_total"],
        "state_channel": acc["state_send"] + acc["state_heard"],
        "received_rows": acc["_received_total"],
        "formation_step": acc["formation_step"],
        "physics": acc["physics"],
        "metrics": acc["metrics"],
        "decisions": acc["decisions"],
    }
    parts["other"] = total - sum(parts.values())
    steps = w.step_index
    return {
        "drones": drones,
        "allocation": allocation,
        "simulated_s": w.time,
        "cpu_s": total,
        "realtime_factor_cpu": w.time / total if total > 0 else None,
        "boot_s": boot_s,
        "boot_cpu_s": boot,
        "boot_protocol_cpu_s": boot_parts.get("_protocol_total", 0.0),
        "load_average_1min_before": round(load, 2),
        "parts_cpu_s": {k: round(v, 3) for k, v in parts.items()},
        "parts_share": {k: round(v / total, 3) for k, v in parts.items()},
        "parts_ms_per_step": {k: round(1000.0 * v / steps, 3) for k, v in parts.items()},
        "slots_distinct": w.result().summary["slots_distinct"],
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--drones", type=int, default=1000)
    ap.add_argument("--duration-s", type=float, default=10.0)
    ap.add_argument(
        "--allocation",
        choices=["protocol", "direct"],
        default="protocol",
        help="direct: slots handed out, the state still on the medium (issue 13's rows)",
    )
    args = ap.parse_args()
    print(json.dumps(profile(args.drones, args.duration_s, allocation=args.allocation), indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

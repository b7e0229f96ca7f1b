"""A persistent mission: slots kept for an hour by drones rotating through battery swaps.

``encircle reproduce endurance``: 20 slots on an astroid of scale 40 m, 12 spares at the
staging area, gusty wind (6 m/s mean, 2 m/s gusts), 20 % loss on the protocol and the
state datagrams, GPS σ 0.5 m, one hour of simulated time.  Each drone flies on a 74 Wh
pack (about 24 min of hover), starts with a seeded charge between 40 % and 100 % (a fleet
that launched together would otherwise reach its reserve together).  At 32 % it sends a
spare up as its relief: the relief picks the drone it relieves from the state it hears,
waits, unallocated, 7 m above that drone's slot, and there takes the slot over (a
hand-over, decided by the two drone cores, see :meth:`encircle.drone.DroneCore.relieve`:
the tired drone sees its relief there and announces its LEAVE, the relief hears it and
claims the protocol key beside the tired drone's, so the fleet size and every other
drone's slot stay as they are); the tired drone flies back to its staging point and
lands, the crew swaps its pack in 3 minutes and it waits as a spare again.  A drone that
reaches its 25 % reserve before its relief is there leaves anyway (its relief takes the
slot over at that LEAVE, or joins as a joiner if it missed it: the formation re-spaces).

Why 12 spares: a relief is out of the pool from its launch until the drone it relieved
has landed and been recharged (about 4 min), and in the first cycle the seeded start
charges bring the 20 drones to 32 % within about 10 minutes.  In 15-minute runs the pool
ran dry with 8 spares (hand-over; the formation short of a drone for up to 55 s) and
with 10 (join + leave relief, before the hand-over: 53 s), not with 12 (join + leave:
9.9 s, each re-spacing 4-10 s).

Reports ``slot_gap_s`` (after the first formation, the longest time fewer than the 20
slots had a drone in place), collisions, swaps (spares sent up), hand-overs, energy and
the minimum separation, with plots over time.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

import numpy as np

from encircle.sim.scenario import Scenario, parse_scenario
from encircle.sim.world import World

Steps = Callable[[range], Iterable[int]] | None


def endurance_document(
    *, slots: int = 20, spares: int = 12, duration_s: float = 3600.0, seed: int = 1
) -> dict[str, Any]:
    """The scenario (a TOML document as Python data) of the persistent mission."""
    return {
        "shape": {"kind": "astroid", "harmonics": 64, "scale_m": 40.0},
        "fleet": {
            "drones": slots,
            "takeoff": "grid",
            "spacing_m": 4.0,
            "ground_below_m": 15.0,
            "origin_m": [-70.0, 0.0],
        },
        "network": {"loss": 0.2},
        "wind": {"mean_ms": [6.0, 0.0], "gust_std_ms": 2.0, "gust_tau_s": 2.0},
        "gps": {"noise_m": 0.5},
        "battery": {
            "capacity_wh": 74.0,
            "reserve_pct": 25.0,
            "start_pct": 100.0,
            "start_spread_pct": 60.0,
        },
        "spares": {"count": spares, "recharge_s": 180.0, "swap_pct": 32.0},
        "run": {"duration_s": duration_s, "seed": seed, "log_rate_hz": 0.0},
    }


def endurance_scenario(**kw: Any) -> Scenario:
    """:func:`endurance_document` validated."""
    return parse_scenario(endurance_document(**kw), origin="endurance")


def run_endurance(
    out: Path | None,
    *,
    slots: int = 20,
    spares: int = 12,
    duration_s: float = 3600.0,
    seed: int = 1,
    steps: Steps = None,
) -> dict[str, Any]:
    """Fly the mission; write ``endurance.png`` into ``out``; return the report."""
    scenario = endurance_scenario(slots=slots, spares=spares, duration_s=duration_s, seed=seed)
    world = World(scenario, record=False)
    result = world.run(steps=steps)
    s = result.summary
    series = np.array(world.series, dtype=np.float64).reshape(-1, 6)
    report: dict[str, Any] = {
        "slots": slots,
        "spares": spares,
        "simulated_s": world.time,
        "time_to_formation_s": s["time_to_formation_s"],
        "slot_gap_s": s["slot_gap_s"],
        "collisions": s["collisions"],
        "min_separation_m": s["min_separation_m"],
        "swaps": s["swaps"],
        "swaps_per_slot": s["swaps"] / slots,
        "hand_overs": world.hand_overs,
        "energy_used_wh": s["energy_used_wh"],
        "battery_depleted": s["battery_depleted"],
        "formation_error_m": s["formation_error_m"],
        "in_place_fraction": (float(np.mean(series[:, 2] >= slots)) if len(series) else math.nan),
        "realtime_factor": s["realtime_factor"],
    }
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        _plot(series, slots, out / "endurance.png")
        report["plot"] = str(out / "endurance.png")
    return report


def _plot(series: np.ndarray, slots: int, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from encircle._io import atomic_output_path

    t = series[:, 0] / 60.0
    fig, ax = plt.subplots(4, 1, figsize=(9, 9), sharex=True)
    ax[0].plot(t, series[:, 3], lw=0.8)
    ax[0].set_ylabel("formation RMS (m)")
    ax[0].set_ylim(0, max(2.0, float(np.nanpercentile(series[:, 3], 99)) if len(t) else 2.0))
    ax[1].step(t, series[:, 2], where="post", lw=0.8, label="in place")
    ax[1].step(t, series[:, 1], where="post", lw=0.8, alpha=0.6, label="in the formation")
    ax[1].axhline(slots, color="k", ls="--", lw=0.6, label=f"{slots} slots")
    ax[1].set_ylabel("drones")
    ax[1].legend(loc="lower right", fontsize=8)
    ax[2].step(t, series[:, 5], where="post")
    ax[2].set_ylabel("swaps")
    ax[3].plot(t, series[:, 4], lw=0.8)
    ax[3].set_ylabel("nearest distance (m)")
    ax[3].set_xlabel("time (min)")
    fig.suptitle("Persistent mission: battery swaps in gusty wind")
    fig.tight_layout()
    with atomic_output_path(path) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)

"""The paper's flight figures (Figs. 15–20), regenerated beside its reported values.

* Figs. 15–16: 20 drones on the astroid, pear and shell (scale 20 m); 8 are removed at
  45 s and the remaining 12 re-space themselves.  We report formation and spacing errors
  before and after, the re-spacing time and collisions (the paper reports no numbers,
  only that the drones formed and re-arranged without collision).
* Figs. 17–19: one drone follows the border, its bearing advancing at +0.5°/s for a full
  turn (720 s), on the pear, the astroid and a rotated and tilted pear.  The paper
  reports a deviation from the approximated shape below 10 % and a retrieval deviation
  (signature vs. Fourier shape) below 2 %; we compute both the same way: |p − M(θ_p)| /
  d(θ_p), θ_p the drone's planar bearing.
* Fig. 20: five drones, avoidance threshold 6 m; the paper's worst-case distance was
  4.22 m, ours is printed beside it.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

import numpy as np

from encircle.reproduce.paper import paper_results
from encircle.shapes import Shape
from encircle.shapes.signatures import evaluate
from encircle.sim.library import avoidance_document, border_document, formation_document
from encircle.sim.metrics import planar_bearings
from encircle.sim.scenario import parse_scenario
from encircle.sim.world import SimResult, World

StepsWrapper = Callable[[str], Callable[[range], Iterable[int]]] | None

FIG15_SHAPES = ("astroid", "pear", "shell")
PAPER_MIN_DISTANCE_M = 4.22


def _finite(v: float | None) -> float | None:
    return None if v is None or not math.isfinite(v) else float(v)


def _wrap(steps: StepsWrapper, desc: str) -> Callable[[range], Iterable[int]] | None:
    return steps(desc) if steps is not None else None


#: When the 8 drones are removed: the shell reaches out to 8.3 × 20 m, its drones need longer.
LEAVE_AT_S = {"astroid": 45.0, "pear": 45.0, "shell": 80.0}


def figures_15_16(
    out: Path, steps: StepsWrapper = None, *, after_s: float = 45.0
) -> list[dict[str, Any]]:
    """Run the three formations; write ``fig15_16.png``; return one row per shape.

    8 of the 20 drones leave at :data:`LEAVE_AT_S` and the run goes on for ``after_s``.
    """
    from encircle.viz.flight import plot_formation_panels

    rows = []
    runs: list[tuple[str, SimResult, float]] = []
    for kind in FIG15_SHAPES:
        leave_at_s = LEAVE_AT_S[kind]
        doc = formation_document(kind, leave_at_s=leave_at_s, duration_s=leave_at_s + after_s)
        world = World(parse_scenario(doc, origin=f"fig15-{kind}"))
        world.run(steps=_wrap(steps, f"fig 15 {kind}"), until_s=leave_at_s - 0.02)
        before = world.summary()
        result = world.run(steps=_wrap(steps, f"fig 16 {kind}"))
        after = result.summary
        reform = [r["reformed_after_s"] for r in world.reformation]
        rows.append(
            {
                "shape": kind,
                "removed_at_s": leave_at_s,
                "before": {
                    "drones": before["drones_final"],
                    "rms_m": _finite(before["formation_error_m"]["rms"]),
                    "max_m": _finite(before["formation_error_m"]["max"]),
                    "spacing_deg": _finite(before["spacing_error_deg"]["max"]),
                    "time_to_formation_s": before["time_to_formation_s"],
                },
                "after": {
                    "drones": after["drones_final"],
                    "rms_m": _finite(after["formation_error_m"]["rms"]),
                    "max_m": _finite(after["formation_error_m"]["max"]),
                    "spacing_deg": _finite(after["spacing_error_deg"]["max"]),
                    "reformed_after_s": reform[0] if reform else None,
                    "slots_distinct": after["slots_distinct"],
                },
                "min_separation_m": _finite(after["min_separation_m"]),
                "collisions": after["collisions"],
                "messages": after["messages"],
            }
        )
        runs.append((kind, result, leave_at_s))
    plot_formation_panels(
        runs, out / "fig15_16.png", title="Figs. 15-16: 20 drones, then 8 removed and 12 re-space"
    )
    return rows


def border_deviation(result: SimResult, kind: str, t_from: float) -> dict[str, float]:
    """Deviation (%) of the drone's path from the approximated shape, and the retrieval
    deviation of the approximated shape from the exact signature."""
    tr = result.trajectory
    shape = result.shape
    assert isinstance(shape, Shape)  # the paper's figures fly polar shapes
    sel = tr.time_s >= t_from
    p = tr.position_ned[sel]
    theta = planar_bearings(p, shape.pose)
    m = shape.points_ned(theta)
    d = shape.distance(theta)
    dev = np.linalg.norm(p - m, axis=1) / d * 100.0
    beta = np.linspace(0.0, 2.0 * math.pi, 2000, endpoint=False)
    exact = shape.pose.scale * evaluate(kind, np.mod(beta - shape.pose.rotation_rad, 2.0 * math.pi))
    approx = shape.distance(beta)
    retrieval = np.abs(approx - exact) / exact * 100.0
    return {
        "deviation_mean_pct": float(np.mean(dev)),
        "deviation_max_pct": float(np.max(dev)),
        "deviation_rms_m": float(np.sqrt(np.mean((dev / 100.0 * d) ** 2))),
        "retrieval_mean_pct": float(np.mean(retrieval)),
        "retrieval_max_pct": float(np.max(retrieval)),
        "turn_deg": float(np.degrees(np.ptp(np.unwrap(theta)))) if len(theta) else 0.0,
    }


def figures_17_19(
    out: Path, steps: StepsWrapper = None, *, rate_deg_s: float = 0.5, turn_deg: float = 360.0
) -> list[dict[str, Any]]:
    """One drone around the pear, the astroid and a rotated, tilted pear."""
    from encircle.viz.flight import plot_border

    start = 20.0
    duration = start + turn_deg / rate_deg_s
    cases = (
        ("fig17", "pear", 0.0, 0.0, "Fig. 17: pear, one drone following the border"),
        ("fig18", "astroid", 0.0, 0.0, "Fig. 18: astroid, one drone following the border"),
        (
            "fig19",
            "pear",
            30.0,
            10.0,
            "Fig. 19: pear rotated 30° and tilted 10°, one drone following the border",
        ),
    )
    rows = []
    for fig, kind, rot, tilt, title in cases:
        doc = border_document(
            kind,
            rate_deg_s=rate_deg_s,
            duration_s=duration,
            rotation_deg=rot,
            tilt_deg=tilt,
            start_s=start,
        )
        world = World(parse_scenario(doc, origin=f"{fig}-{kind}"))
        result = world.run(steps=_wrap(steps, f"{fig} {kind}"))
        # settle for 5 s after the start of the turn before measuring
        dev = border_deviation(result, kind, start + 5.0)
        plot_border(
            result,
            kind,
            out / f"{fig}.png",
            t_from=start,
            title=f"{title} at +{rate_deg_s:g}°/s\npath deviation mean "
            f"{dev['deviation_mean_pct']:.2f} %, max {dev['deviation_max_pct']:.2f} %",
        )
        rows.append(
            {
                "figure": fig,
                "shape": kind,
                "rotation_deg": rot,
                "tilt_deg": tilt,
                "rate_deg_s": rate_deg_s,
                **dev,
            }
        )
    return rows


def figure_20(out: Path, steps: StepsWrapper = None) -> dict[str, Any]:
    """Five drones with a 6 m threshold: minimum distance beside the paper's 4.22 m."""
    from encircle.viz.flight import plot_min_distance

    doc = avoidance_document(threshold_m=6.0)
    scenario = parse_scenario(doc, origin="fig20")
    world = World(scenario)
    result = world.run(steps=_wrap(steps, "fig 20"))
    airborne = result.trajectory.position_ned[:, 2] < scenario.fleet.ground_below_m - 0.5
    nearest = result.trajectory.nearest_m[airborne]
    plot_min_distance(
        result,
        out / "fig20.png",
        threshold_m=6.0,
        safety_radius_m=1.0,
        paper_min_m=PAPER_MIN_DISTANCE_M,
        title=f"Fig. 20: 5 drones, threshold 6 m: minimum "
        f"{result.summary['min_separation_m']:.2f} m "
        f"(paper {PAPER_MIN_DISTANCE_M} m)",
    )
    return {
        "threshold_m": 6.0,
        "min_separation_m": _finite(result.summary["min_separation_m"]),
        "min_separation_airborne_m": _finite(float(np.min(nearest))) if len(nearest) else None,
        "min_separation_time_s": result.summary["extra"]["min_separation_time_s"],
        "paper_min_m": PAPER_MIN_DISTANCE_M,
        "collisions": result.summary["collisions"],
        "takeoff_spacing_m": scenario.fleet.spacing_m,
    }


def reproduce_all(out: Path, steps: StepsWrapper = None) -> dict[str, Any]:
    """All flight figures into ``out``; returns the JSON report (ours beside the paper's)."""
    paper = paper_results().get("flight", {})
    return {
        "figures_15_16": figures_15_16(out, steps),
        "figures_17_19": figures_17_19(out, steps),
        "figure_20": figure_20(out, steps),
        "paper": paper,
        "files": [
            "fig15_16.png",
            "fig17.png",
            "fig18.png",
            "fig19.png",
            "fig20.png",
            "flight.json",
        ],
    }

"""Scenarios that ship with encircle: the demo and the paper's flight figures.

Each is a plain TOML-shaped dict validated by :func:`encircle.sim.scenario.parse_scenario`,
so they obey exactly the rules of a user's file (``examples/scenarios/`` holds the same
documents as files).
"""

from __future__ import annotations

from typing import Any

from encircle.sim.scenario import Scenario, parse_scenario


def demo_document() -> dict[str, Any]:
    """The demo: the paper's 20 drones on the pear over a lossy network (10 % loss);
    4 leave announced and 4 crash silently at 45 s, 4 new drones join from the ground at
    70 s.  Over a fire: the drones take off from a staging area outside the shape and
    never cross its interior (keep-out)."""
    return {
        "shape": {
            "kind": "pear",
            "harmonics": 250,
            "scale_m": 20.0,
            "rotation_deg": 0.0,
            "keep_out": True,
        },
        "reference": {"lat": 49.443, "lon": 1.099, "alt_m": 60.0},
        "fleet": {"drones": 20, "takeoff": "grid", "spacing_m": 3.0, "origin_m": [-40.0, 0.0]},
        "network": {"loss": 0.10, "delay_ms": [1.0, 20.0]},
        "avoidance": {"threshold_m": 6.0, "safety_radius_m": 1.0},
        "wind": {"mean_ms": [1.0, 0.5], "gust_std_ms": 0.5},
        "events": [
            {"t_s": 45.0, "leave": 4},
            {"t_s": 45.0, "leave": 4, "silent": True},
            {"t_s": 70.0, "join": 4},
        ],
        "run": {"duration_s": 150.0, "dt_s": 0.02, "seed": 1},
    }


def demo_scenario() -> Scenario:
    """The demo as a :class:`Scenario`."""
    return parse_scenario(demo_document(), origin="demo")


def formation_document(
    kind: str,
    *,
    drones: int = 20,
    leave_at_s: float = 45.0,
    leave: int = 8,
    duration_s: float = 90.0,
    seed: int = 1,
) -> dict[str, Any]:
    """Figs. 15–16: ``drones`` on a built-in shape (scale 20), ``leave`` removed."""
    return {
        "shape": {"kind": kind, "harmonics": 250, "scale_m": 20.0},
        "fleet": {"drones": drones, "takeoff": "line", "spacing_m": 3.0},
        "events": [{"t_s": leave_at_s, "leave": leave}],
        "run": {"duration_s": duration_s, "dt_s": 0.02, "seed": seed},
    }


def border_document(
    kind: str,
    *,
    rate_deg_s: float = 0.5,
    duration_s: float = 740.0,
    rotation_deg: float = 0.0,
    tilt_deg: float = 0.0,
    start_s: float = 20.0,
) -> dict[str, Any]:
    """Figs. 17–19: one drone follows the border at ``rate_deg_s`` after ``start_s``."""
    return {
        "shape": {
            "kind": kind,
            "harmonics": 250,
            "scale_m": 20.0,
            "rotation_deg": rotation_deg,
            "tilt": {"axis": [1.0, 0.0, 0.0], "angle_deg": tilt_deg},
        },
        "fleet": {"drones": 1, "takeoff": "line", "spacing_m": 3.0},
        "events": [{"t_s": start_s, "follow": {"drone": 0, "rate_deg_s": rate_deg_s}}],
        "run": {"duration_s": duration_s, "dt_s": 0.02, "seed": 1, "log_rate_hz": 2.0},
    }


def avoidance_document(*, threshold_m: float = 6.0, seed: int = 1) -> dict[str, Any]:
    """Fig. 20: five drones, avoidance threshold 6 m, taking off 5 m apart near C."""
    return {
        "shape": {"kind": "astroid", "harmonics": 250, "scale_m": 20.0},
        "fleet": {"drones": 5, "takeoff": "line", "spacing_m": 5.0},
        "avoidance": {"threshold_m": threshold_m, "safety_radius_m": 1.0},
        "run": {"duration_s": 40.0, "dt_s": 0.02, "seed": seed},
    }


def bench_document(drones: int, duration_s: float, *, seed: int = 1) -> dict[str, Any]:
    """The speed benchmark: ``drones`` take off from a 3 m grid to a circle whose
    perimeter leaves ~6 m between slots (so the formation itself fits)."""
    import math

    scale = max(20.0, drones * 6.0 / (2.0 * math.pi))
    return {
        "shape": {"kind": "circle", "harmonics": 4, "scale_m": scale},
        "fleet": {"drones": drones, "takeoff": "grid", "spacing_m": 3.0},
        "run": {"duration_s": duration_s, "dt_s": 0.02, "seed": seed, "log_rate_hz": 0.0},
    }

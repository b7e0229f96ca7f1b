"""A perimeter that is not star-shaped, flown with arc spacing and the interior kept clear."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from encircle.sim.scenario import load_scenario, parse_scenario
from encircle.sim.world import World

EXAMPLES = Path(__file__).resolve().parents[2] / "examples"


def _doc(keep_out: bool) -> dict[str, Any]:
    return {
        "shape": {
            "polygon": str(EXAMPLES / "shapes" / "fingers.geojson"),
            "harmonics": 40,
            "keep_out": keep_out,
        },
        "fleet": {
            "drones": 8,
            "takeoff": "grid",
            "spacing_m": 4.0,
            "ground_below_m": 15.0,
            "origin_m": [-80.0, 0.0],
        },
        "run": {"duration_s": 140.0, "seed": 3, "log_rate_hz": 0.0},
    }


@pytest.mark.slow
def test_fingers_fly_arc_spaced_round_the_interior() -> None:
    # staged inside the bay between the two fingers: the way to half the slots runs
    # across a finger
    doc = _doc(True)
    doc["fleet"]["origin_m"] = [60.0, 0.0]
    world = World(parse_scenario(doc, origin="test"), record=False)
    s = world.run().summary
    assert world.core_config.spacing == "arc"  # the default for a polygon
    assert s["collisions"] == 0 and s["slots_distinct"] is True
    assert s["formation_error_m"]["rms"] < 0.5 and s["spacing_error_deg"]["max"] < 2.0
    assert s["interior_violations"] == 0, s


def test_example_perimeter_scenario_loads_with_its_centroid_as_c() -> None:
    sc = load_scenario(EXAMPLES / "scenarios" / "fingers-keepout.toml")
    assert sc.shape_spec.keep_out and sc.shape_spec.spacing == "arc"  # polygon defaults
    assert abs(sc.reference.lat_deg - 49.457) < 0.01  # the polygon's centroid, near Rouen


def test_a_too_small_mission_warns() -> None:
    from encircle.sim.scenario import scenario_warnings

    small = {"shape": {"kind": "pear", "harmonics": 16, "scale_m": 8.0}, "fleet": {"drones": 37}}
    (text,) = scenario_warnings(parse_scenario(small, origin="t"))
    assert "scale >=" in text and "at most" in text
    roomy = {"shape": {"kind": "pear", "harmonics": 16, "scale_m": 30.0}, "fleet": {"drones": 8}}
    assert scenario_warnings(parse_scenario(roomy, origin="t")) == []


def test_a_pose_event_that_shrinks_the_shape_too_far_warns() -> None:
    from encircle.sim.scenario import scenario_warnings

    roomy = {"shape": {"kind": "pear", "harmonics": 16, "scale_m": 30.0}, "fleet": {"drones": 8}}
    shrunk = {**roomy, "events": [{"t_s": 20.0, "pose": {"scale_m": 1.0}}]}
    (text,) = scenario_warnings(parse_scenario(shrunk, origin="t"))
    assert text.startswith("after the pose at t_s = 20: ") and "scale 1 m" in text
    grown = {**roomy, "events": [{"t_s": 20.0, "pose": {"scale_m": 40.0}}]}
    assert scenario_warnings(parse_scenario(grown, origin="t")) == []


def test_events_after_the_last_step_warn_and_do_not_count_in_the_fleet() -> None:
    from encircle.sim.scenario import scenario_warnings

    roomy = {
        "shape": {"kind": "pear", "harmonics": 16, "scale_m": 12.0},
        "fleet": {"drones": 8},
        "run": {"duration_s": 40.0, "dt_s": 0.02},
    }
    # 40 joiners would crowd the shape, but they come after the run: one warning, about them
    late = {**roomy, "events": [{"t_s": 40.0, "join": 40}]}
    (text,) = scenario_warnings(parse_scenario(late, origin="t"))
    assert text == (
        "the run ends at [run] duration_s = 40 s: join at t_s = 40 will not happen "
        "(lengthen the run or drop it)"
    )
    # the last step is at 39.98 s: an event there happens, and then crowds the shape
    last = {**roomy, "events": [{"t_s": 39.98, "join": 40}]}
    (text,) = scenario_warnings(parse_scenario(last, origin="t"))
    assert "48 drones" in text and "will not happen" not in text
    many = {**roomy, "events": [{"t_s": 41.0 + k, "leave": 1} for k in range(5)]}
    (text,) = scenario_warnings(parse_scenario(many, origin="t"))
    assert "leave at t_s = 43 and 2 more will not happen (lengthen the run or drop them)" in text


def test_runs_event_is_the_simulators_own_rule() -> None:
    from encircle.sim.scenario import runs_event

    doc = {
        "shape": {"kind": "pear", "harmonics": 16, "scale_m": 30.0},
        "fleet": {"drones": 3},
        "network": {"loss": 0.0},
        "run": {"duration_s": 1.0, "dt_s": 0.02},
        "events": [
            {"t_s": t, "obstacle": {"position_m": [50.0, 0.0, 0.0], "radius_m": 1.0}}
            for t in (0.5, 0.98, 0.985, 1.0, 3.0)
        ],
    }
    sc = parse_scenario(doc, origin="t")
    world = World(sc, record=False)
    world.run()
    fired = [ev not in world._pending_events for ev in sc.events]
    assert fired == [True, True, False, False, False]
    assert [runs_event(sc, ev) for ev in sc.events] == fired


def test_a_takeoff_area_inside_the_keep_out_warns() -> None:
    from encircle.sim.scenario import scenario_warnings

    outside = _doc(True)  # staged 80 m south of C, outside the fingers
    assert scenario_warnings(parse_scenario(outside, origin="t")) == []
    inside = _doc(True)
    inside["fleet"] = {**inside["fleet"], "origin_m": [0.0, 0.0]}  # the default: C
    inside["events"] = [{"t_s": 30.0, "join": 2}]  # joiners take off there too
    (text,) = scenario_warnings(parse_scenario(inside, origin="t"))
    assert text.startswith("10 of 10 drones take off inside the shape's curve")
    assert "[fleet] origin_m" in text
    # without a keep-out the interior may be flown: no warning
    free = _doc(False)
    free["fleet"] = {**free["fleet"], "origin_m": [0.0, 0.0]}
    assert scenario_warnings(parse_scenario(free, origin="t")) == []


def test_takeoff_batches_are_where_the_world_spawns_its_drones() -> None:
    """The take-off checks lay the batches out as the simulator does (a grid is laid
    out per batch, so one call for all drones would put them elsewhere)."""
    import numpy as np

    from encircle.sim.scenario import _takeoff_batches

    doc = _doc(True)
    doc["events"] = [{"t_s": 0.1, "join": 3}]
    sc = parse_scenario(doc, origin="t")
    batches = _takeoff_batches(sc.fleet, sc.events, sc.run.seed)
    assert [len(b) for b in batches] == [8, 3]
    world = World(sc, record=False)
    np.testing.assert_array_equal(world.fleet.quad.position_ned[:, :2], batches[0])
    world.run(until_s=0.12)  # the join fires at the step of 0.1 s
    np.testing.assert_allclose(world.fleet.quad.position_ned[8:, :2], batches[1], atol=0.01)
    one_call = sc.fleet.ground_positions(11, 0, sc.run.seed)
    assert not np.allclose(one_call[:8], batches[0])


def test_a_drone_climbing_inside_the_keep_out_climbs_straight_up() -> None:
    """The keep-out acts once the climb is done, as on a real drone (whose autopilot's
    take-off climbs straight up): its wall pushed a drone taking off inside the curve
    sideways at full repulsion speed near the ground, into the drones parked there (a
    fuzz document: 0.6 m from a parked joiner)."""
    doc = _doc(True)
    doc["fleet"] = {**doc["fleet"], "drones": 1, "origin_m": [0.0, 0.0]}
    doc["run"]["duration_s"] = 12.0
    world = World(parse_scenario(doc, origin="test"), record=False, tap=[0])
    core = world.cores[0]
    sideways: list[float] = []
    seen = None
    while world.time < 12.0 and not core.climbed:
        world.step()
        rec = world.last_control
        if rec and rec is not seen and not core.climbed:  # each control step once
            seen = rec
            v = rec["velocity_ned"][0]
            sideways.append(float(np.hypot(v[0], v[1])))
    assert core.climbed and len(sideways) > 20
    assert max(sideways) < 0.5, max(sideways)
    world.run()  # then out of the interior at its height
    ko = world._keep_out()
    assert ko is not None and not ko.inside(world.fleet.quad.position_ned).any()

"""Short seeded end-to-end simulations of the world (formation, spacing, separation, events)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest

from encircle.shapes import Pose
from encircle.sim.metrics import nearest_distances, planar_bearings, spacing_error
from encircle.sim.scenario import parse_scenario
from encircle.sim.world import World, takeoff_positions


def doc(**sections: Any) -> dict[str, Any]:
    base: dict[str, Any] = {
        "shape": {"kind": "circle", "harmonics": 8, "scale_m": 12.0},
        "fleet": {"drones": 8, "takeoff": "line", "spacing_m": 3.0, "ground_below_m": 10.0},
        "run": {"duration_s": 30.0, "dt_s": 0.02, "seed": 2},
    }
    for k, v in sections.items():
        base[k] = {**base.get(k, {}), **v} if isinstance(v, dict) else v
    return base


def run(d: dict[str, Any]) -> tuple[World, dict[str, Any]]:
    w = World(parse_scenario(d, origin="test"))
    r = w.run()
    return w, r.summary


def test_formation_spacing_and_separation() -> None:
    w, s = run(doc())
    assert s["slots_distinct"] and s["drones_final"] == 8
    assert s["time_to_formation_s"] is not None and s["time_to_formation_s"] < 25.0
    assert s["formation_error_m"]["rms"] < 0.5
    assert s["spacing_error_deg"]["max"] < 1.0
    assert s["min_separation_m"] >= 1.0 and s["collisions"] == 0
    assert s["messages"] > 0
    # drones point their camera at C
    p = w.fleet.quad.position_ned
    yaw = w.fleet.quad.attitude_rad[:, 2]
    to_c = np.arctan2(-p[:, 1], -p[:, 0])
    assert np.max(np.abs(np.angle(np.exp(1j * (yaw - to_c))))) < math.radians(3.0)


@pytest.mark.parametrize("protocol", ["gossip-rank", "paper-static", "paper-dynamic"])
def test_every_protocol_flies_a_formation(protocol: str) -> None:
    # paper-dynamic assumes time between joins (§3.2): the world boots its agents one by one
    _, s = run(doc(fleet={"drones": 5, "protocol": protocol}, run={"duration_s": 30.0}))
    assert s["slots_distinct"] and s["drones_final"] == 5
    assert s["formation_error_m"]["rms"] < 0.5


def test_same_seed_same_run() -> None:
    d = doc(run={"duration_s": 8.0})
    a = World(parse_scenario(d)).run().trajectory
    b = World(parse_scenario(d)).run().trajectory
    np.testing.assert_array_equal(a.position_ned, b.position_ned)


def test_protocol_is_event_driven() -> None:
    w = World(parse_scenario(doc(run={"duration_s": 10.0})))
    ticks = 0
    for agent in w.agents.values():
        original = agent.tick

        def counted(now: float, _f: Any = original) -> Any:
            nonlocal ticks
            ticks += 1
            return _f(now)

        agent.tick = counted
    w.run()
    steps_times_drones = w.step_index * 8
    assert 0 < ticks < steps_times_drones / 5


def test_leave_announced_silent_and_join_over_lossy_network() -> None:
    d = doc(
        fleet={"drones": 10},
        network={"loss": 0.2},
        events=[
            {"t_s": 18.0, "leave": 2},
            {"t_s": 18.0, "leave": 1, "silent": True},
            {"t_s": 22.0, "join": 2},
        ],
        run={"duration_s": 70.0},
    )
    w, s = run(d)
    assert s["drones_final"] == 9
    assert s["slots_distinct"]
    assert s["collisions"] == 0 and s["min_separation_m"] >= 1.0
    assert s["formation_error_m"]["rms"] < 0.5
    assert s["spacing_error_deg"]["max"] < 1.5
    assert len(w.event_log) == 3


def test_static_obstacle_is_avoided() -> None:
    # one drone from the origin to its slot straight north, an obstacle half way
    d = doc(
        shape={"kind": "circle", "scale_m": 30.0},
        fleet={"drones": 1, "takeoff": "explicit", "positions_m": [[0.0, 0.0]]},
        events=[{"t_s": 0.0, "obstacle": {"position_m": [15.0, 0.3, 0.0], "radius_m": 2.0}}],
        run={"duration_s": 40.0},
    )
    w = World(parse_scenario(d))
    r = w.run()
    p = r.trajectory.position_ned
    surface = np.linalg.norm(p - np.array([15.0, 0.3, 0.0]), axis=1) - 2.0
    assert surface.min() > 0.5
    assert np.linalg.norm(p[-1] - np.array([30.0, 0.0, 0.0])) < 0.5


def test_new_pose_broadcast_mid_mission() -> None:
    d = doc(
        network={"loss": 0.1},
        events=[{"t_s": 20.0, "pose": {"scale_m": 16.0, "rotation_deg": 0.0}}],
        run={"duration_s": 40.0},
    )
    w, s = run(d)
    radius = np.hypot(w.fleet.quad.position_ned[:, 0], w.fleet.quad.position_ned[:, 1])
    np.testing.assert_allclose(radius, 16.0, atol=0.5)
    assert s["formation_error_m"]["rms"] < 0.5


def test_moved_reference_translates_the_formation() -> None:
    from encircle.geo import Reference, geodetic_to_ned

    ref = {"lat": 49.443, "lon": 1.099, "alt_m": 60.0}
    new = Reference(49.443 + 10.0 / 111_195.0, 1.099, 60.0)  # ~10 m north
    d = doc(
        reference=ref,
        events=[
            {
                "t_s": 15.0,
                "pose": {
                    "scale_m": 12.0,
                    "reference": {"lat": new.lat_deg, "lon": new.lon_deg, "alt_m": 60.0},
                },
            }
        ],
        run={"duration_s": 40.0},
    )
    w, s = run(d)
    offset = geodetic_to_ned(
        new.lat_deg,
        new.lon_deg,
        60.0,
        Reference(**{"lat_deg": ref["lat"], "lon_deg": ref["lon"], "alt_m": ref["alt_m"]}),
    )
    centre = w.fleet.quad.position_ned.mean(axis=0)
    assert centre[0] == pytest.approx(float(offset[0]), abs=0.5)
    assert s["formation_error_m"]["rms"] < 0.5


def test_border_following() -> None:
    d = doc(
        fleet={"drones": 1},
        events=[{"t_s": 12.0, "follow": {"drone": 0, "rate_deg_s": 5.0}}],
        run={"duration_s": 32.0},
    )
    w, _ = run(d)
    p = w.fleet.quad.position_ned[0]
    bearing = math.degrees(math.atan2(p[1], p[0])) % 360.0
    # 20 s at 5°/s = 100°, minus the ramp-tracking lag of a P position loop: rate/γ
    # with γ = V̄/D̄ = 0.5 1/s, i.e. 10°
    assert bearing == pytest.approx(100.0 - 5.0 / 0.5, abs=3.0)
    assert math.hypot(p[0], p[1]) == pytest.approx(12.0, abs=0.5)


def test_takeoff_patterns_are_separated() -> None:
    for pattern in ("line", "grid", "random"):
        first = takeoff_positions(pattern, 30, 3.0, seed=4)
        later = takeoff_positions(pattern, 10, 3.0, start=30, first_batch=30, seed=4)
        allp = np.concatenate([first, later])
        d = np.linalg.norm(allp[:, None] - allp[None], axis=2)
        np.fill_diagonal(d, np.inf)
        assert d.min() >= 0.6 * 3.0 - 1e-9, pattern


def test_metrics_helpers() -> None:
    beta = 2 * np.pi * np.arange(6) / 6
    pts = np.stack([np.cos(beta), np.sin(beta), np.zeros(6)], axis=1) * 10
    th = planar_bearings(pts, Pose())
    assert spacing_error(th, np.arange(6), 6) == pytest.approx(0.0, abs=1e-12)
    th2 = th.copy()
    th2[2] += math.radians(2.0)
    assert math.degrees(spacing_error(th2, np.arange(6), 6)) == pytest.approx(2.0)
    near = nearest_distances(pts)
    np.testing.assert_allclose(near, 10.0)
    tilted = Pose(tilt_axis=(1.0, 0.0, 0.0), tilt_angle_rad=0.3)
    from encircle.shapes import builtin

    m = builtin("circle", pose=Pose(scale=10.0, tilt_angle_rad=0.3)).points_ned(beta)
    np.testing.assert_allclose(
        np.angle(np.exp(1j * (planar_bearings(m, tilted) - beta))), 0, atol=1e-9
    )


def test_climbing_drones_fly_the_autopilots_takeoff() -> None:
    """Until its climb is done a drone flies its autopilot's take-off, as on a real drone
    (the runtime streams no formation setpoint before; ArduPilot's NAV_TAKEOFF climbs
    straight up over its take-off point): the setpoints of the climbing rows are
    :func:`hold_velocity` toward the take-off point, the simulated MAVLink autopilot's
    own law, not the formation step's (whose avoidance pushed climbers sideways near
    the ground, into drones parked there)."""
    from encircle.sim.library import bench_document
    from encircle.vehicle.autopilot import SimAutopilot, SimCopterConfig
    from encircle.vehicle.model import hold_velocity

    world = World(parse_scenario(bench_document(12, 6.0), origin="t"), record=False, tap=[0])
    checked = 0
    seen: dict[str, Any] | None = None
    while world.time < 6.0:
        world.step()
        climbing = world._climbing  # as the step's formation step saw them
        rec = world.last_control
        if rec is seen:  # no control step in this step (the autopilot held its setpoint)
            continue
        seen = rec
        if not rec or not climbing.any() or len(rec["ids"]) != climbing.size:
            continue
        rows = np.flatnonzero(climbing)
        top = np.column_stack([world._homes[rows, :2], world._top_z[rows]])
        expected = hold_velocity(top, rec["positions"][rows])
        np.testing.assert_array_equal(rec["velocity_ned"][rows], expected)
        assert np.all(np.hypot(expected[:, 0], expected[:, 1]) < 0.5)
        checked += rows.size
    assert checked > 100
    # one law: the simulated autopilot's take-off and holds
    ap = SimAutopilot(SimCopterConfig())
    target = np.array([3.0, -4.0, -5.0])
    np.testing.assert_array_equal(
        ap._hold_velocity(target), hold_velocity(target, ap.state.position_ned[0])[0]
    )


def test_control_step_runs_at_control_hz_and_the_autopilot_holds_its_setpoint(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """``[run] control_hz = 10`` at dt 0.02 s: the drones' control step (one
    ``formation_step`` for the fleet) runs every 5th step; in between every drone that
    is not climbing gets the last setpoint again (the autopilot holds it), while the
    velocity loop and the physics run at every step.  The default is the runtime's."""
    import encircle.sim.world as world_mod
    from encircle.limits import DEFAULT_CONTROL_HZ
    from encircle.runtime.agent import AgentConfig
    from encircle.runtime.fleet import FleetConfig
    from encircle.sim.scenario import RunSpec

    assert RunSpec().control_hz == DEFAULT_CONTROL_HZ
    assert AgentConfig.control_hz == FleetConfig.control_hz == DEFAULT_CONTROL_HZ
    assert parse_scenario(doc(), origin="t").run.control_every == round(
        1 / (DEFAULT_CONTROL_HZ * 0.02)
    )
    world = World(parse_scenario(doc(run={"control_hz": 10.0}), origin="t"), record=False)
    assert world.scenario.run.control_every == 5
    controls: list[int] = []
    commands: list[tuple[int, np.ndarray, np.ndarray]] = []
    formation, velocity = world_mod.formation_step, world_mod.velocity_step

    def counted(*a: Any, **k: Any) -> Any:
        controls.append(world.step_index)
        return formation(*a, **k)

    def seen(loop: Any, vcmd: np.ndarray, *a: Any, **k: Any) -> Any:
        commands.append((world.step_index, vcmd.copy(), world._climbing.copy()))
        return velocity(loop, vcmd, *a, **k)

    monkeypatch.setattr(world_mod, "formation_step", counted)
    monkeypatch.setattr(world_mod, "velocity_step", seen)
    world.run(until_s=12.0)
    assert len(commands) == world.step_index  # the velocity loop at every step
    assert all(i % 5 == 0 for i in controls[1:])  # no join or leave in this flight
    assert len(controls) == world.step_index // 5 + (world.step_index % 5 > 0)
    held = 0
    last: np.ndarray | None = None
    last_climbing = np.zeros(0, dtype=bool)
    for i, vcmd, climbing in commands:
        if i in controls:
            last, last_climbing = vcmd, climbing
            continue
        assert last is not None
        flying = ~climbing & ~last_climbing  # a climber's setpoint is its autopilot's
        np.testing.assert_array_equal(vcmd[flying], last[flying])
        held += int(flying.sum())
    assert held > 1000

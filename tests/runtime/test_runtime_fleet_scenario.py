"""``fleet --scenario`` without processes: what runs, what is refused, how it is measured."""

from __future__ import annotations

import math
import signal
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from encircle.cli import main
from encircle.errors import ScenarioError
from encircle.protocol import parse_option
from encircle.runtime.fleet import catches
from encircle.runtime.fleet_scenario import _climb_m, _Runner, check_runnable
from encircle.sim.metrics import (
    FormationWindow,
    close_pairs,
    distance_to_curve,
    nearest_distances,
    slots_distinct,
)
from encircle.sim.scenario import load_scenario, parse_scenario
from encircle.sim.takeoff import takeoff_positions
from encircle.sim.world import World

EXAMPLES = Path(__file__).resolve().parents[2] / "examples" / "scenarios"

BASE = """
[shape]
kind = "circle"
scale_m = 8.0
[fleet]
drones = 3
ground_below_m = 8.0
[run]
duration_s = 30.0
"""


def _scenario(extra: str = "") -> object:
    import tomllib

    return parse_scenario(tomllib.loads(BASE + extra), origin="s.toml")


# ---------------------------------------------------------------- pose events


def test_pose_events_keep_the_values_in_force() -> None:
    import tomllib

    doc = tomllib.loads(
        BASE
        + """
[[events]]
t_s = 20.0
pose = {rotation_deg = 90.0}
[[events]]
t_s = 10.0
[events.pose]
scale_m = 12.0
tilt = {axis = [0, 1, 0], angle_deg = 5.0}
reference = {lat = 49.4431, lon = 1.099, alt_m = 61.0}
"""
    )
    s = parse_scenario(doc, origin="s.toml")
    first, second = s.events
    assert first.t_s == 10.0 and second.t_s == 20.0
    assert first.pose is not None and second.pose is not None
    assert first.pose.scale == 12.0 and first.pose.rotation_rad == 0.0
    # the later event gives only the rotation: scale, tilt and C stay those of t = 10 s
    assert second.pose.scale == 12.0
    assert second.pose.rotation_rad == pytest.approx(math.pi / 2)
    assert second.pose.tilt_axis == (0.0, 1.0, 0.0)
    assert second.pose.tilt_angle_rad == pytest.approx(math.radians(5.0))
    assert second.reference == first.reference and first.reference is not None
    assert first.reference.alt_m == 61.0


def test_pose_event_round_trips_and_flies_in_the_simulator() -> None:
    from encircle.sim.scenario import dump_scenario

    s = _scenario("[[events]]\nt_s = 2.0\npose = {rotation_deg = 180.0}\n")
    again = parse_scenario(__import__("tomllib").loads(dump_scenario(s)), origin="s.toml")
    assert again.events == s.events
    world = World(s, record=False)
    world.run(until_s=3.0)
    assert len(world._epochs) == 2
    assert world._epochs[1][0].rotation_rad == pytest.approx(math.pi)


# ---------------------------------------------------------------- refused features


@pytest.mark.parametrize(
    ("extra", "words"),
    [
        ("[network]\nloss = 0.1\n", "[network]"),
        ("[avoidance]\nthreshold_m = 7.0\n", "[avoidance]"),
        (
            "[[events]]\nt_s = 5.0\nobstacle = {position_m = [1.0, 0.0, 0.0], radius_m = 1.0}\n",
            "t_s = 0",
        ),
        (
            "[[events]]\nt_s = 5.0\nfollow = {drone = 0}\n[[events]]\nt_s = 9.0\n"
            "follow = {drone = 0}\n",
            "two follow",
        ),
        ("[[events]]\nt_s = 5.0\njoin = 62\n", "at most 64"),
    ],
)
def test_features_without_a_knob_are_refused(extra: str, words: str) -> None:
    """(Batteries and spares do run on real processes: test_runtime_fleet_scenario_e2e.)"""
    s = _scenario(extra)
    with pytest.raises(ScenarioError, match=words.replace("[", r"\[").replace("]", r"\]")):
        check_runnable(s)  # type: ignore[arg-type]


def test_static_protocol_refused() -> None:
    doc = BASE.replace("ground_below_m = 8.0", 'ground_below_m = 8.0\nprotocol = "paper-static"')
    import tomllib

    s = parse_scenario(tomllib.loads(doc), origin="s.toml")
    with pytest.raises(ScenarioError, match="fleet size in advance"):
        check_runnable(s)


def test_examples_are_runnable() -> None:
    for name in ("fleet-rotation-6.toml", "fleet-rotation-10.toml", "fleet-small.toml"):
        check_runnable(load_scenario(EXAMPLES / name))


def test_cli_refuses_with_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "lossy.toml"
    path.write_text(BASE + "[network]\nloss = 0.1\n", encoding="utf-8")
    assert main(["fleet", "--scenario", str(path), "--workdir", str(tmp_path / "w")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "[network]" in err and "Traceback" not in err
    assert not (tmp_path / "w").exists()  # nothing launched, nothing written
    assert main(["fleet", "--scenario", str(path), "--drones", "3"]) == 2
    assert "replaces" in capsys.readouterr().err
    assert main(["fleet", "--scenario", str(path), "--duration-s", "10"]) == 2
    assert "--duration-s" in capsys.readouterr().err
    assert main(["fleet", "--drones", "3"]) == 2
    assert "--scenario" in capsys.readouterr().err
    assert main(["fleet", "--scenario", str(tmp_path / "missing.toml")]) == 2
    assert "cannot read" in capsys.readouterr().err


# ---------------------------------------------------------------- launch arguments


class _NoFleet:
    def __init__(self) -> None:
        self.drones: list[object] = []


def test_agent_arguments_carry_obstacles_follow_and_climb() -> None:
    s = _scenario(
        "[[events]]\nt_s = 0.0\nobstacle = {position_m = [1.5, -2.0, 0.0], radius_m = 1.25}\n"
        "[[events]]\nt_s = 12.0\nfollow = {drone = 3, rate_deg_s = 2.0}\n"
        "[[events]]\nt_s = 5.0\njoin = 1\n"
    )
    r = _Runner(s, _NoFleet(), 5.0)  # type: ignore[arg-type]
    args = list(r.agent_args(0, 0.0))
    assert args[args.index("--obstacle") + 1] == "1.5,-2.0,0.0,1.25"
    assert args[args.index("--takeoff-m") + 1] == repr(_climb_m(s))  # type: ignore[arg-type]
    assert "--follow-at-s" not in args  # drone 0 does not follow
    joiner = list(r.agent_args(3, 5.0))  # drone 3 joins at 5 s, follows at 12 s
    assert joiner[joiner.index("--follow-at-s") + 1] == "7.0"
    assert joiner[joiner.index("--follow-rate-deg-s") + 1] == "2.0"
    # no option the scenario does not need (the agent may not know them)
    plain = _Runner(_scenario(), _NoFleet(), 5.0)  # type: ignore[arg-type]
    assert not any(a.startswith("--follow") or a == "--obstacle" for a in plain.agent_args(0, 0))


def test_fleet_scenario_passes_the_protocol_table_to_every_agent() -> None:
    s = _scenario("[protocol]\nrelay_hops = 4\nbeat_s = 0.75\n")
    check_runnable(s)  # type: ignore[arg-type]  # processes can take the table
    r = _Runner(s, _NoFleet(), 5.0)  # type: ignore[arg-type]
    for drone in (0, 2):
        args = list(r.agent_args(drone, 0.0))
        given = [args[i + 1] for i, a in enumerate(args) if a == "--protocol-option"]
        assert given == ["beat_s=0.75", "relay_hops=4"]
        # what the agents read back is the scenario's table
        options = tuple(parse_option("gossip-rank", g) for g in given)
        assert options == s.protocol_options  # type: ignore[attr-defined]
    plain = _Runner(_scenario(), _NoFleet(), 5.0)  # type: ignore[arg-type]
    assert "--protocol-option" not in plain.agent_args(0, 0.0)


def test_agent_seeds_stay_in_the_agents_seed_range() -> None:
    from encircle.limits import MAX_SEED

    # the largest [run] seed: seed * 1000 + drone would overflow the agent's --seed range
    r = _Runner(_scenario(f"seed = {MAX_SEED}\n"), _NoFleet(), 5.0)  # type: ignore[arg-type]
    seeds = []
    for d in range(64):
        args = list(r.agent_args(d, 0.0))
        seeds.append(int(args[args.index("--seed") + 1]))
    assert all(0 <= v <= MAX_SEED for v in seeds) and len(set(seeds)) == 64
    small = _Runner(_scenario("seed = 7\n"), _NoFleet(), 5.0)  # type: ignore[arg-type]
    assert small.agent_args(2, 0.0)[1] == "7002"  # unchanged below the limit


def test_takeoff_layout_is_the_simulators() -> None:
    s = load_scenario(EXAMPLES / "fleet-rotation-10.toml")
    world = World(s, record=False)
    fl = s.fleet
    pts = takeoff_positions(
        fl.takeoff, fl.drones, fl.spacing_m, origin_m=fl.origin_m, seed=s.run.seed
    )
    np.testing.assert_allclose(world.fleet.quad.position_ned[:, :2], pts)


def test_copters_fly_in_the_scenarios_wind_and_gps(tmp_path: Path) -> None:
    import tomllib

    from encircle.runtime.fleet_scenario import write_air_file
    from encircle.vehicle.air import parse_air

    text = BASE + "[wind]\nmean_ms = [2.0, -1.0]\ngust_std_ms = 0.5\n[gps]\nnoise_m = 0.4\n"
    path = tmp_path / "windy.toml"
    path.write_text(text, encoding="utf-8")
    s = load_scenario(path)
    check_runnable(s)  # wind and GPS have a knob: the copters' --air file
    for air_path in (path, write_air_file(s, tmp_path / "air.toml")):
        air = parse_air(tomllib.loads(air_path.read_text(encoding="utf-8")), str(air_path))
        assert air.wind == s.wind and air.gps == s.gps
    r = _Runner(s, _NoFleet(), 5.0, str(path))  # type: ignore[arg-type]
    assert r.sim_args == ("--air", str(path))


def test_catches_reads_the_signal_mask() -> None:
    import os

    assert catches(os.getpid(), signal.SIGINT)  # Python installs a SIGINT handler
    assert not catches(os.getpid(), signal.SIGUSR2)
    assert not catches(2**22 + 12345, signal.SIGUSR1)  # no such process


# ---------------------------------------------------------------- shared metrics


@given(st.integers(0, 2**32 - 1), st.integers(2, 12), st.floats(0.5, 5.0))
def test_close_pairs_agree_with_nearest(seed: int, n: int, radius: float) -> None:
    rng = np.random.default_rng(seed)
    p = rng.uniform(-5, 5, (n, 3))
    ids = np.arange(10, 10 + n, dtype=np.int64)
    pairs = close_pairs(p, ids, radius)
    near = nearest_distances(p)
    for k in range(n):
        assert (near[k] < radius) == any(int(ids[k]) in pair for pair in pairs)
    for a, b in pairs:
        assert a < b and np.linalg.norm(p[a - 10] - p[b - 10]) < radius


def test_slots_distinct() -> None:
    assert slots_distinct(np.array([1, 0, 2]), np.array([3, 3, 3]))
    assert not slots_distinct(np.array([1, 1, 2]), np.array([3, 3, 3]))
    assert not slots_distinct(np.array([1, 0, -1]), np.array([3, 3, 3]))
    assert not slots_distinct(np.array([1, 0]), np.array([2, 3]))
    assert slots_distinct(np.zeros(0, np.int64), np.zeros(0, np.int64))


def test_distance_to_curve_of_a_circle() -> None:
    beta = np.linspace(0, 2 * math.pi, 720, endpoint=False)
    curve = np.stack([10 * np.cos(beta), 10 * np.sin(beta), np.zeros_like(beta)], axis=1)
    pts = np.array([[0.0, 0.0, 0.0], [12.0, 0.0, 0.0], [0.0, 7.0, 1.0], [10.0, 0.0, 0.0]])
    d = distance_to_curve(pts, curve)
    np.testing.assert_allclose(d, [10.0, 2.0, math.hypot(3.0, 1.0), 0.0], atol=2e-3)


def test_formation_window_is_the_simulators_summary() -> None:
    s = _scenario("[[events]]\nt_s = 12.0\nleave = 1\n")
    world = World(s, record=False)
    world.run()
    window = FormationWindow(10.0)
    for t, err, spacing in world._window:
        window.add(t, err, spacing)
    ours = window.summary(len(world.fleet.ids))
    theirs = world.summary()
    assert ours["formation_error_m"] == theirs["formation_error_m"]
    assert ours["spacing_error_deg"] == theirs["spacing_error_deg"]
    empty = FormationWindow().summary(3)
    assert math.isinf(empty["formation_error_m"]["rms"])
    w = FormationWindow(1.0)
    w.add(0.0, np.array([5.0]), 0.0)
    w.add(2.0, np.array([1.0, math.nan]), math.nan)  # the old sample leaves the window
    out = w.summary(2)
    assert math.isinf(out["formation_error_m"]["rms"]) and out["formation_error_m"]["max"] > 1e9
    assert math.isinf(out["spacing_error_deg"]["max"])

"""Scenario TOML: parsing, defaults, round trips and errors naming the key."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from encircle.errors import ScenarioError
from encircle.sim.scenario import dump_scenario, load_scenario, parse_scenario

ISSUE_EXAMPLE = """
[shape]
kind = "pear"
harmonics = 250
scale_m = 20.0
rotation_deg = 0.0
tilt = {axis = [1, 0, 0], angle_deg = 0.0}
[reference]
lat = 49.443
lon = 1.099
alt_m = 60.0
[fleet]
drones = 20
takeoff = "line"
spacing_m = 3.0
[network]
loss = 0.0
delay_ms = [1.0, 20.0]
[avoidance]
threshold_m = 6.0
safety_radius_m = 1.0
[[events]]
t_s = 60.0
leave = 8
[[events]]
t_s = 90.0
join = 5
[run]
duration_s = 180.0
dt_s = 0.02
seed = 1
"""


def write(tmp_path: Path, text: str, name: str = "s.toml") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def test_issue_example_parses(tmp_path: Path) -> None:
    s = load_scenario(write(tmp_path, ISSUE_EXAMPLE))
    assert s.fleet.drones == 20 and s.fleet.takeoff == "line"
    assert [e.kind for e in s.events] == ["leave", "join"]
    assert s.events[0].count == 8 and not s.events[0].silent
    assert s.run.duration_s == 180.0 and s.avoidance.threshold_m == 6.0
    assert s.shape.pose.scale == 20.0
    assert len(s.shape.harmonics) == 250


def test_round_trip(tmp_path: Path) -> None:
    text = (
        ISSUE_EXAMPLE
        + """
[[events]]
t_s = 30.0
obstacle = {position_m = [5.0, 5.0, 0.0], radius_m = 2.0}
[[events]]
t_s = 100.0
[events.pose]
scale_m = 25.0
rotation_deg = 30.0
tilt = {axis = [0, 1, 0], angle_deg = 10.0}
reference = {lat = 49.4431, lon = 1.0991, alt_m = 61.0}
[[events]]
t_s = 120.0
follow = {drone = 3, rate_deg_s = 0.5}
[[events]]
t_s = 130.0
leave = 2
silent = true
[wind]
mean_ms = [2.0, -1.0]
gust_std_ms = 0.5
[gps]
rate_hz = 5.0
noise_m = 0.3
"""
    )
    s = load_scenario(write(tmp_path, text))
    again = load_scenario(write(tmp_path, dump_scenario(s), "again.toml"))
    assert again == s
    kinds = [e.kind for e in s.events]
    assert kinds == ["obstacle", "leave", "join", "pose", "follow", "leave"]
    pose = s.events[3].pose
    assert pose is not None and math.isclose(pose.rotation_rad, math.radians(30.0))


def test_samples_file_relative_to_scenario(tmp_path: Path) -> None:
    beta = np.linspace(0, 2 * np.pi, 360, endpoint=False)
    (tmp_path / "data").mkdir()
    (tmp_path / "data" / "blob.csv").write_text(
        "beta_rad,distance_m\n" + "\n".join(f"{b},{2 + np.cos(3 * b) / 4}" for b in beta)
    )
    sub = tmp_path / "scen"
    sub.mkdir()
    s = load_scenario(write(sub, '[shape]\nsamples = "../data/blob.csv"\nthreshold = 1e-3\n'))
    assert list(s.shape.harmonics.index) == [0, 3]  # the DC term and n = 3
    d = s.shape.distance(np.array([0.0]))
    assert d[0] == pytest.approx(20.0 * 2.25, rel=1e-6)


@pytest.mark.parametrize(
    ("text", "key"),
    [
        ("[run]\nduration_s = -5.0\n", "duration_s"),
        ("[run]\nbogus = 1\n", "bogus"),
        ("[fleet]\ndrones = 5\n[[events]]\nt_s = 1.0\nleave = 6\n", "leave"),
        ("[reference]\nlat = nan\n", "lat"),
        ('[shape]\nkind = "nope"\n', "shape"),
        ('[shape]\nkind = "pear"\nparams = {zz = 1.0}\n', "shape"),
        ('[fleet]\ntakeoff = "circle"\n', "takeoff"),
        ("[network]\nloss = 1.5\n", "loss"),
        ("[network]\ndelay_ms = [5.0, 1.0]\n", "delay_ms"),
        ("[avoidance]\nthreshold_m = 1.0\nsafety_radius_m = 2.0\n", "safety_radius_m"),
        ("[[events]]\nt_s = 1.0\n", "t_s"),
        ("[[events]]\nt_s = 1.0\njoin = 1\nleave = 1\n", "t_s"),
        ("[[events]]\nt_s = 1.0\nobstacle = {position_m = [1, 2]}\n", "position_m"),
        ('[fleet]\ntakeoff = "explicit"\n', "positions_m"),
        ('[fleet]\nprotocol = "carrier-pigeon"\n', "protocol"),
        ('[shape]\nsamples = "missing.csv"\n', "missing.csv"),
        ("[weather]\nrain = 1\n", "weather"),
        ("[run]\nseed = 1.5\n", "seed"),
        ("[run]\nseed = 4294967296\n", "seed"),  # above MAX_SEED, as every --seed option
        (
            "[shape]\nscale_m = 40.0\ntilt = {axis = [1, 0, 0], angle_deg = 80.0}\n",
            "ground_below_m",
        ),
        ("[[events]]\nt_s = 1.0\npose = {scale_m = 40.0, tilt = {angle_deg = 80.0}}\n", "pose"),
        # a named drone must be flying: not yet launched, or already gone by name
        ("[fleet]\ndrones = 5\n[[events]]\nt_s = 1.0\nleave = 1\ndrones = [7]\n", "drone 7"),
        (
            "[fleet]\ndrones = 5\n[[events]]\nt_s = 1.0\nleave = 1\ndrones = [2]\n"
            "[[events]]\nt_s = 2.0\nleave = 1\ndrones = [2]\n",
            "drone 2 has already left",
        ),
        (
            "[fleet]\ndrones = 5\n[[events]]\nt_s = 1.0\nleave = 1\ndrones = [0]\n"
            "[[events]]\nt_s = 2.0\nfollow = {drone = 0}\n",
            "follow.drone",
        ),
        # drones standing closer than the safety radius would "collide" before take-off
        ("[fleet]\nspacing_m = 0.8\n", "spacing_m"),
        # the runtime's control rates: 10 to 50 Hz
        ("[run]\ncontrol_hz = 5.0\n", "control_hz"),
        (
            '[fleet]\ntakeoff = "grid"\nspacing_m = 2.0\n[avoidance]\nsafety_radius_m = 2.5\n',
            "2.00 m",
        ),
        (
            '[fleet]\ntakeoff = "explicit"\npositions_m = [[0, 0], [5, 0], [0, 0.5]]\n',
            "positions_m",
        ),
        # paper-static's fleet size is fixed: a joiner (or a spare) would take a held slot
        ('[fleet]\nprotocol = "paper-static"\n[[events]]\nt_s = 5.0\njoin = 2\n', "join"),
        (
            '[fleet]\nprotocol = "paper-static"\n[battery]\ncapacity_wh = 9.0\n'
            "[spares]\ncount = 1\n",
            "[spares] count",
        ),
        # an elliptic shape cannot be bearing-spaced: refused at load, not mid-flight
        ('[shape]\nkind = "pear"\nshape_kind = "elliptic"\nspacing = "bearing"\n', "spacing"),
        # the paper's eq. (3) is polar only: the refusal names [paper]
        (
            '[shape]\nkind = "pear"\nshape_kind = "elliptic"\n[paper]\nreproduction = true\n',
            "[paper]",
        ),
    ],
)
def test_errors_name_the_key_and_file(tmp_path: Path, text: str, key: str) -> None:
    path = write(tmp_path, text, "bad.toml")
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    message = str(info.value)
    assert key in message
    assert "bad.toml" in message
    assert "\n" not in message


def test_not_toml(tmp_path: Path) -> None:
    with pytest.raises(ScenarioError, match="not valid TOML"):
        load_scenario(write(tmp_path, "[shape\nkind="))


def test_missing_file(tmp_path: Path) -> None:
    with pytest.raises(ScenarioError, match="cannot read"):
        load_scenario(tmp_path / "nope.toml")


def test_explicit_takeoff() -> None:
    s = parse_scenario({"fleet": {"takeoff": "explicit", "positions_m": [[0, 0], [0, 5]]}})
    assert s.fleet.drones == 2
    with pytest.raises(ScenarioError, match="drones"):
        parse_scenario(
            {"fleet": {"takeoff": "explicit", "drones": 3, "positions_m": [[0, 0], [0, 5]]}}
        )


def test_a_joiner_can_be_named_in_a_later_leave() -> None:
    events = [{"t_s": 1.0, "join": 2}, {"t_s": 5.0, "leave": 1, "drones": [6]}]
    s = parse_scenario({"fleet": {"drones": 5}, "events": events})
    assert s.events[1].drones == (6,)
    with pytest.raises(ScenarioError, match="drone 7 has not taken off"):
        parse_scenario(
            {"fleet": {"drones": 5}, "events": [*events[:1], {**events[1], "drones": [7]}]}
        )


def test_take_off_layouts_at_the_safety_radius_are_accepted() -> None:
    s = parse_scenario({"fleet": {"drones": 30, "takeoff": "grid", "spacing_m": 1.0}})
    assert s.fleet.spacing_m == 1.0  # exactly the 1 m safety radius apart: no collision
    with pytest.raises(ScenarioError, match="joiners of join event #1"):
        parse_scenario(
            {
                "fleet": {"takeoff": "explicit", "positions_m": [[0, 0], [9, 0]], "spacing_m": 0.5},
                "events": [{"t_s": 5.0, "join": 2}],  # beyond the list: a line 0.5 m apart
            }
        )

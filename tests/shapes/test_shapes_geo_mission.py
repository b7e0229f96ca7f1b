"""Geodetic <-> NED round trips and mission TOML round trips / errors."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from encircle.errors import MissionError
from encircle.geo import NedFrame, Reference, geodetic_to_ned, haversine_m, ned_to_geodetic
from encircle.mission import (
    Mission,
    dumps_mission,
    load_mission,
    loads_mission,
    save_mission,
)
from encircle.shapes import Harmonics, Pose, Shape, builtin

refs = st.builds(
    Reference,
    st.floats(-85, 85, allow_nan=False),
    st.floats(-180, 180, allow_nan=False),
    st.floats(-100, 3000, allow_nan=False),
)


@given(ref=refs, seed=st.integers(0, 2**31))
def test_ned_geodetic_round_trip(ref: Reference, seed: int) -> None:
    ned = np.random.default_rng(seed).uniform(-2000, 2000, (25, 3))
    lat, lon, alt = ned_to_geodetic(ned, ref)
    back = geodetic_to_ned(lat, lon, alt, ref)
    np.testing.assert_allclose(back, ned, atol=1e-6)


@given(ref=refs, seed=st.integers(0, 2**31))
def test_ned_frame_is_geodetic_to_ned_one_point_at_a_time(ref: Reference, seed: int) -> None:
    """The runtime's per-fix conversion (plain floats) agrees with the NumPy one."""
    frame = NedFrame(ref)
    ned = np.random.default_rng(seed).uniform(-50_000, 50_000, (10, 3))
    lat, lon, alt = ned_to_geodetic(ned, ref)
    for k in range(len(ned)):
        fast = frame.to_ned(float(lat[k]), float(lon[k]), float(alt[k]))
        slow = geodetic_to_ned(lat[k], lon[k], alt[k], ref)
        np.testing.assert_allclose(fast, slow, rtol=0, atol=1e-6)
        np.testing.assert_allclose(fast, ned[k], rtol=0, atol=1e-4)


def test_ned_axes_and_haversine() -> None:
    ref = Reference(49.44, 1.09, 50.0)
    lat, lon, alt = ned_to_geodetic(np.array([[100.0, 0, 0], [0, 100.0, 0], [0, 0, -10.0]]), ref)
    assert lat[0] > ref.lat_deg and math.isclose(lon[0], ref.lon_deg, abs_tol=1e-12)
    assert lon[1] > ref.lon_deg
    assert math.isclose(alt[2], 60.0, abs_tol=1e-6)
    d = haversine_m(ref.lat_deg, ref.lon_deg, lat[:2], lon[:2])
    np.testing.assert_allclose(d, 100.0, rtol=5e-3)
    moved = ref.offset(15.0, 5.0)
    np.testing.assert_allclose(
        geodetic_to_ned(moved.lat_deg, moved.lon_deg, moved.alt_m, ref), [15, 5, 0], atol=1e-6
    )


def test_reference_validation() -> None:
    with pytest.raises(MissionError, match="latitude"):
        Reference(91.0, 0.0, 0.0)
    with pytest.raises(MissionError, match="finite"):
        Reference(0.0, float("nan"), 0.0)


@given(
    seed=st.integers(0, 2**31),
    k=st.integers(1, 30),
    method=st.sampled_from(["exact", "paper"]),
    scale=st.floats(1e-3, 1e4),
    rot=st.floats(-10, 10),
    angle=st.floats(-10, 10),
)
def test_mission_round_trips_exactly(
    seed: int, k: int, method: str, scale: float, rot: float, angle: float
) -> None:
    rng = np.random.default_rng(seed)
    idx = np.sort(rng.choice(500, k, replace=False))
    h = Harmonics(idx, rng.uniform(0, 3, k), rng.uniform(-math.pi, math.pi, k), 1000)
    pose = Pose(scale, rot, tuple(rng.uniform(0.1, 1, 3)), angle)
    m = Mission(
        Reference(float(rng.uniform(-80, 80)), float(rng.uniform(-179, 179)), 12.5),
        Shape(h, pose, method),
        {"kind": "builtin", "name": "star", "params": {"n": 2 / 3}, "flags": [1, 2.5]},
    )
    back = loads_mission(dumps_mission(m))
    assert back == m
    assert dumps_mission(back) == dumps_mission(m)


def test_save_and_load(tmp_path: Path) -> None:
    m = Mission(Reference(49.4, 1.1, 60.0), builtin("pear", pose=Pose(scale=20.0)), {})
    path = tmp_path / "m.toml"
    save_mission(m, path)
    assert load_mission(path) == m
    assert list(tmp_path.iterdir()) == [path]  # atomic: no temporary left behind


GOOD = dumps_mission(Mission(Reference(1.0, 2.0, 3.0), builtin("pear", harmonics=4), {}))


@pytest.mark.parametrize(
    ("old", "new", "field"),
    [
        ("version = 2", "version = 3", "version"),
        ("version = 2", 'version = "2"', "version"),
        ('format = "encircle-mission"', 'format = "other"', "format"),
        ("lat_deg = 1.0", "lat_deg = 100.0", "reference.lat_deg"),
        ("lat_deg = 1.0", 'lat_deg = "north"', "reference.lat_deg"),
        ("lon_deg = 2.0\n", "", "reference.lon_deg"),
        ('method = "exact"', 'method = "fast"', "shape.method"),
        ("scale = 1.0", "scale = -1.0", "pose.scale"),
        ("tilt_axis = [", "tilt_axis = [0.0, 0.0, 0.0]\nold_axis = [", "pose.old_axis"),
        ("sample_count = 1000", "sample_count = 1000\ncolor = 1", "harmonics.color"),
        ("index = [", "index = [\n    0.5,", "harmonics.index[0]"),
        ("sample_count = 1000", "sample_count = 2", "harmonics"),
    ],
)
def test_bad_mission_names_file_and_field(tmp_path: Path, old: str, new: str, field: str) -> None:
    assert old in GOOD
    path = tmp_path / "bad.toml"
    path.write_text(GOOD.replace(old, new, 1))
    with pytest.raises(MissionError) as info:
        load_mission(path)
    msg = str(info.value)
    assert str(path) in msg
    assert field in msg


def test_zero_tilt_axis_and_garbage(tmp_path: Path) -> None:
    bad = GOOD.replace("tilt_axis = [\n    1.0,\n    0.0,\n    0.0,\n]", "tilt_axis = [0, 0, 0]")
    assert bad != GOOD
    p = tmp_path / "axis.toml"
    p.write_text(bad)
    with pytest.raises(MissionError, match=r"pose\.tilt_axis.*non-zero"):
        load_mission(p)
    g = tmp_path / "garbage.toml"
    g.write_text("this is = = not toml")
    with pytest.raises(MissionError, match="not valid TOML"):
        load_mission(g)
    with pytest.raises(MissionError, match="cannot read"):
        load_mission(tmp_path / "missing.toml")

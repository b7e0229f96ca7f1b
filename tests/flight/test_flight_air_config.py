"""The [wind], [gps] and [battery] reader shared by scenarios and the simulated copter."""

from __future__ import annotations

import math
import tomllib
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from encircle.errors import ScenarioError
from encircle.sim.scenario import load_scenario
from encircle.vehicle.air import (
    AirConfig,
    load_air,
    parse_air,
    parse_battery,
    parse_gps,
    parse_wind,
)
from encircle.vehicle.model import BatteryConfig, GpsConfig, WindConfig

EXAMPLES = Path(__file__).resolve().parents[2] / "examples" / "scenarios"


@pytest.mark.parametrize("path", sorted(EXAMPLES.glob("*.toml")), ids=lambda p: p.name)
def test_scenario_files_read_the_same_wind_and_gps(path: Path) -> None:
    scenario = load_scenario(path)
    air = load_air(path)
    assert air.wind == scenario.wind and air.gps == scenario.gps
    assert air.battery == BatteryConfig()


def test_defaults_and_params() -> None:
    air = parse_air({})
    assert air == AirConfig()
    prm = AirConfig(WindConfig((1.0, 2.0, 0.0)), GpsConfig(noise_horizontal_m=0.5)).params()
    assert prm.wind.mean_ned == (1.0, 2.0, 0.0) and prm.gps.noise_horizontal_m == 0.5


def test_every_key() -> None:
    doc = tomllib.loads(
        """
[wind]
mean_ms = [6.0, 2.0]
gust_std_ms = 2.0
gust_tau_s = 3.0
vertical_fraction = 0.5
[gps]
rate_hz = 5.0
noise_m = 0.5
noise_vertical_m = 0.8
bias_m = 0.3
bias_tau_s = 30.0
velocity_noise_ms = 0.1
dropout_rate_hz = 0.01
dropout_duration_s = 4.0
[battery]
capacity_wh = 50.0
hover_power_w = 150.0
speed_power_w_per_ms2 = 1.0
avionics_power_w = 8.0
cells = 6
cell_full_v = 4.35
cell_empty_v = 3.3
[shape]
anything = "is not looked at"
"""
    )
    air = parse_air(doc)
    assert air.wind == WindConfig((6.0, 2.0, 0.0), 2.0, 3.0, 0.5)
    assert air.gps == GpsConfig(5.0, 0.5, 0.8, 0.3, 30.0, 0.1, 0.01, 4.0)
    assert air.battery == BatteryConfig(50.0, 150.0, 1.0, 8.0, 6, 4.35, 3.3)


def test_dryden_keys() -> None:
    w = parse_wind({"mean_ms": [6.0, 8.0], "turbulence_intensity": 0.2, "scale_length_m": 50.0})
    assert w == WindConfig.dryden((6.0, 8.0, 0.0), 0.2, 50.0)
    assert w.gust_std_ms == pytest.approx(2.0) and w.gust_tau_s == pytest.approx(5.0)


@pytest.mark.parametrize(
    ("table", "key", "fragment"),
    [
        ({"mean_ms": [1.0]}, "mean_ms", "list of 2"),
        ({"mean_ms": [1.0, math.nan]}, "mean_ms", "list of 2"),
        ({"gust_std_ms": -1.0}, "gust_std_ms", ">= 0"),
        ({"gust_tau_s": 0.0}, "gust_tau_s", "> 0"),
        ({"gust_std_ms": 1.0, "turbulence_intensity": 0.1}, "turbulence_intensity", "not both"),
        ({"scale_length_m": 10.0}, "scale_length_m", "mean wind"),
        ({"gusts": 1.0}, "gusts", "unknown key"),
        ({"gust_std_ms": True}, "gust_std_ms", "number"),
    ],
)
def test_bad_wind(table: dict[str, object], key: str, fragment: str) -> None:
    with pytest.raises(ScenarioError, match=rf"^f\.toml: \[wind\] {key}: .*{fragment}"):
        parse_wind(table, "f.toml")


def test_bad_gps_and_battery_name_the_table_and_key() -> None:
    with pytest.raises(ScenarioError, match=r"\[gps\] dropout_duration_s: must be > 0"):
        parse_gps({"dropout_duration_s": 0.0}, "f.toml")
    with pytest.raises(ScenarioError, match=r"\[gps\] noise_m: must be >= 0"):
        parse_gps({"noise_m": -0.1}, "f.toml")
    with pytest.raises(ScenarioError, match=r"\[battery\] cells: must be an integer"):
        parse_battery({"cells": 2.5}, "f.toml")
    with pytest.raises(ScenarioError, match=r"\[battery\] cell_empty_v: must be below"):
        parse_battery({"cell_empty_v": 4.3}, "f.toml")
    with pytest.raises(ScenarioError, match=r"\[battery\] reserve_pct: unknown key"):
        parse_battery({"reserve_pct": 25.0}, "f.toml")
    # keys the caller handles itself are left alone
    assert parse_air({"battery": {"reserve_pct": 25.0}}, ignore={"battery": ["reserve_pct"]})
    with pytest.raises(ScenarioError, match=r"\[gps\] must be a table"):
        parse_air({"gps": 3})


def test_load_air_errors(tmp_path: Path) -> None:
    with pytest.raises(ScenarioError, match="cannot read"):
        load_air(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[wind\n")
    with pytest.raises(ScenarioError, match="not valid TOML"):
        load_air(bad)


@settings(max_examples=50, deadline=None)
@given(
    north=st.floats(-30.0, 30.0),
    east=st.floats(-30.0, 30.0),
    gust=st.floats(0.0, 20.0),
    tau=st.floats(0.01, 1000.0),
    noise=st.floats(0.0, 50.0),
    bias=st.floats(0.0, 50.0),
    rate=st.floats(0.0, 10.0),
    capacity=st.floats(0.1, 1e5),
)
def test_round_trip_of_valid_values(
    north: float,
    east: float,
    gust: float,
    tau: float,
    noise: float,
    bias: float,
    rate: float,
    capacity: float,
) -> None:
    air = parse_air(
        {
            "wind": {"mean_ms": [north, east], "gust_std_ms": gust, "gust_tau_s": tau},
            "gps": {"noise_m": noise, "bias_m": bias, "dropout_rate_hz": rate},
            "battery": {"capacity_wh": capacity},
        }
    )
    assert air.wind == WindConfig((north, east, 0.0), gust, tau)
    assert air.gps == GpsConfig(noise_horizontal_m=noise, bias_std_m=bias, dropout_rate_hz=rate)
    assert air.battery == BatteryConfig(capacity_wh=capacity)

"""The closed-loop quadrotor model and the single-drone Vehicle."""

from __future__ import annotations

import math

import numpy as np
import pytest

from encircle.control import GRAVITY, AttitudeCommand, ControllerConfig, PIDState
from encircle.vehicle.base import AttitudeSetpoint, Vehicle, VelocitySetpoint
from encircle.vehicle.model import (
    GpsConfig,
    QuadrotorModel,
    QuadrotorParams,
    QuadState,
    SimulatedQuadrotor,
    WindConfig,
    closed_loop_velocity_step,
)


def hover_cmd(n: int) -> AttitudeCommand:
    z = np.zeros(n)
    return AttitudeCommand(z, z, z, np.full(n, GRAVITY))


def test_hover_is_an_equilibrium_and_step_is_pure() -> None:
    m = QuadrotorModel()
    s = QuadState.at_rest(np.array([[0.0, 0, -10], [5, 5, -20]]), hovering=True)
    copy = s.position_ned.copy()
    for _ in range(200):
        s2 = m.step(s, hover_cmd(2), 0.02)
        assert s2 is not s
        s = s2
    np.testing.assert_allclose(s.position_ned, copy, atol=1e-9)


def test_pitch_accelerates_forward_and_drag_limits_speed() -> None:
    m = QuadrotorModel()
    s = QuadState.at_rest(np.zeros((1, 3)), hovering=True)
    cmd = AttitudeCommand(
        np.zeros(1), np.array([-math.radians(10)]), np.zeros(1), np.full(1, GRAVITY)
    )
    for _ in range(3000):
        s = m.step(s, cmd, 0.02)
    v = s.velocity_ned[0]
    assert v[0] > 3.0 and abs(v[1]) < 1e-6 and abs(v[2]) < 0.05
    # terminal speed where drag balances g·tan(10°)
    k1, k2 = m.params.drag_linear_s, m.params.drag_quadratic_m
    a = GRAVITY * math.tan(math.radians(10))
    terminal = (-k1 + math.sqrt(k1 * k1 + 4 * k2 * a)) / (2 * k2)
    assert v[0] == pytest.approx(terminal, rel=0.02)


def test_attitude_is_first_order_and_tilt_limited() -> None:
    prm = QuadrotorParams()
    m = QuadrotorModel(prm)
    s = QuadState.at_rest(np.zeros((1, 3)), hovering=True)
    cmd = AttitudeCommand(np.array([1.0]), np.zeros(1), np.zeros(1), np.full(1, GRAVITY))
    dt = 0.01
    steps = round(prm.tau_attitude_s / dt)
    for _ in range(steps):
        s = m.step(s, cmd, dt)
    assert s.attitude_rad[0, 0] == pytest.approx(prm.max_tilt_rad * (1 - math.exp(-1)), rel=0.02)


def test_ground_stops_a_disarmed_drone() -> None:
    m = QuadrotorModel(QuadrotorParams(ground_z_ned=0.0))
    s = QuadState.at_rest(np.array([[0.0, 0, -5]]))
    for _ in range(500):
        s = m.step(s, hover_cmd(1), 0.02)  # disarmed: no thrust, falls
    assert s.position_ned[0, 2] == 0.0 and np.all(s.velocity_ned[0] == 0.0)


def test_wind_gusts_are_seeded_and_have_the_configured_spread() -> None:
    prm = QuadrotorParams(wind=WindConfig(gust_std_ms=1.0, gust_tau_s=1.0))
    m = QuadrotorModel(prm)
    s = QuadState.at_rest(np.zeros((400, 3)), hovering=True)
    a = np.random.default_rng(1)
    for _ in range(300):
        s = m.step(s, hover_cmd(400), 0.02, a)
    assert np.std(s.gust_ned[:, 0]) == pytest.approx(1.0, rel=0.15)
    s2 = QuadState.at_rest(np.zeros((400, 3)), hovering=True)
    b = np.random.default_rng(1)
    for _ in range(300):
        s2 = m.step(s2, hover_cmd(400), 0.02, b)
    np.testing.assert_array_equal(s.gust_ned, s2.gust_ned)


def test_gps_rate_and_noise() -> None:
    m = QuadrotorModel(QuadrotorParams(gps=GpsConfig(rate_hz=5.0, noise_horizontal_m=0.5)))
    s = QuadState.at_rest(np.zeros((200, 3)), hovering=True)
    rng = np.random.default_rng(0)
    g = m.gps_start(s, rng)
    fixes = np.zeros(200)
    for _ in range(100):  # 2 s
        g, fresh = m.gps_step(g, s, 0.02, rng)
        fixes += fresh
    np.testing.assert_array_equal(fixes, 10)
    assert np.std(g.fix_ned[:, 0]) == pytest.approx(0.5, rel=0.2)
    assert np.std(g.position_ned[:, 0]) < 0.5 * np.std(g.fix_ned[:, 0])  # the estimate


def test_closed_loop_velocity_tracking() -> None:
    m = QuadrotorModel()
    s = QuadState.at_rest(np.zeros((3, 3)), hovering=True)
    loop = PIDState.zeros(3)
    vsp = np.array([[3.0, 0, 0], [0, -2.0, 0.5], [1.0, 1.0, -1.0]])
    yaw = np.array([0.0, 1.0, -2.0])
    for _ in range(500):
        s, loop, _ = closed_loop_velocity_step(
            m, s, loop, vsp, yaw, 0.02, config=ControllerConfig()
        )
    np.testing.assert_allclose(s.velocity_ned, vsp, atol=0.05)
    np.testing.assert_allclose(s.attitude_rad[:, 2], yaw, atol=1e-3)


def test_simulated_quadrotor_is_a_vehicle() -> None:
    v = SimulatedQuadrotor((0.0, 0.0, 10.0), seed=3)
    assert isinstance(v, Vehicle)
    assert not v.state().in_air
    v.takeoff(5.0)
    v.advance(8.0)
    st = v.state()
    assert st.armed and st.in_air and st.position_ned[2] == pytest.approx(5.0, abs=0.5)
    v.send(VelocitySetpoint(np.array([2.0, 0.0, 0.0]), 0.0))
    v.advance(5.0)
    assert v.state().velocity_ned[0] == pytest.approx(2.0, abs=0.2)
    v.send(AttitudeSetpoint(0.0, 0.0, 0.0, GRAVITY))
    v.advance(0.5)
    v.land()
    v.advance(15.0)
    st = v.state()
    assert not st.armed and not st.in_air
    # 28.5 s on, about 17.5 of them flying at ~190 W: about 0.95 Wh of the 74 Wh pack
    used = float(v.battery.capacity_wh[0] - v.battery.energy_wh[0])
    assert 0.85 < used < 1.05 and v.battery.remaining_pct[0] == 98
    assert v.gps.has_fix[0] and v.gps.fix_age_s[0] < 0.1 + 1e-9

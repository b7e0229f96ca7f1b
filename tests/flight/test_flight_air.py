"""Real air in the vehicle model: Dryden gusts, holding in strong wind, GPS dropouts, battery."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st
from scipy import integrate, signal

from encircle.control import GRAVITY, AttitudeCommand, ControllerConfig, PIDState
from encircle.control.cascade import PositionLoopState, position_step, velocity_step
from encircle.vehicle.model import (
    BaroConfig,
    BatteryConfig,
    BatteryState,
    GpsConfig,
    GpsState,
    HeightSource,
    QuadrotorModel,
    QuadrotorParams,
    QuadState,
    WindConfig,
)

#: the GPS-only model (the estimate's height from the fix): the tests of the fix's filter
GPS_HEIGHT = BaroConfig(height=HeightSource.GPS)


def hover_cmd(n: int) -> AttitudeCommand:
    z = np.zeros(n)
    return AttitudeCommand(z, z, z, np.full(n, GRAVITY))


# -- Dryden -------------------------------------------------------------------------------


def test_dryden_constructor_time_constant_is_scale_length_over_airspeed() -> None:
    w = WindConfig.dryden((6.0, 8.0, 0.0), 0.2, 50.0)
    assert w.gust_std_ms == pytest.approx(2.0)  # 0.2 × |U| = 0.2 × 10 m/s
    assert w.gust_tau_s == pytest.approx(5.0)  # L / V = 50 m / 10 m/s
    fast = WindConfig.dryden((6.0, 8.0, 0.0), 0.2, 50.0, airspeed_ms=25.0)
    assert fast.gust_tau_s == pytest.approx(2.0)
    with pytest.raises(ValueError, match="airspeed"):
        WindConfig.dryden((0.0, 0.0, 0.0), 0.2, 50.0)
    with pytest.raises(ValueError, match="scale length"):
        WindConfig.dryden((5.0, 0.0, 0.0), 0.2, 0.0)
    with pytest.raises(ValueError, match="intensity"):
        WindConfig.dryden((5.0, 0.0, 0.0), -0.1, 10.0)


@settings(max_examples=40, deadline=None)
@example(sigma=0.01171875, length=500.0, speed=11.1875)  # once 1.4e-5 off in one piece
@given(
    sigma=st.floats(0.01, 10.0),
    length=st.floats(1.0, 1000.0),
    speed=st.floats(0.5, 30.0),
)
def test_dryden_psd_integrates_to_the_variance_and_is_the_autocorrelation_transform(
    sigma: float, length: float, speed: float
) -> None:
    w = WindConfig.dryden((speed, 0.0, 0.0), sigma / speed, length)
    # split at 10/τ: quad's map of [0, ∞) alone misses a narrow peak (1.4e-5 off for
    # L/V = 45 s); in two parts it is within 2e-9 over 3000 random (σ, L, V)
    psd = lambda x: float(w.gust_psd(x))  # noqa: E731
    knee = 10.0 / w.gust_tau_s
    total = integrate.quad(psd, 0.0, knee, limit=200)[0]
    total += integrate.quad(psd, knee, math.inf, limit=200)[0]
    assert total == pytest.approx(sigma**2, rel=1e-6)
    # Dryden's first-order form, written with L and V
    om = 0.37 / w.gust_tau_s
    dryden = sigma**2 * (2.0 * length / (math.pi * speed)) / (1.0 + (length * om / speed) ** 2)
    assert float(w.gust_psd(om)) == pytest.approx(dryden, rel=1e-9)
    # one-sided PSD = (1/π) ∫ R(t) cos(ω t) dt over the real line
    tau = w.gust_tau_s
    r, _ = integrate.quad(
        lambda t: float(w.gust_autocorrelation(t)), 0.0, 40.0 * tau, weight="cos", wvar=om
    )
    assert 2.0 * r / math.pi == pytest.approx(float(w.gust_psd(om)), rel=1e-6)


def test_simulated_gusts_have_the_dryden_variance_autocorrelation_and_spectrum() -> None:
    wind = WindConfig.dryden((8.0, 0.0, 0.0), 0.25, 16.0)  # σ = 2 m/s, τ = 2 s
    model = QuadrotorModel(QuadrotorParams(wind=wind))
    n, dt, steps = 64, 0.05, 4000  # 200 s per drone
    s = QuadState.at_rest(np.zeros((n, 3)), hovering=True)
    rng = np.random.default_rng(7)
    # start the gusts at their stationary spread, then record the north component
    s = replace(s, gust_ned=rng.standard_normal((n, 3)) * wind.gust_std_ms)
    trace = np.empty((steps, n))
    cmd = hover_cmd(n)
    for k in range(steps):
        s = model.step(s, cmd, dt, rng)
        trace[k] = s.gust_ned[:, 0]
    assert np.var(trace) == pytest.approx(wind.gust_std_ms**2, rel=0.08)
    assert np.var(s.gust_ned[:, 2]) < 0.5 * wind.gust_std_ms**2  # vertical_fraction 0.3
    centred = trace - trace.mean(axis=0)
    for lag_s in (0.5, 1.0, 2.0, 4.0):
        k = round(lag_s / dt)
        acf = float(np.mean(centred[k:] * centred[:-k]))
        assert acf == pytest.approx(float(wind.gust_autocorrelation(lag_s)), abs=0.12)
    f_hz, pxx = signal.welch(trace, fs=1.0 / dt, nperseg=512, axis=0)
    measured = pxx.mean(axis=1) / (2.0 * math.pi)  # per Hz -> per rad/s
    band = (f_hz > 0.02) & (f_hz < 1.0)  # well below the Nyquist rate of the 20 Hz steps
    expected = wind.gust_psd(2.0 * math.pi * f_hz[band])
    np.testing.assert_allclose(measured[band], expected, rtol=0.3)


# -- holding in strong wind -----------------------------------------------------------------


def _hold_errors(speed_ms: float, config: ControllerConfig, seed: int) -> np.ndarray:
    """Horizontal errors (steps, N) m of 24 drones holding on a circle, after 20 s."""
    n, dt = 24, 0.02
    rng = np.random.default_rng(seed)
    ang = np.linspace(0.0, 2.0 * math.pi, n, endpoint=False)
    target = np.c_[20.0 * np.cos(ang), 20.0 * np.sin(ang), np.full(n, -10.0)]
    mean = (speed_ms * math.cos(0.7), speed_ms * math.sin(0.7), 0.0)
    wind = WindConfig.dryden(mean, 2.0 / speed_ms, 100.0)
    model = QuadrotorModel(QuadrotorParams(wind=wind))
    s = QuadState.at_rest(target, np.arctan2(-target[:, 1], -target[:, 0]), hovering=True)
    pos_loop = PositionLoopState.start(s.position_ned)
    vel_loop = PIDState.zeros(n)
    errors = []
    for k in range(round(50.0 / dt)):
        vcmd, pos_loop = position_step(pos_loop, s.position_ned, target, dt, config)
        att, vel_loop = velocity_step(
            vel_loop,
            vcmd.velocity_ned,
            s.velocity_ned,
            s.attitude_rad[:, 2],
            vcmd.yaw_rad,
            dt,
            config,
        )
        s = model.step(s, att, dt, rng)
        if k * dt >= 20.0:
            errors.append(np.hypot(*(s.position_ned[:, :2] - target[:, :2]).T))
    return np.array(errors)


def test_default_controller_holds_in_6_ms_wind_with_2_ms_gusts() -> None:
    e = _hold_errors(6.0, ControllerConfig(), seed=1)
    assert np.sqrt(np.mean(e**2)) < 0.6 and e.max() < 2.5


def test_raised_attitude_and_integral_limits_hold_in_10_ms_wind_with_2_ms_gusts() -> None:
    """The variant the benchmark recommends (bench_wind_hold.py): Θ̄ = Φ̄ = 35°, I_lim 4."""
    base = ControllerConfig()
    vel = replace(
        base.velocity,
        max_pitch_rad=math.radians(35.0),
        max_roll_rad=math.radians(35.0),
        weights_xy=replace(base.velocity.weights_xy, integral_limit=4.0),
    )
    e = _hold_errors(10.0, replace(base, velocity=vel), seed=2)
    assert np.sqrt(np.mean(e**2)) < 0.4 and e.max() < 1.5


# -- GPS ----------------------------------------------------------------------------------


def test_gps_state_defaults_fix_age_and_outage_and_keeps_select_concat() -> None:
    z3, z = np.zeros((3, 3)), np.zeros(3)
    g = GpsState(z3, z3, z3, z)
    np.testing.assert_array_equal(g.fix_age_s, 0.0)
    assert g.has_fix.all() and g.fix_age_s.shape == (3,)
    h = g.concat(GpsState(z3[:2], z3[:2], z3[:2], z[:2], np.ones(2), np.array([0.0, 2.0])))
    assert h.fix_age_s.shape == (5,) and h.has_fix.tolist() == [True, True, True, True, False]
    sub = h.select(np.array([4, 0]))
    assert sub.outage_s.tolist() == [2.0, 0.0] and sub.fix_age_s.tolist() == [1.0, 0.0]


def test_gps_dropouts_are_seeded_hold_the_fix_and_age_it() -> None:
    cfg = GpsConfig(
        rate_hz=10.0, noise_horizontal_m=0.5, dropout_rate_hz=0.05, dropout_duration_s=3.0
    )
    model = QuadrotorModel(QuadrotorParams(gps=cfg))
    n, dt = 200, 0.02
    s = QuadState.at_rest(np.zeros((n, 3)), hovering=True)

    def run(seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        rng = np.random.default_rng(seed)
        g = model.gps_start(s, rng)
        no_fix = np.zeros(n)
        max_age = np.zeros(n)
        held_ok = True
        for _ in range(round(60.0 / dt)):
            before = g.fix_ned
            g, fresh = model.gps_step(g, s, dt, rng)
            out = ~g.has_fix
            assert not np.any(fresh & out)  # no fix during a dropout
            held_ok &= bool(np.array_equal(g.fix_ned[out], before[out]))
            # the fix is at least as old as the part of the dropout gone by
            elapsed = cfg.dropout_duration_s - g.outage_s[out]
            assert np.all(g.fix_age_s[out] >= elapsed - 1e-9)
            no_fix += out * dt
            max_age = np.maximum(max_age, g.fix_age_s)
        assert held_ok
        return no_fix, max_age, g.position_ned

    no_fix, max_age, last = run(5)
    # time without a fix: rate·d / (1 + rate·d) of the time in the long run
    frac = cfg.dropout_rate_hz * cfg.dropout_duration_s
    assert no_fix.mean() / 60.0 == pytest.approx(frac / (1.0 + frac), rel=0.2)
    # a whole dropout without a fix: the age reaches the duration
    assert max_age.max() >= cfg.dropout_duration_s - 1e-9
    assert np.all(max_age[no_fix == 0.0] < 0.1 + 1e-9)  # without a dropout: < 1 period
    no_fix2, _, last2 = run(5)
    np.testing.assert_array_equal(no_fix, no_fix2)
    np.testing.assert_array_equal(last, last2)


def test_gps_without_dropouts_never_loses_the_fix_and_bias_is_there_from_the_start() -> None:
    cfg = GpsConfig(bias_std_m=0.3, noise_horizontal_m=0.0, baro=GPS_HEIGHT)
    model = QuadrotorModel(QuadrotorParams(gps=cfg))
    s = QuadState.at_rest(np.zeros((2000, 3)), hovering=True)
    rng = np.random.default_rng(3)
    g = model.gps_start(s, rng)
    assert np.std(g.bias_ned[:, 0]) == pytest.approx(0.3, rel=0.1)
    np.testing.assert_allclose(g.position_ned, g.bias_ned)
    for _ in range(50):
        g, _ = model.gps_step(g, s, 0.02, rng)
        assert g.has_fix.all() and np.all(g.fix_age_s < 0.1 + 1e-9)
    assert np.std(g.position_ned[:, 1]) == pytest.approx(0.3, rel=0.1)
    # σ = 0 (horizontal): the gain is 1, the estimate is the fix (moved on by v̂ dt,
    # v̂ of 0.05 m/s noise, for less than a fix period)
    np.testing.assert_allclose(g.position_ned[:, :2], g.fix_ned[:, :2], atol=0.03)
    assert QuadrotorModel().params.gps.steady_gain(0.0) == 1.0


# -- the position estimate ------------------------------------------------------------------


def _fly_gps(
    cfg: GpsConfig, n: int, seconds: float, velocity: tuple[float, float, float], seed: int
) -> tuple[list[np.ndarray], list[np.ndarray], GpsState]:
    """N drones at a constant velocity: the estimate's and the fix's errors per step."""
    model = QuadrotorModel(QuadrotorParams(gps=cfg))
    s = QuadState.at_rest(np.zeros((n, 3)), hovering=True)
    s = QuadState(
        s.position_ned, np.tile(velocity, (n, 1)), s.attitude_rad, s.thrust_ms2, s.gust_ned, s.armed
    )
    rng = np.random.default_rng(seed)
    g = model.gps_start(s, rng)
    est, fix = [], []
    dt = 0.02
    for _ in range(round(seconds / dt)):
        s = QuadState(
            s.position_ned + s.velocity_ned * dt,
            s.velocity_ned,
            s.attitude_rad,
            s.thrust_ms2,
            s.gust_ned,
            s.armed,
        )
        g, _ = model.gps_step(g, s, dt, rng)
        est.append(g.position_ned - s.position_ned - g.bias_ned)
        fix.append(g.fix_ned - s.position_ned - g.bias_ned)
    return est, fix, g


@pytest.mark.parametrize("sigma", [0.15, 0.5])
def test_estimate_cuts_the_white_noise_to_the_steady_kalman_figure(sigma: float) -> None:
    cfg = GpsConfig(noise_horizontal_m=sigma, noise_vertical_m=sigma, baro=GPS_HEIGHT)
    est, fix, g = _fly_gps(cfg, 400, 20.0, (3.0, -2.0, 0.5), seed=7)
    k = cfg.steady_gain(sigma)
    assert 0.0 < k < 1.0
    settled = np.concatenate(est[len(est) // 2 :])
    # unbiased while moving (no lag: v̂ carries the estimate between fixes)
    assert np.all(np.abs(settled.mean(axis=0)) < 0.1 * sigma)
    # the white part of the fix noise is cut to σ sqrt(K / (2 - K)) per axis
    expected = sigma * math.sqrt(k / (2.0 - k))
    assert np.std(settled[:, 0]) == pytest.approx(expected, rel=0.2)
    assert np.std(settled[:, 2]) == pytest.approx(expected, rel=0.2)
    assert np.std(settled[:, 1]) < 0.5 * np.std(np.concatenate(fix[len(fix) // 2 :])[:, 1])
    # the filter's variance settled at its steady posterior (1 - K) P⁻ between fixes
    q = cfg.process_noise_m2_s / cfg.rate_hz
    posterior = (1.0 - k) * 0.5 * (q + math.sqrt(q * q + 4.0 * q * sigma * sigma))
    assert np.all(g.variance_m2 >= posterior - 1e-12)
    assert np.all(g.variance_m2 <= posterior + cfg.process_noise_m2_s / cfg.rate_hz + 1e-12)


def test_estimate_dead_reckons_through_a_dropout_and_bare_receiver_holds_the_fix() -> None:
    cfg = GpsConfig(noise_horizontal_m=0.5, dropout_rate_hz=0.1, dropout_duration_s=3.0)
    est, fix, _ = _fly_gps(cfg, 200, 30.0, (4.0, 0.0, 0.0), seed=3)
    e, fx = np.stack(est), np.stack(fix)
    # a held fix of a drone at 4 m/s is metres off by the end of a 3 s dropout; the
    # estimate integrates the velocity estimate and stays within decimetres
    assert np.max(np.abs(fx[:, :, 0])) > 8.0
    assert np.max(np.abs(e[len(e) // 3 :, :, 0])) < 0.8
    bare = replace(cfg, fuse=False, baro=GPS_HEIGHT)
    est_b, fix_b, _ = _fly_gps(bare, 20, 5.0, (4.0, 0.0, 0.0), seed=3)
    for a, b in zip(est_b, fix_b, strict=True):
        np.testing.assert_array_equal(a, b)


# -- battery ------------------------------------------------------------------------------


def test_battery_hover_drain_voltage_percent_and_remaining_time() -> None:
    cfg = BatteryConfig()
    model = QuadrotorModel()
    s = QuadState.at_rest(np.zeros((2, 3)), hovering=True)
    s = replace(s, armed=np.array([True, False]))  # the second one is on the ground, idle
    b = model.battery_start(2)
    assert b.remaining_pct.tolist() == [100, 100]
    np.testing.assert_allclose(cfg.voltage_v(b.soc), 16.8)
    for _ in range(round(60.0 / 0.02)):
        b = model.battery_step(b, s, 0.02)
    used = b.capacity_wh - b.energy_wh
    hover = cfg.hover_power_w + cfg.avionics_power_w
    assert used[0] == pytest.approx(hover / 60.0, rel=1e-9)  # one minute of hover
    assert used[1] == pytest.approx(cfg.avionics_power_w / 60.0, rel=1e-9)
    assert b.power_w[0] == pytest.approx(hover, rel=1e-6)
    full_s = cfg.capacity_wh * 3600.0 / hover  # about 24 minutes
    assert b.remaining_s[0] == pytest.approx(full_s - 60.0, rel=1e-6)
    assert b.remaining_pct[0] == math.floor(100.0 * (1.0 - 60.0 / full_s))


def test_battery_drains_faster_in_wind_and_with_thrust() -> None:
    still = QuadrotorModel()
    windy = QuadrotorModel(QuadrotorParams(wind=WindConfig((8.0, 0.0, 0.0))))
    s = QuadState.at_rest(np.zeros((1, 3)), hovering=True)
    p0 = float(still.battery_power_w(s)[0])
    p_wind = float(windy.battery_power_w(s)[0])  # holding against 8 m/s: |v - w| = 8
    assert p_wind - p0 == pytest.approx(BatteryConfig().speed_power_w_per_ms2 * 64.0)
    climb = replace(s, thrust_ms2=np.array([1.2 * GRAVITY]))
    cfg = BatteryConfig()
    expected = cfg.avionics_power_w + cfg.hover_power_w * 1.2**1.5
    assert float(still.battery_power_w(climb)[0]) == pytest.approx(expected)


@settings(max_examples=30, deadline=None)
@given(
    capacity=st.lists(st.floats(1.0, 200.0), min_size=1, max_size=6),
    soc=st.floats(0.0, 1.0),
    speed=st.floats(0.0, 20.0),
    seconds=st.floats(0.0, 20000.0),
)
def test_battery_energy_never_rises_nor_goes_below_zero(
    capacity: list[float], soc: float, speed: float, seconds: float
) -> None:
    model = QuadrotorModel()
    n = len(capacity)
    s = QuadState.at_rest(np.zeros((n, 3)), hovering=True)
    s = replace(s, velocity_ned=np.tile([speed, 0.0, 0.0], (n, 1)))
    b = model.battery_start(n, np.array(capacity), soc)
    for dt in (seconds / 3.0,) * 3:
        b2 = model.battery_step(b, s, dt)
        assert np.all(b2.energy_wh <= b.energy_wh) and np.all(b2.energy_wh >= 0.0)
        assert np.all((b2.remaining_pct >= 0) & (b2.remaining_pct <= 100))
        b = b2
    assert np.all(b.depleted == (b.energy_wh == 0.0))
    both = b.concat(b.select(np.arange(n)[::-1]))
    np.testing.assert_array_equal(both.capacity_wh[n:], np.array(capacity)[::-1])


def test_battery_config_and_start_validate() -> None:
    with pytest.raises(ValueError, match="capacity_wh"):
        BatteryConfig(capacity_wh=0.0)
    with pytest.raises(ValueError, match="cell_full_v"):
        BatteryConfig(cell_full_v=3.0)
    with pytest.raises(ValueError, match="cells"):
        BatteryConfig(cells=0)
    with pytest.raises(ValueError, match="state of charge"):
        QuadrotorModel().battery_start(2, soc=1.5)
    b = QuadrotorModel().battery_start(3, capacity_wh=np.array([10.0, 20.0, 30.0]), soc=0.5)
    assert isinstance(b, BatteryState) and b.energy_wh.tolist() == [5.0, 10.0, 15.0]
    assert np.all(np.isinf(b.remaining_s))  # no power drawn yet


def test_takeoff_drift_from_the_gps_error() -> None:
    from encircle.sim.scenario import TAKEOFF_DRIFT_SIGMAS, takeoff_drift_m
    from encircle.vehicle.model import GpsConfig

    strong = GpsConfig(noise_horizontal_m=0.5, noise_vertical_m=0.5, bias_std_m=0.3)
    k = strong.steady_gain(0.5)
    sigma_e = math.sqrt(0.3**2 + 0.25 * k / (2.0 - k))
    assert takeoff_drift_m(strong) == pytest.approx(TAKEOFF_DRIFT_SIGMAS * math.sqrt(2) * sigma_e)
    assert 1.2 < takeoff_drift_m(strong) < 1.4
    bare = replace(strong, fuse=False)  # the held fixes: the white noise unfiltered
    assert takeoff_drift_m(bare) == pytest.approx(3.0 * math.sqrt(2 * (0.25 + 0.09)))
    assert takeoff_drift_m(GpsConfig(noise_horizontal_m=0.0, bias_std_m=0.0)) == 0.0
    # gusts push each drone its own way: added in quadrature
    from encircle.sim.scenario import TAKEOFF_GUST_DRIFT_S
    from encircle.vehicle.model import WindConfig

    gusty = WindConfig(gust_std_ms=2.0)
    both = math.hypot(takeoff_drift_m(strong), 2.0 * TAKEOFF_GUST_DRIFT_S)
    assert takeoff_drift_m(strong, gusty) == pytest.approx(both)
    assert takeoff_drift_m(strong, WindConfig(gust_std_ms=0.0)) == takeoff_drift_m(strong)
    calm_gps = GpsConfig(noise_horizontal_m=0.0, bias_std_m=0.0)
    assert takeoff_drift_m(calm_gps, gusty) == pytest.approx(0.5)


def test_takeoff_spacing_warning() -> None:
    """Take-off points too close for the declared GPS error warn, naming the distance and
    the spacing to use; the default GPS or a wide enough layout does not."""
    from encircle.sim.scenario import parse_scenario, scenario_warnings

    def warned(fleet: dict[str, object], gps: dict[str, float] | None = None) -> list[str]:
        doc: dict[str, object] = {
            "shape": {"kind": "circle", "scale_m": 40.0},
            "fleet": {"drones": 20, **fleet},
            "run": {"duration_s": 10.0, "seed": 57},
        }
        if gps is not None:
            doc["gps"] = gps
        return [w for w in scenario_warnings(parse_scenario(doc, origin="t")) if "take off" in w]

    strong = {"noise_m": 0.5, "bias_m": 0.3}
    (text,) = warned({"takeoff": "random", "spacing_m": 2.75}, strong)
    assert "two drones of the initial fleet take off" in text
    assert "drift 1.3 m" in text and "at least 3.9 m ([fleet] spacing_m)" in text
    (grid,) = warned({"takeoff": "grid", "spacing_m": 2.0}, strong)
    assert "take off 2.00 m apart" in grid and "at least 2.3 m ([fleet] spacing_m)" in grid
    assert warned({"takeoff": "grid", "spacing_m": 2.5}, strong) == []
    assert warned({"takeoff": "random", "spacing_m": 2.75}) == []  # the default GPS
    # the default GPS, a 1.3 m grid: calm air does not warn, 2 m/s gusts do
    tight = {"takeoff": "grid", "spacing_m": 1.3}
    assert warned(tight) == []
    doc_wind = {"noise_m": 0.15}
    gust_text = [
        w
        for w in scenario_warnings(
            parse_scenario(
                {
                    "shape": {"kind": "circle", "scale_m": 40.0},
                    "fleet": {"drones": 20, **tight},
                    "gps": doc_wind,
                    "wind": {"gust_std_ms": 2.0},
                    "run": {"duration_s": 10.0, "seed": 57},
                },
                origin="t",
            )
        )
        if "take off" in w
    ]
    assert len(gust_text) == 1 and "gusts ([wind] gust_std_ms)" in gust_text[0]
    close = {"takeoff": "explicit", "positions_m": [[0.0, 0.0], [0.0, 1.5]], "drones": 2}
    (explicit,) = warned(close, strong)
    assert "([fleet] positions_m)" in explicit

"""The simulated vehicles' compiled loops (encircle.vehicle._kernels) give exactly what the
numpy functions give: a fleet of FLEET_FROM or more steps through the loops, a smaller
one (a single simulated copter) through numpy, and the two must agree to the last bit.

The numpy path is the reference here: each test runs the same inputs with the dispatch
threshold raised out of reach.  ``cos``/``sin`` are the C library's in both (numpy's
float64 ones are on the platforms encircle is tested on); a platform where they are not
would fail these tests, which is what they are for.
"""

from __future__ import annotations

import math
from dataclasses import fields, replace
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import encircle.control.cascade as cascade
import encircle.vehicle.model as model
from encircle.control.cascade import AttitudeCommand, PIDState, velocity_step
from encircle.control.config import ControllerConfig, PIDWeights, VelocityLoopConfig
from encircle.vehicle.model import (
    BaroConfig,
    GpsConfig,
    HeightSource,
    QuadrotorModel,
    QuadrotorParams,
    QuadState,
    WindConfig,
)


def _same(a: Any, b: Any) -> None:
    """Equal arrays (NaN where NaN), field by field for dataclasses."""
    if isinstance(a, tuple):
        assert len(a) == len(b)
        for x, y in zip(a, b, strict=True):
            _same(x, y)
        return
    if hasattr(a, "__dataclass_fields__"):
        for f in fields(a):
            _same(getattr(a, f.name), getattr(b, f.name))
        return
    if isinstance(a, np.ndarray):
        assert a.shape == np.shape(b)
        assert np.array_equal(a, b, equal_nan=a.dtype.kind == "f"), (a, b)
        return
    assert a == b


def _numpy_path(monkeypatch: pytest.MonkeyPatch) -> None:
    """Every fleet through the numpy functions."""
    monkeypatch.setattr(model, "FLEET_FROM", 10**9)
    monkeypatch.setattr(cascade, "FLEET_FROM", 10**9)


def _state(rng: np.random.Generator, n: int, ground: float) -> QuadState:
    pos = rng.normal(0.0, 20.0, (n, 3))
    pos[:, 2] = ground - rng.uniform(-0.05, 3.0, n)  # some at or just below the ground
    vel = rng.normal(0.0, 4.0, (n, 3))
    att = rng.normal(0.0, 0.4, (n, 3))
    att[:, 2] = rng.uniform(-4.0, 4.0, n)  # yaw beyond ±π: the wrap
    thrust = rng.uniform(0.0, 20.0, n)
    gust = rng.normal(0.0, 1.5, (n, 3))
    armed = rng.random(n) < 0.8
    return QuadState(pos, vel, att, thrust, gust, armed)


def _command(rng: np.random.Generator, n: int) -> AttitudeCommand:
    return AttitudeCommand(
        rng.normal(0.0, 0.8, n),  # beyond the tilt limit too
        rng.normal(0.0, 0.8, n),
        rng.uniform(-7.0, 7.0, n),
        rng.normal(9.8, 6.0, n),
    )


@settings(max_examples=40, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    n=st.integers(8, 40),
    gusts=st.booleans(),
    quadratic=st.booleans(),
    ground=st.sampled_from([math.inf, 0.0, -3.0]),
    dt=st.sampled_from([0.01, 0.02, 0.05]),
)
def test_fleet_dynamics_are_the_numpy_dynamics(
    seed: int, n: int, gusts: bool, quadratic: bool, ground: float, dt: float
) -> None:
    """QuadrotorModel.step: the same state, bit for bit, and the same gust draws."""
    wind = WindConfig((3.0, -6.0, 0.2), 2.0 if gusts else 0.0, 2.0)
    params = QuadrotorParams(
        ground_z_ned=ground, wind=wind, drag_quadratic_m=0.01 if quadratic else 0.0
    )
    m = QuadrotorModel(params)
    rng = np.random.default_rng(seed)
    state = _state(rng, n, 0.0 if math.isinf(ground) else ground)
    cmd = _command(rng, n)
    state.velocity_ned[0] = np.nan  # NaN in, NaN out, as numpy's minimum/maximum give it
    r1, r2 = np.random.default_rng(seed + 1), np.random.default_rng(seed + 1)
    fleet = m.step(state, cmd, dt, r1)
    with pytest.MonkeyPatch.context() as mp:
        _numpy_path(mp)
        ref = m.step(state, cmd, dt, r2)
    _same(fleet, ref)
    assert r1.random() == r2.random()


def test_a_few_hundred_steps_of_a_fleet_in_gusts_stay_equal(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """Many steps of the closed loop (velocity loop and dynamics) in gusty wind, landing on
    the ground: no difference grows out of the noise."""
    params = QuadrotorParams(ground_z_ned=0.0, wind=WindConfig((6.0, 2.0, 0.0), 2.0, 2.0))
    m = QuadrotorModel(params)
    cfg = ControllerConfig()
    n = 25
    start = QuadState.at_rest(np.random.default_rng(3).normal(0.0, 10.0, (n, 3)) * [1, 1, 0])

    def fly() -> tuple[QuadState, PIDState]:
        rng = np.random.default_rng(11)
        s, loop = start, PIDState.zeros(n)
        s = replace(s, armed=np.ones(n, dtype=bool))
        for k in range(300):
            sp = np.zeros((n, 3))
            sp[:, 2] = -2.0 if k < 150 else 3.0  # climb, then come down hard
            sp[:, 0] = np.sin(0.05 * k)
            cmd, loop = velocity_step(
                loop, sp, s.velocity_ned, s.attitude_rad[:, 2], np.full(n, 0.3 * k), 0.02, cfg
            )
            s = m.step(s, cmd, 0.02, rng)
        return s, loop

    fleet = fly()
    _numpy_path(monkeypatch)
    ref = fly()
    _same(fleet, ref)
    assert np.any(fleet[0].position_ned[:, 2] == 0.0)  # some came down onto the ground


_WEIGHTS = st.builds(
    PIDWeights,
    st.sampled_from([1.0, 0.7]),
    st.sampled_from([0.0, 1.0, 0.5]),
    st.sampled_from([0.0, 0.2]),
    st.sampled_from([4.0, 0.3]),
)


@settings(max_examples=40, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    n=st.integers(8, 40),
    xy=_WEIGHTS,
    z=_WEIGHTS,
    started=st.booleans(),
    dt=st.sampled_from([0.0, 0.02, 0.1]),
)
def test_fleet_velocity_loop_is_the_numpy_loop(
    seed: int, n: int, xy: PIDWeights, z: PIDWeights, started: bool, dt: float
) -> None:
    """velocity_step with every combination of its weights (P only, PI, PID, saturated
    integrals), a fresh or a started state, and dt 0: the same command and state."""
    cfg = ControllerConfig(velocity=VelocityLoopConfig(weights_xy=xy, weights_z=z))
    rng = np.random.default_rng(seed)
    state = PIDState(rng.normal(0.0, 2.0, (n, 3)), rng.normal(0.0, 2.0, (n, 3)), started)
    args = (
        rng.normal(0.0, 4.0, (n, 3)),
        rng.normal(0.0, 4.0, (n, 3)),
        rng.uniform(-4.0, 4.0, (n, 3))[:, 2],  # a strided column, as the world passes it
        rng.uniform(-4.0, 4.0, n),
    )
    fleet = velocity_step(state, *args, dt, cfg)
    with pytest.MonkeyPatch.context() as mp:
        _numpy_path(mp)
        ref = velocity_step(state, *args, dt, cfg)
    _same(fleet, ref)


def test_small_fleets_and_single_copters_stay_in_numpy(monkeypatch: pytest.MonkeyPatch) -> None:
    """Below FLEET_FROM no compiled loop runs (a single simulated copter never loads
    numba): the loops' entry points are not called."""
    from encircle.vehicle import _kernels

    def refuse(*_: Any) -> Any:
        raise AssertionError("a compiled loop ran")

    monkeypatch.setattr(_kernels, "quad_step", refuse)
    monkeypatch.setattr(_kernels, "velocity_loop", refuse)
    n = cascade.FLEET_FROM - 1
    s = QuadState.at_rest(np.zeros((n, 3)), armed=True)
    cmd, _ = velocity_step(
        PIDState.zeros(n), np.ones((n, 3)), s.velocity_ned, np.zeros(n), np.zeros(n), 0.02
    )
    QuadrotorModel().step(s, cmd, 0.02, np.random.default_rng(0))


@settings(max_examples=30, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    n=st.integers(8, 30),
    bias=st.sampled_from([0.0, 0.3]),
    velocity_noise=st.sampled_from([0.0, 0.05]),
    dropouts=st.sampled_from([0.0, 0.5]),
    glitches=st.sampled_from([0.0, 0.3]),
    noise=st.sampled_from([0.0, 0.5]),
    dt=st.sampled_from([0.02, 0.05]),
)
def test_fleet_gps_is_the_numpy_gps(
    seed: int,
    n: int,
    bias: float,
    velocity_noise: float,
    dropouts: float,
    glitches: float,
    noise: float,
    dt: float,
) -> None:
    """gps_step (baro height, fused estimate: the default sensors) over 40 steps of a
    moving fleet, with and without bias, velocity noise, dropouts, glitches and white
    noise (σ = 0: gain 1): the same fixes, estimate, schedules and draws at every step."""
    gps_cfg = GpsConfig(
        noise_horizontal_m=noise,
        noise_vertical_m=noise,
        bias_std_m=bias,
        velocity_noise_ms=velocity_noise,
        dropout_rate_hz=dropouts,
        dropout_duration_s=0.5,
        glitch_rate_hz=glitches,
        glitch_duration_s=0.3,
    )
    m = QuadrotorModel(QuadrotorParams(gps=gps_cfg))
    rng = np.random.default_rng(seed)
    state = _state(rng, n, 0.0)
    start = m.gps_start(state, rng)
    r1, r2 = np.random.default_rng(seed + 1), np.random.default_rng(seed + 1)
    g1 = g2 = start
    for k in range(40):
        moved = replace(state, position_ned=state.position_ned + 0.1 * k)
        g1, f1 = m.gps_step(g1, moved, dt, r1)
        with pytest.MonkeyPatch.context() as mp:
            _numpy_path(mp)
            g2, f2 = m.gps_step(g2, moved, dt, r2)
        _same(g1, g2)
        _same(f1, f2)
    assert r1.random() == r2.random()


def test_other_sensor_setups_keep_the_numpy_gps(monkeypatch: pytest.MonkeyPatch) -> None:
    """The GPS height and the bare receiver (no estimate) have no compiled loop."""
    from encircle.vehicle import _kernels

    def refuse(*_: Any) -> Any:
        raise AssertionError("a compiled loop ran")

    monkeypatch.setattr(_kernels, "gps_schedule", refuse)
    n = 20
    state = QuadState.at_rest(np.zeros((n, 3)))
    for cfg in (GpsConfig(fuse=False), GpsConfig(baro=BaroConfig(height=HeightSource.GPS))):
        m = QuadrotorModel(QuadrotorParams(gps=cfg))
        rng = np.random.default_rng(0)
        m.gps_step(m.gps_start(state, rng), state, 0.02, rng)


_COPTER = """
import sys
from encircle.vehicle.autopilot import SimAutopilot

copter = SimAutopilot()
sent = sum(len(copter.step(0.01 * k)) for k in range(1, 300))
print(sent, "numba" in sys.modules)
"""


def test_a_simulated_copter_process_loads_no_numba() -> None:
    """A ``vehicle-sim`` copter (one vehicle, its MAVLink and its physics for 3 s) stays
    on the numpy functions: its process never imports numba.  In a fresh interpreter."""
    import subprocess
    import sys

    out = subprocess.run(
        [sys.executable, "-c", _COPTER], capture_output=True, text=True, timeout=120, check=True
    )
    sent, loaded = out.stdout.split()
    assert int(sent) > 0
    assert loaded == "False"

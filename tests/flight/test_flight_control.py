"""Properties of the cascade controller, the smoother and the avoidance (encircle.control)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from encircle.control import (
    GRAVITY,
    AvoidanceConfig,
    ControllerConfig,
    DoubleExponentialSmoother,
    HoltState,
    PIDState,
    PIDWeights,
    PositionLoopConfig,
    PositionLoopState,
    SmoothingConfig,
    VelocityLoopConfig,
    candidate_pairs,
    obstacle_repulsion,
    polar_errors,
    position_step,
    repulsion_speed,
    repulsion_velocity,
    saturate,
    velocity_step,
    wrap_angle,
)

finite = st.floats(-1e4, 1e4, allow_nan=False)
positions = arrays(np.float64, st.tuples(st.integers(1, 12), st.just(3)), elements=finite)


@given(st.floats(-1e6, 1e6), st.floats(0.01, 100), st.floats(0.01, 100), st.floats(-10, 10))
def test_saturation_bounds_and_slope(eps: float, top: float, lim: float, offset: float) -> None:
    out = float(saturate(eps, top, lim, offset))
    assert offset - top - 1e-9 <= out <= offset + top + 1e-9
    if abs(eps) <= lim:
        assert out == pytest.approx(top / lim * eps + offset, abs=1e-9)
    else:
        assert out == pytest.approx(math.copysign(top, eps) + offset)


def test_saturation_is_odd_and_monotone() -> None:
    e = np.linspace(-5, 5, 201)
    y = saturate(e, 2.0, 1.5)
    assert np.all(np.diff(y) >= 0)
    np.testing.assert_allclose(y, -saturate(-e, 2.0, 1.5))


@given(positions)
def test_position_step_does_not_mutate_and_is_bounded(p: np.ndarray) -> None:
    rng = np.random.default_rng(0)
    targets = rng.normal(0, 30, p.shape)
    p0, t0 = p.copy(), targets.copy()
    state = PositionLoopState.start(p)
    rep = rng.normal(0, 10, p.shape)
    r0 = rep.copy()
    cfg = ControllerConfig()
    cmd, new = position_step(state, p, targets, 0.02, cfg, repulsion_ned=rep)
    np.testing.assert_array_equal(p, p0)
    np.testing.assert_array_equal(targets, t0)
    np.testing.assert_array_equal(rep, r0)
    h = np.hypot(cmd.velocity_ned[:, 0], cmd.velocity_ned[:, 1])
    assert np.all(h <= cfg.position.max_speed_ms + 1e-9)
    assert np.all(np.abs(cmd.velocity_ned[:, 2]) <= cfg.position.max_avoid_vz_ms + 1e-9)
    assert np.all(np.isfinite(cmd.yaw_rad))
    assert new is not state
    np.testing.assert_array_equal(state.distance.level, np.hypot(p[:, 0], p[:, 1]))


@given(
    arrays(np.float64, (7, 3), elements=st.floats(-50, 50)),
    arrays(np.float64, (7, 3), elements=st.floats(-50, 50)),
    arrays(np.float64, (7,), elements=st.floats(-10, 10)),
)
def test_velocity_step_bounds_and_no_mutation(
    vsp: np.ndarray, v: np.ndarray, yaw: np.ndarray
) -> None:
    cfg = ControllerConfig()
    copies = (vsp.copy(), v.copy(), yaw.copy())
    state = PIDState.zeros(7)
    for _ in range(3):
        cmd, state = velocity_step(state, vsp, v, yaw, yaw, 0.02, cfg)
        vc = cfg.velocity
        assert np.all(np.abs(cmd.pitch_rad) <= vc.max_pitch_rad + 1e-12)
        assert np.all(np.abs(cmd.roll_rad) <= vc.max_roll_rad + 1e-12)
        assert np.all(np.abs(cmd.az_ms2 - GRAVITY) <= vc.max_az_ms2 + 1e-12)
    for a, b in zip(copies, (vsp, v, yaw), strict=True):
        np.testing.assert_array_equal(a, b)


def test_velocity_loop_signs() -> None:
    """Forward error pitches nose down, right error rolls right, climb error adds thrust."""
    cfg = ControllerConfig()
    st0 = PIDState.zeros(3)
    vsp = np.array([[1.0, 0, 0], [0, 1.0, 0], [0, 0, -1.0]])
    cmd, _ = velocity_step(st0, vsp, np.zeros((3, 3)), np.zeros(3), np.zeros(3), 0.02, cfg)
    assert cmd.pitch_rad[0] < 0 and cmd.roll_rad[0] == 0
    assert cmd.roll_rad[1] > 0 and cmd.pitch_rad[1] == 0
    assert cmd.az_ms2[2] > GRAVITY
    # yawed by 90°: a north error is to the drone's left -> roll left
    cmd, _ = velocity_step(
        st0, vsp[:1], np.zeros((1, 3)), np.array([math.pi / 2]), np.zeros(1), 0.02, cfg
    )
    assert cmd.roll_rad[0] < 0 and abs(cmd.pitch_rad[0]) < 1e-12


def test_polar_errors_match_cartesian_offset() -> None:
    rng = np.random.default_rng(3)
    p = rng.normal(0, 20, (50, 3))
    m = rng.normal(0, 20, (50, 3))
    err, beta = polar_errors(np.hypot(p[:, 0], p[:, 1]), np.arctan2(p[:, 1], p[:, 0]), m)
    c, s = np.cos(beta), np.sin(beta)
    off = p - m
    np.testing.assert_allclose(err[:, 0], c * off[:, 0] + s * off[:, 1], atol=1e-9)
    np.testing.assert_allclose(err[:, 1], -s * off[:, 0] + c * off[:, 1], atol=1e-9)


def test_yaw_points_at_center() -> None:
    p = np.array([[10.0, 0, -5], [0, 10.0, -5], [-3, -3, 0]])
    cmd, _ = position_step(PositionLoopState.start(p), p, p, 0.02)
    np.testing.assert_allclose(
        wrap_angle(cmd.yaw_rad - np.array([math.pi, -math.pi / 2, math.pi / 4])), 0, atol=1e-9
    )


def test_lyapunov_decrease_position_loop_linear_region() -> None:
    """§4.1.3: with an ideal inner loop (ṗ = V), Vp = |ε|²/2 decreases in the linear region."""
    cfg = ControllerConfig(smoothing=SmoothingConfig(alpha=1.0, beta=0.0))
    rng = np.random.default_rng(7)
    target = rng.normal(0, 20, (40, 3))
    lims = np.array([cfg.position.lim_dx_m, cfg.position.lim_dy_m, cfg.position.lim_dz_m])
    # inside the linear region of every axis of the polar frame (a horizontal rotation)
    r = rng.uniform(0, 0.9 * min(lims[0], lims[1]), 40)
    a = rng.uniform(-math.pi, math.pi, 40)
    dz = rng.uniform(-0.9, 0.9, 40) * lims[2]
    p = target + np.stack([r * np.cos(a), r * np.sin(a), dz], axis=1)
    state = PositionLoopState.start(p)
    dt = 0.02
    previous = None
    gammas = np.array(
        [
            cfg.position.max_vx_ms / cfg.position.lim_dx_m,
            cfg.position.max_vy_ms / cfg.position.lim_dy_m,
            cfg.position.max_vz_ms / cfg.position.lim_dz_m,
        ]
    )
    for _ in range(200):
        cmd, state = position_step(state, p, target, dt, cfg)
        err = p - target
        lyap = 0.5 * np.sum(err**2, axis=1)
        if previous is not None:
            assert np.all(lyap < previous + 1e-12)
            # discrete form of dVp/dt = -Σ γ ε²: at least the slowest axis rate
            assert np.all(lyap <= previous * (1 - gammas.min() * dt) ** 2 * (1 + 1e-9))
        previous = lyap
        p = p + cmd.velocity_ned * dt
    assert np.max(np.linalg.norm(p - target, axis=1)) < 0.2 * np.max(lims)


def test_lyapunov_decrease_velocity_loop_linear_region() -> None:
    """§4.1.3 inner loop: with an ideal attitude response, Vs = |εv|²/2 decreases."""
    cfg = ControllerConfig(
        velocity=VelocityLoopConfig(
            weights_xy=PIDWeights(1.0, 0.0, 0.0), weights_z=PIDWeights(1.0, 0.0, 0.0)
        )
    )
    rng = np.random.default_rng(1)
    vsp = rng.normal(0, 2, (30, 3))
    v = vsp + rng.uniform(-1, 1, (30, 3)) * 0.9
    yaw = rng.uniform(-math.pi, math.pi, 30)
    state = PIDState.zeros(30)
    previous = None
    dt = 0.01
    for _ in range(100):
        cmd, state = velocity_step(state, vsp, v, yaw, yaw, dt, cfg)
        lyap = 0.5 * np.sum((vsp - v) ** 2, axis=1)
        if previous is not None:
            assert np.all(lyap < previous + 1e-12)
        previous = lyap
        # ideal closed loop: small-angle accelerations from the commanded attitude
        fwd = -GRAVITY * np.tan(cmd.pitch_rad)
        right = GRAVITY * np.tan(cmd.roll_rad)
        a = np.stack(
            [
                fwd * np.cos(yaw) - right * np.sin(yaw),
                fwd * np.sin(yaw) + right * np.cos(yaw),
                GRAVITY - cmd.az_ms2,
            ],
            axis=1,
        )
        v = v + a * dt
    assert np.max(np.abs(vsp - v)) < 0.1


def test_holt_tracks_a_ramp_and_wraps_angles() -> None:
    f = DoubleExponentialSmoother(SmoothingConfig(alpha=0.5, beta=0.3))
    state = HoltState.start(np.array([0.0]))
    for k in range(1, 400):
        state = f.step(state, np.array([2.0 * k * 0.1]), 0.1)
    assert float(state.trend[0]) == pytest.approx(2.0, rel=1e-3)
    assert float(f.estimate(state, 0.0)[0]) == pytest.approx(2.0 * 399 * 0.1, abs=1e-2)
    ang = DoubleExponentialSmoother(SmoothingConfig(alpha=0.5, beta=0.2), angular=True)
    s = HoltState.start(np.array([math.pi - 0.05]))
    for _ in range(50):
        s = ang.step(s, np.array([-math.pi + 0.05]), 0.1)
    assert abs(float(wrap_angle(s.level[0] - (-math.pi + 0.05)))) < 1e-3


def test_holt_holds_between_fixes() -> None:
    f = DoubleExponentialSmoother()
    s = HoltState.start(np.array([1.0, 1.0]))
    s2 = f.step(s, np.array([5.0, 5.0]), 0.02, fresh=np.array([True, False]))
    assert s2.level[0] > 1.0 and s2.level[1] == 1.0 and s2.elapsed[1] == pytest.approx(0.02)
    np.testing.assert_array_equal(s.level, [1.0, 1.0])


def test_repulsion_speed_law() -> None:
    d = np.array([0.0, 3.0, 5.999, 6.0, 10.0])
    v = repulsion_speed(d, 6.0, 4.0)
    np.testing.assert_allclose(v[:2], [4.0, 4.0 * math.cos(math.pi / 4)])
    assert v[2] > 0 and v[3] == 0 and v[4] == 0


@given(arrays(np.float64, (9, 3), elements=st.floats(-8, 8)), st.floats(0.0, 1.0))
def test_avoidance_symmetric_and_zero_beyond_threshold(p: np.ndarray, swirl: float) -> None:
    cfg = AvoidanceConfig(swirl=swirl, target_aware=False)
    p0 = p.copy()
    v = repulsion_velocity(p, cfg)
    np.testing.assert_array_equal(p, p0)
    np.testing.assert_allclose(v.sum(axis=0), 0.0, atol=1e-9)  # pair terms cancel
    d = np.linalg.norm(p[:, None] - p[None], axis=2)
    np.fill_diagonal(d, np.inf)
    lonely = d.min(axis=1) >= cfg.threshold_m
    np.testing.assert_array_equal(v[lonely], 0.0)
    # each row equals what a real drone computes: its own row first, its neighbours after
    for k in range(len(p)):
        if np.all(d[k][np.isfinite(d[k])] > 1e-6):
            others = np.delete(p, k, axis=0)
            own_first = repulsion_velocity(np.vstack([p[k : k + 1], others]), cfg)[0]
            np.testing.assert_allclose(own_first, v[k], atol=1e-9)


def test_avoidance_two_drones_push_apart() -> None:
    cfg = AvoidanceConfig(swirl=0.0)
    p = np.array([[0.0, 0, 0], [2.0, 0, 0]])
    v = repulsion_velocity(p, cfg)
    assert v[0, 0] < 0 < v[1, 0]
    np.testing.assert_allclose(v[0], -v[1])
    assert abs(v[0, 0]) == pytest.approx(cfg.max_repulsion_ms * math.cos(math.pi * 2 / 12))


def test_kdtree_and_dense_pairs_agree() -> None:
    rng = np.random.default_rng(5)
    p = rng.uniform(-30, 30, (300, 3))
    dense = candidate_pairs(p, 6.0, AvoidanceConfig(kdtree_above=10_000))
    tree = candidate_pairs(p, 6.0, AvoidanceConfig(kdtree_above=0))
    assert {tuple(x) for x in dense.tolist()} == {tuple(x) for x in tree.tolist()}
    t = rng.uniform(-30, 30, (300, 3))
    a = repulsion_velocity(p, AvoidanceConfig(kdtree_above=10_000), targets_ned=t)
    b = repulsion_velocity(p, AvoidanceConfig(kdtree_above=0), targets_ned=t)
    np.testing.assert_allclose(a, b, atol=1e-4)  # the tree path computes in float32


def test_target_aware_thresholds() -> None:
    cfg = AvoidanceConfig(swirl=0.0, min_threshold_m=2.5)
    p = np.array([[0.0, 0, 0], [3.5, 0, 0]])
    close_targets = np.array([[0.0, 0, 0], [3.5, 0, 0]])  # slots 3.5 m apart: no push
    np.testing.assert_array_equal(repulsion_velocity(p, cfg, targets_ned=close_targets), 0.0)
    far_targets = np.array([[0.0, 0, 0], [50.0, 0, 0]])  # crossing: full threshold
    assert np.abs(repulsion_velocity(p, cfg, targets_ned=far_targets)).max() > 0


def test_obstacle_repulsion_from_surface() -> None:
    cfg = AvoidanceConfig(swirl=0.0)
    p = np.array([[0.0, 0, 0], [20.0, 0, 0]])
    v = obstacle_repulsion(p, np.array([[5.0, 0, 0]]), np.array([2.0]), cfg)
    assert v[0, 0] == pytest.approx(-cfg.max_repulsion_ms * math.cos(math.pi * 3 / 12))
    np.testing.assert_array_equal(v[1], 0.0)


def test_config_validation() -> None:
    with pytest.raises(ValueError, match="max_pitch_rad"):
        VelocityLoopConfig(max_pitch_rad=-1.0)
    with pytest.raises(ValueError, match="lim_dx_m"):
        PositionLoopConfig(lim_dx_m=0.0)
    with pytest.raises(ValueError, match="alpha"):
        SmoothingConfig(alpha=0.0)
    with pytest.raises(ValueError, match="threshold_m"):
        AvoidanceConfig(threshold_m=float("nan"))


def test_nearest_guard_never_closes_in() -> None:
    from encircle.control import nearest_guard

    cfg = AvoidanceConfig()
    p = np.array([[0.0, 0, 0], [1.5, 0, 0], [20.0, 0, 0]])
    v = np.array([[3.0, 0, 0], [-3.0, 0, 0], [5.0, 1.0, 0]])
    v0 = v.copy()
    g = nearest_guard(v, p, cfg)
    np.testing.assert_array_equal(v, v0)
    need = cfg.max_repulsion_ms * (1 - 1.5 / cfg.guard_radius_m)
    assert g[0, 0] == pytest.approx(-need) and g[1, 0] == pytest.approx(need)
    np.testing.assert_array_equal(g[2], v[2])  # alone: untouched
    away = np.array([[-5.0, 0, 0], [5.0, 0, 0], [0, 0, 0]])
    np.testing.assert_array_equal(nearest_guard(away, p, cfg), away)  # already leaving
    assert np.array_equal(nearest_guard(v, p, AvoidanceConfig(guard_radius_m=0.0)), v)


def test_approach_speed_limit_stops_in_half_the_room() -> None:
    from encircle.control import approach_speed_limit

    cfg = AvoidanceConfig(safety_radius_m=1.0, approach_decel_ms2=3.0)
    d = np.array([0.5, 1.0, 2.0, 4.0, 6.0])
    tau = 0.3
    v = approach_speed_limit(d, cfg, tau)
    np.testing.assert_array_equal(v[:2], 0.0)  # inside the safety radius: no approach
    # braking after tau at a covers half the room beyond the safety radius
    room = d - 1.0
    np.testing.assert_allclose((v * tau + v**2 / (2 * 3.0))[2:], room[2:] / 2, rtol=1e-12)
    assert np.all(np.diff(v) >= 0)


_cap_positions = arrays(
    np.float64, st.tuples(st.integers(2, 9), st.just(3)), elements=st.floats(-6, 6)
)


@given(_cap_positions, st.data(), st.floats(0.0, 0.5))
def test_approach_cap_meets_every_limit(p: np.ndarray, data: st.DataObject, tau: float) -> None:
    from encircle.control import approach_cap, approach_speed_limit

    cfg = AvoidanceConfig()
    v = data.draw(arrays(np.float64, p.shape, elements=st.floats(-15, 15)))
    capped = approach_cap(v, p, cfg, latency_s=tau)
    for a in range(len(p)):
        for b in range(len(p)):
            off = p[b] - p[a]
            d = float(np.linalg.norm(off))
            if a == b or d >= cfg.threshold_m or d <= 1e-9:
                continue
            limit = float(approach_speed_limit(np.array([d]), cfg, tau)[0])
            before = float(v[a] @ off / d)
            after = float(capped[a] @ off / d)
            assert after <= limit + 1e-9
            assert after <= max(before, limit) + 1e-9  # it never speeds an approach up


@given(_cap_positions, st.data())
def test_approach_cap_is_per_drone(p: np.ndarray, data: st.DataObject) -> None:
    """A drone capped alone (the others' setpoints zero, as in the runtime) gets the row
    the whole fleet capped together gives it (as in the simulator)."""
    from encircle.control import approach_cap

    cfg = AvoidanceConfig()
    v = data.draw(arrays(np.float64, p.shape, elements=st.floats(-15, 15)))
    together = approach_cap(v, p, cfg, latency_s=0.3)
    for a in range(len(p)):
        alone = np.zeros_like(v)
        alone[a] = v[a]
        np.testing.assert_allclose(approach_cap(alone, p, cfg, latency_s=0.3)[a], together[a])


@given(_cap_positions, st.data())
def test_cap_and_guard_take_fewer_setpoints_than_positions(
    p: np.ndarray, data: st.DataObject
) -> None:
    """Setpoints for the first K rows only (the rest: neighbours as heard, no setpoint)
    give exactly the first K rows of the same call with zero setpoints for the rest."""
    from encircle.control import approach_cap, nearest_guard

    cfg = AvoidanceConfig()
    k = data.draw(st.integers(0, len(p)))
    v = data.draw(arrays(np.float64, (k, 3), elements=st.floats(-15, 15)))
    padded = np.zeros_like(p)
    padded[:k] = v
    capped = approach_cap(v, p, cfg, latency_s=0.3)
    assert capped.shape == (k, 3)
    np.testing.assert_array_equal(capped, approach_cap(padded, p, cfg, latency_s=0.3)[:k])
    guarded = nearest_guard(v, p, cfg)
    assert guarded.shape == (k, 3)
    np.testing.assert_array_equal(guarded, nearest_guard(padded, p, cfg)[:k])


@given(_cap_positions, st.data())
def test_repulsion_of_the_first_rows_only(p: np.ndarray, data: st.DataObject) -> None:
    """``rows=k``: exactly the first k rows of the whole fleet's repulsion (targets,
    look-ahead, obstacles and heard-style pairs included), without the others' sums."""
    from encircle.control.avoidance import candidate_pairs, repulsion_velocity

    cfg = AvoidanceConfig(lookahead_s=0.3)
    k = data.draw(st.integers(0, len(p)))
    v = data.draw(arrays(np.float64, p.shape, elements=st.floats(-5, 5)))
    t = p + data.draw(arrays(np.float64, p.shape, elements=st.floats(-1, 1)))
    kw = {
        "targets_ned": t,
        "velocities_ned": v,
        "obstacles_ned": np.array([[1.0, 2.0, 0.0]]),
        "obstacle_radii_m": np.array([0.5]),
    }
    pairs = candidate_pairs(p, 20.0, cfg) if data.draw(st.booleans()) else None
    whole = repulsion_velocity(p, cfg, pairs=pairs, **kw)
    part = repulsion_velocity(p, cfg, pairs=pairs, rows=k, **kw)
    assert part.shape == (k, 3)
    np.testing.assert_array_equal(part, whole[:k])


def test_approach_cap_leaves_slow_or_leaving_setpoints_and_turns_off() -> None:
    from encircle.control import approach_cap

    cfg = AvoidanceConfig()
    p = np.array([[0.0, 0, 0], [3.0, 0, 0], [30.0, 0, 0]])
    v = np.array([[6.0, 0, 0], [0.0, 0.5, 0], [-9.0, 0, 0]])
    v0 = v.copy()
    c = approach_cap(v, p, cfg, latency_s=0.3)
    np.testing.assert_array_equal(v, v0)  # a new array
    assert c[0, 0] < 6.0 and c[0, 1] == 0.0  # only the component toward drone 1 is cut
    np.testing.assert_array_equal(c[1:], v[1:])  # slow, and beyond the threshold
    away = np.array([[-6.0, 0, 0], [6.0, 0, 0], [0.0, 0, 0]])
    np.testing.assert_array_equal(approach_cap(away, p, cfg, latency_s=0.3), away)
    off = AvoidanceConfig(approach_decel_ms2=0.0)
    np.testing.assert_array_equal(approach_cap(v, p, off, latency_s=0.3), v)


@given(
    arrays(np.float64, st.tuples(st.integers(2, 90), st.just(3)), elements=st.floats(-12, 12)),
    st.data(),
)
def test_repulsion_hands_the_cap_every_pair_within_the_threshold(
    p: np.ndarray, data: st.DataObject
) -> None:
    """``near_out`` holds every candidate pair closer than D̄ in float64, also for fleets
    above ``kdtree_above`` (float32 pair arithmetic), so the approach cap measured on it
    is the cap measured on all candidates."""
    from encircle.control import approach_cap

    cfg = AvoidanceConfig()
    v = data.draw(arrays(np.float64, p.shape, elements=st.floats(-9, 9)))
    pairs = candidate_pairs(p, 14.0, cfg)
    near: list[np.ndarray] = []
    repulsion_velocity(p, cfg, pairs=pairs, velocities_ned=v, near_out=near)
    got = {tuple(x) for x in near[0].tolist()} if near else set()
    for a, b in pairs.tolist():
        if np.linalg.norm(p[b] - p[a]) < cfg.threshold_m:
            assert (a, b) in got
    sub = near[0] if near else np.zeros((0, 2), dtype=np.intp)
    np.testing.assert_array_equal(
        approach_cap(v, p, cfg, latency_s=0.3, pairs=sub),
        approach_cap(v, p, cfg, latency_s=0.3, pairs=pairs),
    )


def test_scenario_sets_the_approach_cap() -> None:
    """``[avoidance] approach_decel_ms2``: parsed, dumped and parsed again; 0 turns the
    cap off; out of range is refused naming the key."""
    import tomllib

    from encircle.errors import ScenarioError
    from encircle.sim.scenario import dump_scenario, parse_scenario

    def doc(**avoidance: float) -> dict[str, object]:
        return {
            "shape": {"kind": "circle", "scale_m": 20.0},
            "fleet": {"drones": 4},
            "avoidance": avoidance,
            "run": {"duration_s": 5.0},
        }

    assert parse_scenario(doc()).avoidance.approach_decel_ms2 == 3.0
    off = parse_scenario(doc(approach_decel_ms2=0.0))
    assert off.avoidance.approach_decel_ms2 == 0.0
    assert parse_scenario(tomllib.loads(dump_scenario(off))).avoidance == off.avoidance
    with pytest.raises(ScenarioError, match="approach_decel_ms2"):
        parse_scenario(doc(approach_decel_ms2=25.0))

"""GPS glitches, and the simulator checking every fix as the flying drone does.

* the model: a glitch offsets the fixes by ``glitch_m`` for ``glitch_duration_s``, the
  estimate follows; off (the default), the draws and a seeded flight are those from
  before the model existed;
* the check: one :func:`fix_plausible` call over N drones equals N calls, and the
  drones the world refuses are those a core refuses;
* the failsafe: a big glitch on one drone puts its core in ``position_implausible`` in
  the simulator (the result's events), which recovers, or lands after
  ``failsafe_land_s``, exactly as a core fed every vehicle report directly does;
* the ``[gps]`` glitch keys' bounds (one line, exit 2 on ``encircle simulate``);
* the baro–GNSS height cross-check (:func:`heights_agree`, both hosts): a drifting baro
  puts a drone in ``height_disagreement`` after ``height_gap_s``, in the simulator as in
  a core fed every report.
"""

from __future__ import annotations

import hashlib
import math
import random
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from encircle.cli import main
from encircle.drone import (
    CoreConfig,
    DroneCore,
    Failsafe,
    Land,
    Log,
    Phase,
    fix_plausible,
    heights_agree,
)
from encircle.errors import EncircleError, ScenarioError
from encircle.mission import Mission
from encircle.sim.replay import replay_tap
from encircle.sim.scenario import parse_scenario
from encircle.sim.world import World
from encircle.vehicle.air import parse_gps
from encircle.vehicle.base import VehicleState
from encircle.vehicle.model import (
    GpsConfig,
    QuadrotorModel,
    QuadrotorParams,
    QuadState,
    SimulatedQuadrotor,
)


def _doc(duration_s: float = 30.0, **gps: float) -> dict[str, Any]:
    doc: dict[str, Any] = {
        "shape": {"kind": "circle", "harmonics": 8, "scale_m": 10.0},
        "fleet": {"drones": 4, "spacing_m": 3.0, "ground_below_m": 5.0},
        "run": {"duration_s": duration_s, "seed": 7, "log_rate_hz": 0.0},
    }
    if gps:
        doc["gps"] = gps
    return doc


def _glitch(world: World, drone: int, offset_ned: tuple[float, float, float], s: float) -> None:
    """Start a glitch of ``offset_ned`` (m) lasting ``s`` seconds on ``drone``'s GPS now."""
    g = world.fleet.gps
    row = int(np.flatnonzero(world.fleet.ids == drone)[0])
    left, offset = g.glitch_s.copy(), g.glitch_ned.copy()
    left[row], offset[row] = s, offset_ned
    world.fleet = replace(world.fleet, gps=replace(g, glitch_s=left, glitch_ned=offset))


# ------------------------------------------------------------------------ the model


def test_a_glitch_offsets_the_fixes_and_the_estimate_follows() -> None:
    cfg = GpsConfig(
        noise_horizontal_m=0.0,
        noise_vertical_m=0.0,
        velocity_noise_ms=0.0,
        glitch_rate_hz=0.2,
        glitch_m=40.0,
        glitch_duration_s=2.0,
    )
    model = QuadrotorModel(QuadrotorParams(gps=cfg))
    n, dt = 400, 0.02
    rng = np.random.default_rng(3)
    s = QuadState.at_rest(rng.uniform(-50.0, 50.0, (n, 3)), hovering=True)
    g = model.gps_start(s, rng)
    on_time = np.zeros(n)
    longest = 0.0
    for _ in range(500):  # 10 s
        g, fresh = model.gps_step(g, s, dt, rng)
        on = g.glitch_s > 0.0
        on_time += on * dt
        longest = max(longest, float(g.glitch_s.max()))
        err = g.fix_ned[fresh] - s.position_ned[fresh]
        # a fresh fix is off by exactly the glitch (horizontal, glitch_m), else exact
        np.testing.assert_allclose(err, g.glitch_ned[fresh], atol=1e-9)
        np.testing.assert_allclose(
            np.hypot(err[:, 0], err[:, 1]), np.where(on[fresh], 40.0, 0.0), atol=1e-9
        )
        np.testing.assert_array_equal(g.glitch_ned[:, 2], 0.0)
        np.testing.assert_array_equal(g.glitch_ned[~on], 0.0)
    assert longest <= 2.0
    # Poisson onsets at 0.2 /s while none is on, 2 s each: on 2/7 of the time at steady
    # state; from none at t = 0 over 10 s a little less (about 0.26)
    frac = float(on_time.sum()) / (n * 10.0)
    assert 0.22 < frac < 0.30, frac
    # with σ = 0 the filter's gain is 1: once a glitched fix came, the estimate is on it
    settled = (g.glitch_s > 0.0) & (g.glitch_s < 1.8)
    off = g.position_ned - (s.position_ned + g.glitch_ned)
    gap = np.hypot(off[:, 0], off[:, 1])  # (the height comes from the baro)
    assert np.any(settled) and float(np.max(gap[settled])) < 1e-9


def test_the_estimate_moves_onto_a_glitch_and_back_with_the_filters_time_constant() -> None:
    model = QuadrotorModel()  # default noise: gain 0.14 at 10 Hz, 0.7 s on north/east
    n, dt = 50, 0.02
    rng = np.random.default_rng(5)
    s = QuadState.at_rest(rng.uniform(-20.0, 20.0, (n, 3)), hovering=True)
    g = model.gps_start(s, rng)
    for _ in range(150):  # 3 s: the filter's variance settles (it starts at one fix's)
        g, _ = model.gps_step(g, s, dt, rng)
    g = replace(g, glitch_s=np.full(n, 3.0), glitch_ned=np.tile([40.0, 0.0, 0.0], (n, 1)))

    def north_error(k: int) -> float:
        nonlocal g
        for _ in range(k):
            g, _ = model.gps_step(g, s, dt, rng)
        return float(np.mean(g.position_ned[:, 0] - s.position_ned[:, 0]))

    assert 3.0 < north_error(5) < 20.0  # 0.1 s: one or two fixes, part of the way
    assert 37.0 < north_error(95) < 40.5  # 2 s: about 1 − e^(−2/0.7) = 94 % of it
    assert abs(north_error(300)) < 0.5  # 3 s after its end: back on the truth
    np.testing.assert_array_equal(g.glitch_s, 0.0)


def test_glitches_off_draw_nothing_and_a_set_glitch_runs_its_course() -> None:
    def run(cfg: GpsConfig, glitch: bool) -> tuple[list[np.ndarray], float]:
        model = QuadrotorModel(QuadrotorParams(gps=cfg))
        rng = np.random.default_rng(11)
        s = QuadState.at_rest(rng.uniform(-20, 20, (30, 3)), hovering=True)
        g = model.gps_start(s, rng)
        if glitch:
            left, offset = g.glitch_s.copy(), g.glitch_ned.copy()
            left[4], offset[4] = 0.5, (0.0, 60.0, 0.0)
            g = replace(g, glitch_s=left, glitch_ned=offset)
        fixes = []
        for _ in range(100):
            g, _ = model.gps_step(g, s, 0.02, rng)
            fixes.append(g.fix_ned.copy())
        return fixes, float(rng.random())

    base = GpsConfig(noise_horizontal_m=0.5, bias_std_m=0.3, dropout_rate_hz=0.2)
    plain, after = run(base, False)
    keys_only, after2 = run(replace(base, glitch_m=900.0, glitch_duration_s=1.0), False)
    assert after2 == after  # no draw more, no draw less
    for a, b in zip(plain, keys_only, strict=True):
        np.testing.assert_array_equal(a, b)
    # a glitch set on the state (rate 0): no draw either; its drone's fixes are off by
    # the offset while it lasts (0.5 s), the others' are those of the plain run
    set_glitch, after3 = run(base, True)
    assert after3 == after
    shifted = 0
    for k, (a, b) in enumerate(zip(plain, set_glitch, strict=True)):
        others = np.arange(30) != 4
        np.testing.assert_array_equal(a[others], b[others])
        shift = b[4] - a[4]
        if k >= 30:  # over, and a new fix since: back on the plain run's fixes
            np.testing.assert_array_equal(shift, 0.0)
        elif np.any(shift != 0.0):
            np.testing.assert_allclose(shift, (0.0, 60.0, 0.0), atol=1e-9)
            shifted += 1
    assert shifted >= 20  # (a fix at 10 Hz, held between: most of the 25 steps)


def test_glitches_off_the_world_flies_as_before(monkeypatch: pytest.MonkeyPatch) -> None:
    """With nothing refused the world's fix check changes nothing: the same flight, bit
    for bit, as a world whose check is switched off (degraded GPS, gusts, loss)."""
    doc = {
        "shape": {"kind": "circle", "harmonics": 8, "scale_m": 10.0},
        "fleet": {"drones": 6, "spacing_m": 3.0, "ground_below_m": 5.0},
        "wind": {"mean_ms": [4.0, 1.0], "gust_std_ms": 1.0},
        "gps": {"noise_m": 0.5, "noise_vertical_m": 0.5, "bias_m": 0.3, "dropout_rate_hz": 0.05},
        "network": {"loss": 0.1},
        "run": {"duration_s": 20.0, "seed": 7, "log_rate_hz": 0.0},
    }

    def flown() -> tuple[World, dict[str, Any], str]:
        w = World(parse_scenario(doc, origin="g"), record=False)
        s = w.run().summary
        h = hashlib.sha256()
        for a in (w.fleet.quad.position_ned, w.fleet.gps.position_ned):
            h.update(np.ascontiguousarray(a).tobytes())
        return w, s, h.hexdigest()

    w, s, digest = flown()
    assert not np.any(w._refused) and not any(c.failsafe for c in w.cores.values())
    monkeypatch.setattr(World, "_check_fixes", lambda self, gps, fresh: False)
    _, s_off, digest_off = flown()
    assert digest == digest_off
    for key in ("min_separation_m", "formation_error_m", "messages", "collisions"):
        assert s[key] == s_off[key], key


# ------------------------------------------------------------------------ the check

_coord = st.one_of(
    st.floats(-200.0, 200.0),
    st.sampled_from([math.nan, math.inf, -math.inf, 6e4, 1e300]),
)
_row = st.tuples(_coord, _coord, _coord)


@settings(max_examples=80, deadline=None)
@given(
    st.lists(
        st.tuples(
            _row,
            st.one_of(_row, st.just((math.nan,) * 3)),
            st.one_of(st.floats(0.0, 5.0), st.sampled_from([math.inf, math.nan, -1.0])),
        ),
        min_size=1,
        max_size=12,
    )
)
def test_one_call_for_n_drones_is_n_calls_for_one(
    rows: list[tuple[tuple[float, ...], tuple[float, ...], float]],
) -> None:
    p = np.array([r[0] for r in rows])
    q = np.array([r[1] for r in rows])
    dt = np.array([r[2] for r in rows])
    all_at_once = fix_plausible(p, q, dt, max_speed_ms=25.0)
    one_by_one = [
        bool(fix_plausible(p[k : k + 1], q[k : k + 1], dt[k : k + 1], max_speed_ms=25.0)[0])
        for k in range(len(rows))
    ]
    assert all_at_once.tolist() == one_by_one


@settings(max_examples=25, deadline=None)
@given(
    jumps=st.lists(
        st.tuples(st.floats(-60.0, 60.0), st.floats(-60.0, 60.0), st.floats(-10.0, 10.0)),
        min_size=4,
        max_size=4,
    ),
    ages=st.lists(st.floats(0.0, 2.0), min_size=4, max_size=4),
)
def test_the_world_refuses_the_fixes_a_core_refuses(
    jumps: list[tuple[float, float, float]], ages: list[float]
) -> None:
    world = World(parse_scenario(_doc(), origin="t"), record=False)
    world.run(until_s=1.0)
    t = world.time
    prev = world.fleet.gps.position_ned.copy()
    world._fix_ned[:] = prev
    world._fix_s[:] = t - np.array(ages)
    moved = replace(world.fleet.gps, position_ned=prev + np.array(jumps))
    world._check_fixes(moved, np.ones(4, dtype=bool))
    for r, d in enumerate(world.fleet.ids.tolist()):
        # a core handed this drone's every report: its last fix, then this one
        core = DroneCore(world.mission, world.core_config, rng=random.Random(0), now=0.0)
        core.last_fix(prev[r], t - ages[r])
        state = VehicleState(t, moved.position_ned[r], np.zeros(3), np.zeros(3), True, True)
        core.on_vehicle(state, t)
        refused = core.failsafe is Failsafe.POSITION_IMPLAUSIBLE
        assert bool(world._refused[r]) is refused
        assert (world.cores[d].failsafe is Failsafe.POSITION_IMPLAUSIBLE) is refused
        assert np.array_equal(world._fix_ned[r], core.position_ned)  # type: ignore[arg-type]


# ------------------------------------------------------------------------ the failsafe


def _fly(
    until_s: float, at: dict[float, Callable[[World], None]], doc: dict[str, Any] | None = None
) -> tuple[World, list[tuple[str, float, Any]]]:
    """A seeded 4-drone run to ``until_s``, ``at[t](world)`` called at t s.  Returns the
    world and drone 1's inputs as a runtime core gets them: its tapped inputs
    (datagrams, ticks, vehicle events) with a vehicle report at every new fix (the world
    hands its core only some)."""
    world = World(parse_scenario(doc or _doc(until_s), origin="t"), record=False, tap=[1])
    tap = world.taps[1]
    inputs = [e for e in tap if e[0] != "fix"]
    when = {round(t / world.dt): act for t, act in at.items()}
    while world.step_index < round(until_s / world.dt):
        if world.step_index in when:
            when[world.step_index](world)
        done = len(tap)
        world.step()
        rec = world.last_fixes  # this step's fixes (the control step runs less often)
        row = rec["ids"].tolist().index(1)
        new = [e for e in tap[done:] if e[0] != "fix"]
        t = float(rec["time"])
        if rec["fresh"][row] and not any(k == "vehicle" and s == t for k, s, _ in new):
            r = int(np.flatnonzero(world.fleet.ids == 1)[0])
            state = VehicleState(
                t,
                rec["positions"][row],
                rec["velocities"][row],
                np.zeros(3),
                True,
                True,
                gnss_down_m=float(world.fleet.gps.fix_ned[r, 2]),
            )
            at_ = next((i for i, e in enumerate(new) if e[1] > t), len(new))
            new.insert(at_, ("vehicle", t, state))
        inputs += new
    return world, inputs


def _fly_with_a_glitch(
    offset_m: float, glitch_s: float, at_s: float, until_s: float
) -> tuple[World, list[tuple[str, float, Any]]]:
    """Drone 1 gets a glitch of ``offset_m`` north for ``glitch_s`` at ``at_s``."""
    return _fly(until_s, {at_s: lambda w: _glitch(w, 1, (offset_m, 0.0, 0.0), glitch_s)})


def _feed(world: World, inputs: list[tuple[str, float, Any]]) -> tuple[DroneCore, list[str]]:
    """A fresh core with drone 1's seed fed ``inputs``: the core and its failsafe events
    in the world's words."""
    said: list[str] = []
    fed: DroneCore | None = None
    for (_, t, _), actions, core in replay_tap(world.mission, world.core_config, inputs):
        fed = core
        for a in actions:
            if isinstance(a, Log) and a.event in ("failsafe", "failsafe_cleared"):
                said.append(f"{t:.2f} drone 1 {a.event.replace('_', ' ')} ({a.fields['reason']})")
            elif isinstance(a, Land) and a.reason in (
                "position_implausible",
                "height_disagreement",
            ):
                said.append(f"{t:.2f} drone 1 lands ({a.reason})")
    assert fed is not None
    return fed, said


def _events(world: World) -> list[str]:
    return [f"{t:.2f} {e}" for t, e in world.event_log if e.startswith("drone 1 ")]


def test_a_glitch_holds_the_drone_until_its_fix_is_plausible_as_a_core_fed_every_report() -> None:
    world, inputs = _fly_with_a_glitch(100.0, 3.0, at_s=15.0, until_s=26.0)
    events = _events(world)
    assert events[0] == "15.08 drone 1 failsafe (position_implausible)"
    assert events[-1].endswith("drone 1 failsafe cleared (position_implausible)")
    assert all("lands" not in e for e in events)
    sim = world.cores[1]
    assert sim.failsafe is None and sim.phase is Phase.FORMING
    direct, said = _feed(world, inputs)
    assert said == events  # the same onsets and recoveries at the same times
    assert direct.phase is sim.phase and direct.failsafe is sim.failsafe
    # the world's record of drone 1's last accepted fix is the directly fed core's
    row = int(np.flatnonzero(world.fleet.ids == 1)[0])
    assert np.array_equal(world._fix_ned[row], direct.position_ned)  # type: ignore[arg-type]
    assert world._fix_s[row] == direct.position_s
    # the other drones flew on; the glitched one held (no collision)
    assert world.summary()["collisions"] == 0


def test_a_long_glitch_lands_the_drone_after_failsafe_land_s_as_a_core_fed_every_report() -> None:
    world, inputs = _fly_with_a_glitch(1000.0, 60.0, at_s=10.0, until_s=42.0)
    events = _events(world)
    land_s = world.core_config.failsafe_land_s
    assert events[0] == "10.08 drone 1 failsafe (position_implausible)"
    assert events[1].endswith("drone 1 lands (position_implausible)")
    assert 10.08 + land_s <= float(events[1].split()[0]) <= 10.08 + land_s + 0.15
    sim = world.cores[1]
    assert sim.phase is Phase.LANDING and sim.stop_reason == "position_implausible"
    direct, said = _feed(world, inputs)
    assert said == events
    assert direct.phase is sim.phase and direct.stop_reason == sim.stop_reason
    # the fleet re-formed without it
    assert {c.fleet_size for d, c in world.cores.items() if d != 1} == {3}


def test_glitches_in_a_scenario_trip_the_failsafe_in_the_simulator() -> None:
    doc = _doc(30.0, glitch_rate_hz=0.02, glitch_m=80.0, glitch_duration_s=2.0)
    doc["fleet"]["drones"] = 6
    res = World(parse_scenario(doc, origin="t"), record=False).run()
    onsets = [e for _, e in res.events if e.endswith("failsafe (position_implausible)")]
    cleared = [e for _, e in res.events if "failsafe cleared (position_implausible)" in e]
    assert onsets and len(cleared) >= len(onsets) - 1
    assert res.summary["collisions"] == 0


def test_the_single_simulated_drone_glitches_for_the_runtime_core() -> None:
    """The simulated copter (behind ``encircle vehicle-sim``) runs the same model: its
    reports, fed to a core as the runtime does, trip the same failsafe."""
    prm = QuadrotorParams(gps=GpsConfig(glitch_rate_hz=1.0, glitch_m=200.0))
    v = SimulatedQuadrotor((0.0, 0.0, 0.0), params=prm, seed=2, dt=0.02)
    scen = parse_scenario(_doc())
    core = DroneCore(Mission(scen.reference, scen.shape), rng=random.Random(0), now=0.0)
    seen: list[Failsafe | None] = []
    glitched = False
    for k in range(200):  # 4 s
        v.advance(0.02)
        report = v.state()
        if report.fresh_fix:
            core.on_vehicle(report, 0.02 * (k + 1))
        seen.append(core.failsafe)
        glitched |= bool(v.gps.glitch_s[0] > 0.0)
    assert glitched and Failsafe.POSITION_IMPLAUSIBLE in seen


# ------------------------------------------------------------------------ the keys


@pytest.mark.parametrize(
    ("key", "value", "fragment"),
    [
        ("glitch_rate_hz", -0.1, "must be >= 0"),
        ("glitch_rate_hz", 2.0, "must be <= 1"),
        ("glitch_m", 0.0, "must be > 0"),
        ("glitch_m", 5000.0, "must be <= 1000"),
        ("glitch_duration_s", 0.0, "must be > 0"),
        ("glitch_duration_s", 700.0, "must be <= 600"),
        ("glitch_m", "far", "must be a number"),
    ],
)
def test_bad_glitch_keys_name_the_key(key: str, value: object, fragment: str) -> None:
    with pytest.raises(ScenarioError, match=rf"f\.toml: \[gps\] {key}: {fragment}"):
        parse_gps({key: value}, "f.toml")


def test_glitch_keys_read_and_round_trip() -> None:
    from encircle.sim.scenario import scenario_to_dict

    gps = {"glitch_rate_hz": 0.01, "glitch_m": 25.0, "glitch_duration_s": 4.0}
    s = parse_scenario(_doc(**gps))
    assert (s.gps.glitch_rate_hz, s.gps.glitch_m, s.gps.glitch_duration_s) == (0.01, 25.0, 4.0)
    assert parse_scenario(scenario_to_dict(s)).gps == s.gps
    assert GpsConfig().glitch_rate_hz == 0.0  # off by default


def test_cli_bad_glitch_one_line_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    p = tmp_path / "bad.toml"
    p.write_text("[run]\nduration_s = 5.0\n[gps]\nglitch_m = -3.0\n")
    out = tmp_path / "never"
    assert main(["simulate", str(p), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("encircle: error: ") and err.count("\n") == 1
    assert "bad.toml" in err and "[gps] glitch_m: must be > 0" in err
    assert not out.exists()


# ------------------------------------------------------------------------ the heights


@settings(max_examples=60, deadline=None)
@given(
    st.lists(
        st.tuples(
            st.one_of(st.floats(-300.0, 300.0), st.just(math.nan)),
            st.one_of(st.floats(-300.0, 300.0), st.sampled_from([math.nan, math.inf])),
        ),
        min_size=1,
        max_size=12,
    ),
    st.floats(0.1, 50.0),
)
def test_heights_agree_for_n_drones_as_for_one(rows: list[tuple[float, float]], gap: float) -> None:
    est = np.array([r[0] for r in rows])
    gnss = np.array([r[1] for r in rows])
    all_at_once = heights_agree(est, gnss, max_gap_m=gap).tolist()
    assert all_at_once == [
        bool(heights_agree(est[k : k + 1], gnss[k : k + 1], max_gap_m=gap)[0])
        for k in range(len(rows))
    ]
    for (e, g), agree in zip(rows, all_at_once, strict=True):
        if math.isfinite(e) and math.isfinite(g):
            assert agree is (abs(e - g) <= gap)
        elif math.isnan(e) or math.isnan(g):
            assert agree  # nothing to compare


def _drift(world: World, drone: int, metres: float) -> None:
    """Set ``drone``'s baro drift (m, down positive: the baro reads it lower)."""
    g = world.fleet.gps
    row = int(np.flatnonzero(world.fleet.ids == drone)[0])
    drift = g.baro_drift_m.copy()
    drift[row] = metres
    world.fleet = replace(world.fleet, gps=replace(g, baro_drift_m=drift))


def test_a_drifting_baro_holds_the_drone_as_a_core_fed_every_report() -> None:
    # drone 1's baro drifts 30 m up over 10 s (from 12 s), then back over 10 s (from 30 s)
    ramp: dict[float, Callable[[World], None]] = {}
    for k in range(21):
        up, down = -1.5 * k, -30.0 + 1.5 * k
        ramp[12.0 + 0.5 * k] = lambda w, m=up: _drift(w, 1, m)
        ramp[30.0 + 0.5 * k] = lambda w, m=down: _drift(w, 1, m)
    world, inputs = _fly(44.0, ramp)
    events = _events(world)
    hold, gap = world.core_config.height_gap_s, world.core_config.height_gap_m
    assert gap is not None and len(events) == 2, events
    onset, back = (float(e.split()[0]) for e in events)
    assert events[0].endswith("drone 1 failsafe (height_disagreement)")
    assert events[1].endswith("drone 1 failsafe cleared (height_disagreement)")
    # 15 m apart at 17 s (the estimate lags the drift a little), then held for 5 s
    assert 17.0 + hold < onset < 18.5 + hold
    assert 35.0 < back < 36.5  # back under 15 m
    direct, said = _feed(world, inputs)
    assert said == events
    sim = world.cores[1]
    assert direct.phase is sim.phase is Phase.FORMING and direct.failsafe is sim.failsafe is None
    assert world.summary()["collisions"] == 0


def test_a_scenario_with_a_baro_drifting_far_trips_the_height_failsafe() -> None:
    doc = _doc(40.0)
    doc["baro"] = {"drift_m": 100.0, "drift_tau_s": 600.0}  # the key's bound: 35 m at 40 s
    res = World(parse_scenario(doc, origin="t"), record=False).run()
    held = [e for _, e in res.events if e.endswith("failsafe (height_disagreement)")]
    assert held, res.events
    assert res.summary["collisions"] == 0
    # with the check off (no height_gap_m) the same seeded flight has no failsafe
    plain = World(parse_scenario(doc, origin="t"), record=False)
    plain.core_config = replace(plain.core_config, height_gap_m=None)
    for c in plain.cores.values():
        c.config = plain.core_config
    assert not any("failsafe" in e for _, e in plain.run().events)


def test_the_core_holds_on_heights_apart_for_longer_than_height_gap_s() -> None:
    scen = parse_scenario(_doc())
    mission = Mission(scen.reference, scen.shape)
    for config, expect in (
        (CoreConfig(protocol="paper-static", fleet_size=1), True),
        (CoreConfig(protocol="paper-static", fleet_size=1, height_gap_m=None), False),
    ):
        core = DroneCore(mission, config, rng=random.Random(0), now=0.0)

        def report(t: float, gnss_down: float, core: DroneCore = core) -> None:
            p = np.array([0.0, 0.0, -10.0])
            core.on_vehicle(
                VehicleState(t, p, np.zeros(3), np.zeros(3), True, True, gnss_down_m=gnss_down), t
            )

        report(0.0, -10.0)
        core.start(0.0)
        seen = []
        for k in range(1, 120):  # 20 m apart from 1 s to 8 s, together after
            t = 0.1 * k
            report(t, -30.0 if 1.0 <= t < 8.0 else -10.2)
            seen.append((round(t, 1), core.failsafe))
        held = [t for t, f in seen if f is Failsafe.HEIGHT_DISAGREEMENT]
        if expect:
            assert held[0] == 6.1 and held[-1] == 7.9  # 5 s after the first apart fix
        else:
            assert not held
    with pytest.raises(EncircleError, match="height_gap_m"):
        CoreConfig(height_gap_m=0.0)

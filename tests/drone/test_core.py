"""The drone core on a fake clock and an in-memory medium (no sockets, no sleeps)."""

from __future__ import annotations

import math
import random

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from encircle.drone import (
    Broadcast,
    CommandKind,
    CoreConfig,
    DirectAgent,
    DroneCore,
    Failsafe,
    Hold,
    Land,
    Log,
    OperatorCommand,
    Phase,
    Setpoint,
    Takeoff,
    fix_plausible,
)
from encircle.geo import Reference
from encircle.mission import Mission
from encircle.protocol import ClaimMessage, PoseMessage, StateMessage, encode
from encircle.shapes import Pose, builtin
from encircle.sim.loop import ProtocolLoop
from encircle.sim.network import BroadcastMedium, NetworkConfig
from encircle.vehicle.base import VehicleState

REF = Reference(47.3977, 8.5456, 500.0)
MISSION = Mission(REF, builtin("circle", harmonics=4, pose=Pose(scale=10.0)))


def vstate(t: float, pos: tuple[float, float, float], fresh: bool = True) -> VehicleState:
    return VehicleState(t, np.array(pos, float), np.zeros(3), np.zeros(3), True, True, fresh)


def core(**cfg: object) -> DroneCore:
    return DroneCore(MISSION, CoreConfig(**cfg), rng=random.Random(1), now=0.0)  # type: ignore[arg-type]


def airborne(c: DroneCore, t: float = 0.0) -> None:
    """Boot on the ground at (0, 20, 10), start, climb to the take-off height."""
    c.on_vehicle(vstate(t, (0.0, 20.0, 10.0)), t)
    acts = c.start(t)
    assert any(isinstance(a, Takeoff) for a in acts)
    c.on_vehicle(vstate(t + 0.5, (0.0, 20.0, 5.2)), t + 0.5)
    assert c.climbed


def logs(actions: list[object], event: str) -> list[Log]:
    return [a for a in actions if isinstance(a, Log) and a.event == event]


def test_three_cores_allocate_over_a_lossy_medium_on_a_fake_clock() -> None:
    medium = BroadcastMedium(NetworkConfig(loss=0.2, delay_s=(0.001, 0.02)), seed=4)
    loop = ProtocolLoop(medium, respin_s=0.02)
    cores = {
        d: DroneCore(MISSION, CoreConfig(state_period_s=None), rng=random.Random(d), now=0.0)
        for d in range(3)
    }

    def run(actions: list[object], d: int, now: float) -> None:
        for a in actions:
            if isinstance(a, Broadcast):
                medium.broadcast(d, a.payload, now)
        loop.schedule(d, cores[d].next_deadline)

    for d, c in cores.items():
        medium.add_node(d)
        c.on_vehicle(vstate(0.0, (0.0, 3.0 * d, 10.0)), 0.0)
        run(c.start(0.0), d, 0.0)

    def deliver(deliveries: list[object], now: float) -> None:
        for dl in deliveries:
            d = dl.receiver  # type: ignore[attr-defined]
            run(
                cores[d].on_datagram(dl.payload, dl.sender if hasattr(dl, "sender") else None, now),
                d,
                now,
            )  # type: ignore[attr-defined]

    def fire(d: object, now: float) -> float | None:
        assert isinstance(d, int)
        run(cores[d].tick(now), d, now)
        return cores[d].next_deadline

    loop.run_until(20.0, deliver, fire)
    assert sorted(c.slot for c in cores.values()) == [0, 1, 2]  # type: ignore[type-var]
    assert {c.fleet_size for c in cores.values()} == {3}


def test_takeoff_then_forming_once_climbed_and_allocated() -> None:
    c = core(protocol="paper-static", fleet_size=1)
    c.on_vehicle(vstate(0.0, (0.0, 20.0, 10.0)), 0.0)
    c.start(0.0)
    assert c.phase is Phase.TAKEOFF
    ref = c.reference_ned(0.0)
    assert ref is not None and np.allclose(ref, [0.0, 20.0, 5.0])  # straight up 5 m
    for t in np.arange(0.1, 5.0, 0.1):
        c.tick(float(t))
    c.on_vehicle(vstate(5.0, (0.0, 20.0, 5.3)), 5.0)
    assert c.phase is Phase.FORMING and c.slot == 0
    tgt = c.target_ned(5.0)
    assert tgt is not None and np.allclose(tgt, [10.0, 0.0, 0.0], atol=1e-9)
    acts = c.control(5.0, 0.1)
    assert len(acts) == 1 and isinstance(acts[0], Setpoint)


def test_stale_position_holds_once_and_lands_after_the_bound() -> None:
    c = core(protocol="paper-static", fleet_size=1, position_timeout_s=1.0, failsafe_land_s=20.0)
    airborne(c)
    c.tick(0.6)
    assert c.phase is Phase.FORMING
    out: list[object] = []
    for t in np.arange(0.7, 3.0, 0.1):  # no fix after t = 0.5
        out += c.tick(float(t))
    assert c.phase is Phase.FAILSAFE and c.failsafe is Failsafe.POSITION_STALE
    assert sum(isinstance(a, Hold) for a in out) == 1  # decided and logged once
    assert len(logs(out, "failsafe")) == 1
    assert c.control(3.0, 0.1) == []  # never steers on extrapolation
    # a fix comes back: resume
    c.on_vehicle(vstate(3.0, (0.0, 20.0, 5.0)), 3.0)
    assert c.phase is Phase.FORMING and c.failsafe is None
    # it stops again and stays stopped: land after failsafe_land_s
    out = []
    for t in np.arange(3.1, 30.0, 0.1):
        out += c.tick(float(t))
    assert any(isinstance(a, Land) for a in out) and c.phase is Phase.LANDING
    assert c.stop_reason == Failsafe.POSITION_STALE.value


@pytest.mark.parametrize(
    "bad",
    [(1e7, 0.0, 0.0), (math.nan, 0.0, 0.0), (math.inf, 1.0, 1.0), (40.0, 20.0, 5.0)],
)
def test_implausible_fix_is_refused_and_holds(bad: tuple[float, float, float]) -> None:
    c = core(protocol="paper-static", fleet_size=1)
    airborne(c)
    c.tick(0.6)
    before = c.position_ned.copy()  # type: ignore[union-attr]
    out = c.on_vehicle(vstate(0.7, bad), 0.7)  # 40 m in 0.2 s is beyond 25 m/s
    assert c.failsafe is Failsafe.POSITION_IMPLAUSIBLE and c.phase is Phase.FAILSAFE
    assert any(isinstance(a, Hold) for a in out)
    assert np.array_equal(c.position_ned, before)  # the bad fix was not adopted


@settings(max_examples=60, deadline=None)
@given(
    st.lists(st.floats(allow_nan=True, allow_infinity=True, width=64), min_size=3, max_size=3),
    st.floats(0.0, 10.0),
)
def test_fix_plausible_never_accepts_non_finite_or_too_far(xyz: list[float], dt: float) -> None:
    p = np.array([xyz])
    ok = fix_plausible(p, np.zeros((1, 3)), np.array([dt]), max_speed_ms=20.0)[0]
    if ok:
        assert np.all(np.isfinite(p)) and np.linalg.norm(p) <= 20.0 * dt + 2.0 + 1e-9


def test_isolation_hold_then_land() -> None:
    c = core(protocol="paper-static", fleet_size=2, neighbour_timeout_s=1.0, isolation_hold_s=2.0)
    airborne(c)
    msg = encode(StateMessage((0.0, -10.0, -2.0), (0.0, 0.0, 0.0), 1, 2))
    out: list[object] = []
    for k in range(10):
        t = 0.6 + 0.1 * k
        out += c.on_datagram(msg, b"peer", t)
        c.on_vehicle(vstate(t, (0.0, 20.0, 5.0)), t)
        out += c.tick(t)
    assert len(c.live_neighbours(1.5)) == 1
    for k in range(60):
        t = 1.6 + 0.1 * k
        c.on_vehicle(vstate(t, (0.0, 20.0, 5.0)), t)
        out += c.tick(t)
    assert len(logs(out, "isolated_hold")) == 1
    assert c.stop_reason == Failsafe.ISOLATED.value and any(isinstance(a, Land) for a in out)


def test_pose_epochs_and_commands() -> None:
    c = core(protocol="paper-static", fleet_size=4)
    airborne(c)
    c.agent = DirectAgent(0, 4)  # slot 0 of 4, handed over
    c.refresh(1.0)
    assert c.phase is Phase.FORMING
    t0 = c.target_ned(1.0)
    assert t0 is not None
    new_ref = REF.offset(30.0, 0.0)
    msg = PoseMessage(
        2, 10.0, math.pi / 2, (1.0, 0.0, 0.0), 0.0, new_ref.lat_deg, new_ref.lon_deg, new_ref.alt_m
    )
    c.on_datagram(encode(msg), b"op", 1.0)
    assert c.epoch == 2
    t1 = c.target_ned(1.0)
    assert t1 is not None and np.allclose(t1, [40.0, 0.0, 0.0], atol=1e-3)  # C moved 30 m north
    older = PoseMessage(1, 20.0, 0.0, (1.0, 0.0, 0.0), 0.0, REF.lat_deg, REF.lon_deg, REF.alt_m)
    c.on_datagram(encode(older), b"op", 1.1)
    assert c.epoch == 2 and c.shape.pose.scale == 10.0
    # border following moves the slot's bearing at the given rate
    c.on_command(OperatorCommand(CommandKind.FOLLOW, rate_rad_s=math.radians(2.0)), 2.0)
    assert c.phase is Phase.FOLLOWING
    assert math.isclose(c.bearing_offset_rad(12.0), math.radians(20.0))
    c.on_command(OperatorCommand(CommandKind.HOLD), 12.0)
    assert c.phase is Phase.HOLDING
    c.on_command(OperatorCommand(CommandKind.RESUME), 13.0)
    assert c.phase is Phase.FOLLOWING
    out = c.on_command(OperatorCommand(CommandKind.LAND), 14.0)
    assert any(isinstance(a, Land) for a in out) and c.phase is Phase.LANDING
    assert any(isinstance(a, Broadcast) for a in out) or c.agent is not None


def test_a_skewed_clock_never_takes_off_and_holds_in_the_air() -> None:
    from encircle.drone import LinkHealth

    c = core(protocol="paper-static", fleet_size=1)
    c.on_vehicle(vstate(0.0, (0.0, 20.0, 10.0)), 0.0)
    c.on_link_health(LinkHealth(clock_offset_s=-30.0, clock_skewed=True), 0.0)
    why = c.start_refusal()
    assert why is not None and "+30.0 s" in why
    out = c.start(0.0)
    assert c.phase is Phase.GROUND and c.agent is None  # no slot taken, no take-off
    assert not any(isinstance(a, Takeoff) for a in out)
    # fixed: it may start; skewed again in the air: hold, log once, resume when fixed
    c.on_link_health(LinkHealth(), 1.0)
    assert c.start_refusal() is None
    airborne(c, 1.0)
    c.tick(2.0)
    assert c.phase is Phase.FORMING
    out = c.on_link_health(LinkHealth(-30.0, True), 3.0)
    out += c.on_link_health(LinkHealth(-30.0, True), 4.0)
    assert c.phase is Phase.HOLDING and len(logs(out, "failsafe")) == 1
    c.on_link_health(LinkHealth(0.0, False), 5.0)
    assert c.phase is Phase.FORMING


def test_another_fleet_is_reported_and_refuses_take_off() -> None:
    from encircle.drone import LinkHealth

    c = core(protocol="paper-static", fleet_size=1)
    c.on_vehicle(vstate(0.0, (0.0, 20.0, 10.0)), 0.0)
    out = c.on_link_health(LinkHealth(foreign_fleets=("a1b2c3d4",)), 0.0)
    assert len(logs(out, "foreign_fleet")) == 1
    assert "a1b2c3d4" in (c.start_refusal() or "")
    # in the air (another drone of ours): logged once, the formation is kept
    d = core(protocol="paper-static", fleet_size=1)
    airborne(d)
    d.tick(1.0)
    out = d.on_link_health(LinkHealth(foreign_fleets=("a1b2c3d4",)), 1.0)
    out += d.on_link_health(LinkHealth(foreign_fleets=("a1b2c3d4",)), 2.0)
    assert len(logs(out, "foreign_fleet")) == 1 and d.phase is Phase.FORMING


def test_signed_operator_commands_and_a_chunked_mission_update() -> None:
    from encircle.mission import dumps_mission
    from encircle.protocol.commands import mission_chunks
    from encircle.protocol.messages import CommandKind as Wire
    from encircle.protocol.messages import CommandMessage, decode

    c = core(protocol="paper-static", fleet_size=1)
    airborne(c)
    c.tick(1.0)
    c.wall_offset_s = 1000.0  # the host's wall clock = now + 1000 s
    hold = encode(CommandMessage(5, Wire.HOLD, issued_at_s=1001.0))
    c.on_datagram(hold, b"op", 1.0)
    assert c.phase is Phase.HOLDING
    c.on_datagram(encode(CommandMessage(5, Wire.RESUME, 1001.5)), b"op", 1.5)
    assert c.phase is Phase.HOLDING  # same epoch: not obeyed twice
    c.on_datagram(encode(CommandMessage(6, Wire.RESUME, 900.0)), b"op", 2.0)
    assert c.phase is Phase.HOLDING  # issued 102 s ago: a held-back copy, void
    c.on_datagram(encode(CommandMessage(7, Wire.RESUME, 1002.0)), b"op", 2.0)
    assert c.phase is Phase.FORMING
    # a whole new mission, chunked: adopted once complete, in the same frame
    new = Mission(REF.offset(0.0, 50.0), builtin("pear", harmonics=8, pose=Pose(scale=12.0)))
    chunks = mission_chunks(dumps_mission(new), epoch=3)
    for ch in reversed(chunks):  # any order
        c.on_datagram(encode(ch), b"op", 3.0)
    assert c.epoch == 3 and np.allclose(c.centre_ned, [0.0, 50.0, 0.0], atol=1e-3)
    t = c.target_ned(3.0)
    expected = float(new.shape.distance([0.0])[0])  # slot 0 of 1: bearing 0 of the new shape
    assert t is not None and abs(float(np.linalg.norm(t - c.centre_ned)) - expected) < 1e-9
    # the state broadcast tells the station the epoch and the phase
    st = decode(encode(c.state_message()))
    assert st.mission_epoch == 3 and st.phase.name == "FORMING"  # type: ignore[union-attr]


def test_failsafe_checks_stay_on_their_grid_when_ticked_late() -> None:
    """A host that ticks late (a loaded event loop) does not drift the fail-safe checks
    off the state broadcasts' instants: both stay on start + k x 0.1 s."""
    c = core(protocol="paper-static", fleet_size=1)
    start = 100.0
    c.on_vehicle(vstate(start, (0.0, 20.0, 10.0)), start)
    c.start(start)
    for _ in range(40):
        deadline = c.next_deadline
        assert deadline is not None
        t = deadline + 0.003  # every tick 3 ms late
        c.on_vehicle(vstate(t, (0.0, 20.0, 10.0)), t)
        c.tick(t)
    assert c._next_check is not None and c._next_state is not None
    k_check = (c._next_check - start) / 0.1
    k_state = (c._next_state - start) / 0.1
    assert abs(k_check - round(k_check)) < 1e-6
    assert abs(k_state - round(k_state)) < 1e-6


@pytest.mark.parametrize("cap_s", [0.0, 0.5])
def test_neighbours_are_avoided_where_their_last_state_says_they_are_now(
    monkeypatch: pytest.MonkeyPatch, cap_s: float
) -> None:
    """A neighbour's state heard ``a`` s ago is avoided at ``p + v · min(a, cap)`` (the
    same :func:`extrapolated` the simulator's heard rows use); a BEAT-like datagram in
    between (any other datagram of that peer) does not reset the state's age."""
    import encircle.drone.core as core_module
    from encircle.control import ControllerConfig
    from encircle.control.config import AvoidanceConfig

    controller = ControllerConfig(avoidance=AvoidanceConfig(extrapolate_max_s=cap_s))
    c = core(protocol="paper-static", fleet_size=1, controller=controller)
    airborne(c)
    p, v = (3.0, 4.0, -5.0), (1.0, -2.0, 0.5)
    c.on_datagram(encode(StateMessage(p, v, None, None)), "peer", 1.0)
    c.on_datagram(encode(ClaimMessage(7, 0, 1, 0.0)), "peer", 1.2)  # heard, no new state
    assert c.neighbours["peer"].heard_s == 1.2 and c.neighbours["peer"].state_s == 1.0
    seen: list[np.ndarray] = []
    real = core_module.formation_step

    def spy(*args: object, **kwargs: object) -> object:
        seen.append(np.array(args[1]))  # positions (1 + K, 3)
        return real(*args, **kwargs)  # type: ignore[arg-type]

    monkeypatch.setattr(core_module, "formation_step", spy)
    for t, age in ((1.3, 0.3), (2.5, 1.5)):
        c.on_vehicle(vstate(t, (0.0, 20.0, 5.0)), t)
        assert c.control(t, 0.1)
        want = np.array(p) + np.array(v) * min(age, cap_s)
        np.testing.assert_allclose(seen[-1][1], want, rtol=0, atol=1e-12)


def test_every_failsafe_reason_has_its_own_wire_code() -> None:
    """The state message names each of the core's failsafes (the station shows it): none
    goes out as OTHER."""
    from encircle.drone.phase import Failsafe as Reason
    from encircle.protocol.messages import Failsafe as WireFailsafe

    for reason in Reason:
        code = WireFailsafe.__members__.get(reason.value.upper())
        assert code is not None and code is not WireFailsafe.OTHER, reason


def test_last_fix_without_a_finite_position_changes_nothing() -> None:
    """The simulator hands its record of a drone's last accepted fix, NaN before any:
    such a record leaves the core as it was (a replay of the tap does the same)."""
    c = core(protocol="paper-static", fleet_size=1)
    c.on_vehicle(vstate(10.0, (0.0, 20.0, 10.0)), 10.0)
    before = (c.position_ned.copy(), c.position_s, c.height_gap_since)  # type: ignore[union-attr]
    c.last_fix(np.full(3, np.nan), 11.0, 5.0)
    assert np.array_equal(c.position_ned, before[0]) and c.position_s == before[1]  # type: ignore[arg-type]
    assert c.height_gap_since == before[2]
    c.last_fix(np.array([1.0, 2.0, 3.0]), 12.0, None)
    assert np.array_equal(c.position_ned, [1.0, 2.0, 3.0]) and c.position_s == 12.0  # type: ignore[arg-type]

"""The battery hand-over decided by the drone cores themselves, on a fake clock.

A lossless in-memory group (every broadcast reaches every other core at once, with its
sender id) and "perfect" vehicles that fly towards the core's reference at up to 10 m/s:
no World, no sockets, no sleeps.
"""

from __future__ import annotations

import random

import numpy as np

from encircle.drone import Broadcast, CoreConfig, DroneCore, Log, Phase
from encircle.drone.core import (
    HAND_OVER_COPIES,
    RELIEF_ABOVE_M,
    RELIEF_GONE_S,
    RELIEF_PATIENCE_S,
    RELIEF_SETTLE_S,
    Relief,
    ReliefStatus,
)
from encircle.geo import Reference
from encircle.mission import Mission
from encircle.protocol import StateMessage, decode, encode
from encircle.protocol.messages import FlightPhase, LeaveMessage
from encircle.shapes import Pose, builtin
from encircle.vehicle.base import VehicleState

MISSION = Mission(
    Reference(47.3977, 8.5456, 500.0), builtin("circle", harmonics=4, pose=Pose(scale=15.0))
)
DT = 0.1
SPEED_MS = 10.0


class Group:
    """Cores on a lossless group, their vehicles and a fake clock."""

    def __init__(self, swap_pct: float = 35.0) -> None:
        self.cfg = CoreConfig(swap_pct=swap_pct, reserve_pct=20.0, min_height_m=None)
        self.cores: dict[int, DroneCore] = {}
        self.pos: dict[int, np.ndarray] = {}
        self.battery: dict[int, float] = {}
        self.logs: dict[int, list[Log]] = {}
        self.silent: set[int] = set()  # crashed: neither heard nor ticked
        self.t = 0.0

    def add(self, d: int, pct: float, at: tuple[float, float, float], relief: bool = False) -> None:
        c = DroneCore(MISSION, self.cfg, rng=random.Random(d), now=self.t)
        self.cores[d], self.pos[d], self.battery[d], self.logs[d] = c, np.array(at), pct, []
        self.do(d, c.on_vehicle(self.vehicle(d), self.t))
        self.do(d, c.start(self.t))
        if relief:
            self.do(d, c.relieve(self.t))

    def vehicle(self, d: int) -> VehicleState:
        p = self.pos[d].copy()
        return VehicleState(
            self.t, p, np.zeros(3), np.zeros(3), True, True, True, battery_pct=self.battery[d]
        )

    def do(self, d: int, actions: list[object]) -> None:
        for a in actions:
            if isinstance(a, Log):
                self.logs[d].append(a)
            elif isinstance(a, Broadcast) and d not in self.silent:
                for o, c in self.cores.items():
                    if o != d and o not in self.silent:
                        self.do(o, c.on_datagram(a.payload, d, self.t))

    def step(self) -> None:
        self.t = round(self.t + DT, 9)
        for d, c in self.cores.items():
            if d in self.silent:
                continue
            ref = c.reference_ned(self.t)
            if ref is not None:  # fly towards the reference
                gap = ref - self.pos[d]
                dist = float(np.linalg.norm(gap))
                self.pos[d] = (
                    ref.copy()
                    if dist <= SPEED_MS * DT
                    else self.pos[d] + gap / dist * SPEED_MS * DT
                )
            self.do(d, c.on_vehicle(self.vehicle(d), self.t))
            self.do(d, c.tick(self.t))

    def run(self, seconds: float) -> None:
        for _ in range(round(seconds / DT)):
            self.step()

    def events(self, d: int, name: str) -> list[Log]:
        return [g for g in self.logs[d] if g.event == name]


def formed(g: Group) -> None:
    g.add(0, 60.0, (0.0, 20.0, 10.0))
    g.add(1, 30.0, (0.0, 24.0, 10.0))  # the only one at or below the 35 % swap charge
    g.add(2, 90.0, (0.0, 28.0, 10.0))
    g.run(15.0)
    assert sorted(g.cores[d].slot for d in range(3)) == [0, 1, 2]  # type: ignore[type-var]
    assert all(g.cores[d].phase is Phase.FORMING for d in range(3))


def arrived_relief(g: Group) -> tuple[DroneCore, Relief]:
    """Send relief 3 up (from (0, 40, 10)) and step until it has arrived at its relief
    point; it relieves drone 1, which has not handed over yet."""
    g.add(3, 100.0, (0.0, 40.0, 10.0), relief=True)
    relief = g.cores[3]
    while relief.relief is None or not relief.relief.arrived:
        g.step()
    duty = relief.relief
    assert duty.sender == 1 and not g.events(1, "hand_over")
    return relief, duty


def test_a_relief_takes_the_slot_of_the_drone_at_its_swap_charge_and_nobody_else_moves() -> None:
    g = Group()
    formed(g)
    before = {d: (g.cores[d].slot, g.cores[d].fleet_size) for d in range(3)}
    g.add(3, 100.0, (0.0, 40.0, 10.0), relief=True)
    relief = g.cores[3]
    g.run(3.0)
    assert relief.slot is None and relief.phase is Phase.HOLDING  # climbed, waits unallocated
    assert relief.relief is not None and relief.relief.sender == 1  # its own choice
    target = g.cores[1].target_ned(g.t)
    assert target is not None and relief.hold_point_ned is not None
    np.testing.assert_allclose(relief.hold_point_ned, target - [0.0, 0.0, RELIEF_ABOVE_M])
    g.run(10.0)
    assert g.events(1, "hand_over") and g.cores[1].stop_reason == "battery_swap"
    assert g.cores[1].phase is Phase.RETURNING
    assert g.events(3, "take_over") and relief.relief.status is ReliefStatus.TOOK_OVER
    assert (relief.slot, relief.fleet_size) == before[1]
    assert {d: (g.cores[d].slot, g.cores[d].fleet_size) for d in (0, 2)} == {
        d: before[d] for d in (0, 2)
    }
    assert relief.phase is Phase.FORMING
    assert not g.events(0, "hand_over") and not g.events(2, "hand_over")
    g.run(5.0)  # the relief flies down into the slot
    target = relief.target_ned(g.t)
    assert target is not None and float(np.linalg.norm(g.pos[3] - target)) < 0.5


def test_the_hand_over_leave_goes_out_four_times() -> None:
    g = Group()
    formed(g)
    c = g.cores[1]
    sent: list[object] = list(c.hand_over(g.t))
    for _ in range(10):
        g.t = round(g.t + DT, 9)
        sent += c.tick(g.t)
    leaves = [decode(a.payload) for a in sent if isinstance(a, Broadcast)]
    leaves = [m for m in leaves if isinstance(m, LeaveMessage)]
    assert len(leaves) == 1 + HAND_OVER_COPIES and len(set(leaves)) == 1


def relief_state(
    pos: tuple[float, float, float], vel: tuple[float, float, float] = (0.0, 0.0, 0.0)
) -> bytes:
    return encode(StateMessage(pos, vel, None, None, 0, FlightPhase.HOLDING, battery_pct=100))


def test_the_tired_drone_hands_over_only_to_a_relief_holding_still_at_its_point() -> None:
    g = Group()
    formed(g)
    c = g.cores[1]
    target = c.target_ned(g.t)
    assert target is not None
    point = target - np.array([0.0, 0.0, RELIEF_ABOVE_M])
    p = tuple(float(v) for v in point)
    off = (p[0] + 2.0, p[1], p[2])
    assert c.on_datagram(relief_state(off), "r", g.t) == []  # 2 m away
    assert c.on_datagram(relief_state(p, (3.0, 0.0, 0.0)), "r", g.t) == []  # passing by
    other = g.cores[0]  # above its swap charge
    t0 = other.target_ned(g.t)
    assert t0 is not None
    p0 = tuple(float(v) for v in t0 - np.array([0.0, 0.0, RELIEF_ABOVE_M]))
    assert other.on_datagram(relief_state(p0), "r", g.t) == []
    out = c.on_datagram(relief_state(p), "r", g.t)
    assert [a.event for a in out if isinstance(a, Log)][:1] == ["hand_over"]
    assert c.phase is Phase.RETURNING


def test_no_hand_over_on_a_slot_just_given_by_a_re_spacing() -> None:
    g = Group()
    formed(g)
    c = g.cores[1]
    other = g.cores[2]
    assert other.agent is not None and other.slot is not None
    seq, token = other.agent.view[other.slot]  # type: ignore[attr-defined]
    c.on_datagram(encode(LeaveMessage(token, seq, 0)), 2, g.t)  # drone 2 left
    assert c.fleet_size == 2  # its allocation just changed
    target = c.target_ned(g.t)
    assert target is not None
    p = tuple(float(v) for v in target - np.array([0.0, 0.0, RELIEF_ABOVE_M]))
    assert c.on_datagram(relief_state(p), "r", g.t + RELIEF_SETTLE_S - 0.1) == []
    later = g.t + RELIEF_SETTLE_S + 0.1
    assert logs_of(c.on_datagram(relief_state(p), "r", later)) == ["hand_over", "leave"]


def logs_of(actions: list[object]) -> list[str]:
    return [a.event for a in actions if isinstance(a, Log) and a.event in ("hand_over", "leave")]


def test_a_relief_joins_when_its_drone_vanishes_without_a_leave() -> None:
    g = Group()
    formed(g)
    relief, _ = arrived_relief(g)  # nearly there
    g.silent.add(1)  # crashed: silent, no LEAVE
    g.run(RELIEF_GONE_S + 0.5)
    assert relief.relief is not None and relief.relief.status is ReliefStatus.JOINED
    assert [e.fields["reason"] for e in g.events(3, "relief_joins")] == ["relieved_drone_gone"]
    assert relief.phase is Phase.FORMING and relief.slot is not None


def test_a_relief_with_nobody_to_relieve_joins_after_its_patience() -> None:
    g = Group(swap_pct=25.0)  # nobody is at or below 25 %
    formed(g)
    g.add(3, 100.0, (0.0, 40.0, 10.0), relief=True)
    g.run(RELIEF_PATIENCE_S)
    relief = g.cores[3]
    assert relief.slot is None and relief.phase is Phase.HOLDING
    g.run(2.0)
    assert [e.fields["reason"] for e in g.events(3, "relief_joins")] == ["nobody_to_relieve"]
    g.run(3.0)
    assert relief.slot == 3 and {g.cores[d].fleet_size for d in range(4)} == {4}


def test_two_reliefs_share_two_tired_drones_out() -> None:
    g = Group(swap_pct=65.0)  # drones 0 (60 %) and 1 (30 %) are both tired
    formed(g)
    g.add(3, 100.0, (0.0, 40.0, 10.0), relief=True)
    g.add(4, 100.0, (0.0, 44.0, 10.0), relief=True)
    g.run(2.0)
    chosen = {g.cores[d].relief.sender for d in (3, 4)}  # type: ignore[union-attr]
    assert chosen == {0, 1}
    g.run(15.0)
    assert {d for d in (0, 1, 2) if g.events(d, "hand_over")} == {0, 1}
    assert all(g.cores[d].relief.status is ReliefStatus.TOOK_OVER for d in (3, 4))  # type: ignore[union-attr]
    assert sorted(g.cores[d].slot for d in (2, 3, 4)) == [0, 1, 2]  # type: ignore[type-var]
    assert {g.cores[d].fleet_size for d in (2, 3, 4)} == {3}


def test_a_leave_it_cannot_tie_is_its_members_when_the_member_falls_silent_with_it() -> None:
    g = Group()
    formed(g)
    relief, duty = arrived_relief(g)
    # a LEAVE of a key the relief's view does not hold, from an unknown sender: member 1
    # keeps broadcasting, so it is somebody else's
    relief.on_datagram(encode(LeaveMessage(12345, 0, 0)), "x", g.t)
    assert duty.pending is not None
    g.battery[1] = 60.0  # (member 1 must not hand over meanwhile)
    g.run(0.5)
    assert duty.status is ReliefStatus.WAITING and duty.pending is None
    # now one that comes as member 1 falls silent (its LEAVE seen as an unknown key)
    g.silent.add(1)
    relief.on_datagram(encode(LeaveMessage(777, 0, 0)), "y", g.t)
    g.run(0.5)
    assert duty.status is ReliefStatus.TOOK_OVER and g.events(3, "take_over")
    assert relief.agent is not None and relief.agent.token == 778  # type: ignore[attr-defined]


def test_once_there_a_relief_waits_for_its_members_late_leave() -> None:
    g = Group(swap_pct=65.0)  # drone 0 (60 %) is tired too: the relief could go there
    formed(g)
    g.battery[0] = 70.0  # ... but not yet: the relief goes to drone 1 (30 %)
    relief, duty = arrived_relief(g)
    member = g.cores[1]
    assert member.agent is not None and member.slot is not None
    seq, token = member.agent.view[member.slot]  # type: ignore[attr-defined]
    g.battery[0] = 60.0
    g.silent.add(1)  # its states stop; its first LEAVE copies are lost
    g.run(1.0)
    assert duty.sender == 1 and duty.status is ReliefStatus.WAITING  # no other choice
    out = relief.on_datagram(encode(LeaveMessage(token, seq, 0)), 1, g.t)  # a late copy
    assert duty.status is ReliefStatus.TOOK_OVER and any(
        isinstance(a, Log) and a.event == "take_over" for a in out
    )

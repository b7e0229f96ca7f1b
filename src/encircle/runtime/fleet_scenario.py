"""One scenario file, real processes: ``encircle fleet --scenario`` (the second host).

:func:`run_scenario` flies an :class:`~encircle.sim.scenario.Scenario` (the file
``encircle simulate`` runs) with a :class:`~encircle.runtime.fleet.Fleet`: one simulated
MAVLink copter (``encircle vehicle-sim``) and one ``encircle agent`` per drone, talking
only over signed UDP multicast on loopback.

What a scenario becomes on real processes:

* the shape, its pose and the reference point C: a mission file written in the work
  directory (:func:`encircle.mission.save_mission`), read by every agent;
* the fleet: ``[fleet] drones`` copters at :func:`encircle.sim.takeoff.takeoff_positions`
  (the simulator's layout), their ground ``ground_below_m`` below C; ``protocol`` is the
  agents' ``--protocol``; the agents climb to the simulator's take-off height;
* ``[protocol]``: each key is every agent's ``--protocol-option KEY=VALUE`` (the
  protocol's parameters, checked by the same table as the simulator's);
* ``leave``: SIGTERM to the agent (an announced departure: LEAVE, then it lands; its
  copter is stopped once it is on the ground); ``leave`` with ``silent = true``: SIGKILL
  to the agent *and* its copter (a crash: gone from the air and the network at once);
  the drones are ``drones = [...]`` or, without it, chosen with the run's seed;
* ``join``: new copters + agents at the next take-off positions of the layout;
* ``pose``: a signed :class:`~encircle.protocol.PoseMessage` sent into the group as an
  operator would, five times 0.5 s apart (as the simulator's operator node does);
* ``obstacle`` at ``t_s = 0``: ``--obstacle N,E,D,R`` of every agent; ``follow``:
  ``--follow-at-s T --follow-rate-deg-s R`` of that drone's agent, ``T`` counted from the
  agent's take-off (the agents take their obstacles and following at launch).

* ``[battery]`` and ``[spares]``: every copter flies the scenario's pack (capacity and
  charge, the first take-off's seeded spread included) and every agent its reserve
  (``--reserve-pct``): at the reserve it leaves, returns and lands; a spare then takes off
  into the vacated slot (a landed drone is not recharged here: each spare flies once).
  With ``swap_pct`` (above the reserve) every agent gets ``--swap-pct`` and a member whose
  copter reports that charge sends a spare up as its relief (``--relief``): the hand-over
  of the drone core (:meth:`encircle.drone.DroneCore.relieve`), decided by the relief and
  the tired drone from each other's state broadcasts: the tired drone announces its
  LEAVE, returns and lands, the relief takes its slot and no other drone changes slot.
  The launcher counts the tired drone out of the formation at its LEAVE and the relief in
  once its broadcasts carry a slot; ``extra.hand_overs`` counts the reliefs'
  ``take_over`` log events.  A drone at its reserve without a relief there leaves as
  above (its relief, if one is up, then takes over its slot at that LEAVE);
* ``[wind]``, ``[gps]`` and ``[baro]``: every copter's ``--air`` file (the scenario file
  itself when given, else those tables written to ``air.toml``), read by the same reader
  as the simulator's (:func:`encircle.vehicle.air.parse_air`).

What cannot run on real processes is refused with one line (:func:`check_runnable`):
network loss/delay/duplication/reordering (loopback multicast has its own), avoidance
settings (the agents have no such knob), an obstacle appearing after ``t_s = 0``, two
``follow`` events for one drone, a protocol that needs the fleet size in advance, more
than 64 drones.  ``[run] control_hz`` is the agents' control rate, as in the
simulator; ``dt_s`` and ``log_rate_hz`` are simulator settings and are ignored.

Metrics: the launcher samples every copter's *true* state (the model, no GPS noise) at
``sample_hz`` through its status file (SIGUSR1), and each drone's slot and fleet size
from the signed state broadcasts it observes.  From these samples it computes the same
summary keys as ``encircle simulate`` with the functions of :mod:`encircle.sim.metrics`:
formation error against :func:`encircle.shapes.targets.slot_targets` (with the agents'
2 m floor above the take-off ground; a border-following drone is measured by its
distance to the shape's curve, as its bearing offset is its own), spacing error
(followers excluded), minimum separation and collisions (pairs closer than
``[avoidance] safety_radius_m``) over every copter in the air or still in the fleet.
Scenario time 0 is the launch, so times include each process's start-up (a few seconds
before the first take-off).
"""

from __future__ import annotations

import contextlib
import csv
import json
import math
import random
import signal
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from encircle.errors import ScenarioError
from encircle.geo import Reference, geodetic_to_ned
from encircle.limits import MAX_SEED
from encircle.mission import Mission, save_mission
from encircle.protocol import PROTOCOLS
from encircle.runtime import proto
from encircle.runtime.fleet import Fleet, FleetConfig, FleetError
from encircle.shapes import AnyShape
from encircle.shapes.targets import slot_targets
from encircle.sim.metrics import (
    FormationWindow,
    close_pairs,
    distance_to_curve,
    planar_bearings,
    slots_distinct,
    spacing_error,
)
from encircle.sim.scenario import Event, NetworkSpec, Scenario, runs_event

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

#: The agents never fly lower than this above their take-off ground (AgentConfig.min_height_m).
AGENT_MIN_HEIGHT_M = 2.0
#: A broadcast older than this (s) no longer tells a drone's slot.
STATE_FRESH_S = 1.5
#: Pose messages: repeated this many times, this far apart (s), like the simulator's operator.
POSE_REPEATS, POSE_REPEAT_S = 5, 0.5
MAX_DRONES = 64


def check_runnable(scenario: Scenario) -> None:
    """Raise :class:`ScenarioError` (one line) if ``scenario`` cannot run on real processes."""
    name = scenario.name
    if scenario.network != NetworkSpec():
        raise ScenarioError(
            f"{name}: [network] loss/delay/duplicate/reorder cannot be applied to real "
            "processes (loopback multicast has its own); remove the [network] table"
        )
    from encircle.control.config import AvoidanceConfig

    if scenario.avoidance != AvoidanceConfig():
        raise ScenarioError(
            f"{name}: [avoidance] settings cannot be passed to the agents (they fly the "
            "default avoidance); remove the [avoidance] table"
        )
    protocol = scenario.fleet.protocol
    if protocol is not None and PROTOCOLS[protocol].needs_fleet_size:
        raise ScenarioError(
            f"{name}: [fleet] protocol = {protocol!r} needs the fleet size in advance; the "
            "agents discover it: use a dynamic protocol"
        )
    total = scenario.fleet.drones + sum(e.count for e in scenario.events if e.kind == "join")
    if total > MAX_DRONES:
        raise ScenarioError(
            f"{name}: {total} drones launched in all; real processes run at most {MAX_DRONES}"
        )
    followers: set[int] = set()
    for ev in scenario.events:
        if not runs_event(scenario, ev):
            continue
        if ev.kind == "obstacle" and ev.t_s > 0.0:
            raise ScenarioError(
                f"{name}: obstacle at t_s = {ev.t_s:g}: the agents take their obstacles at "
                "launch; give obstacles at t_s = 0"
            )
        if ev.kind == "follow":
            if ev.drone in followers:
                raise ScenarioError(
                    f"{name}: drone {ev.drone} has two follow events; an agent takes one "
                    "(--follow-at-s) at launch"
                )
            followers.add(ev.drone)


def _climb_m(scenario: Scenario) -> float:
    """The take-off height of the simulator's drone cores (World.core_config)."""
    return min(5.0, max(scenario.fleet.ground_below_m, 2.0))


@dataclass
class Sample:
    """One metrics sample: time (s since launch) and per-drone rows."""

    time_s: float
    drones: IntArray  # (M,) drone ids in the fleet (agent running)
    positions_ned: FloatArray  # (M, 3) true positions, m NED relative to C
    slots: IntArray  # (M,) -1 unknown
    sizes: IntArray  # (M,) -1 unknown
    errors_m: FloatArray  # (M,) formation error (inf unknown)
    airborne_ids: IntArray  # (K,) every copter in the air or in the fleet
    airborne_ned: FloatArray  # (K, 3)


@dataclass
class ScenarioRun:
    """The outcome of :func:`run_scenario`: the summary and every sample."""

    summary: dict[str, Any]
    samples: list[Sample] = field(default_factory=list)
    events: list[tuple[float, str]] = field(default_factory=list)
    workdir: Path | None = None
    shape: AnyShape | None = None  # the final posed shape
    centre_ned: FloatArray = field(default_factory=lambda: np.zeros(3))


class _Runner:
    def __init__(
        self, scenario: Scenario, fleet: Fleet, sample_hz: float, air_file: str | None = None
    ) -> None:
        self.sc = scenario
        self.fleet = fleet
        self.sim_args: tuple[str, ...] = ("--air", air_file) if air_file is not None else ()
        self.sample_dt = 1.0 / sample_hz
        self.rng = random.Random(scenario.run.seed)
        self.shape = scenario.shape
        self.centre = np.zeros(3)
        self.epoch = 0
        self.pose_queue: list[tuple[float, proto.PoseMessage]] = []
        self.launched_at: dict[int, float] = {}
        self.in_fleet: set[int] = set()
        self.leaving: set[int] = set()
        self.following: set[int] = set()
        self.follow_events = {e.drone: e for e in scenario.events if e.kind == "follow"}
        self.obstacles = [e for e in scenario.events if e.kind == "obstacle" and e.t_s <= 0.0]
        self.window = FormationWindow(10.0)
        self.min_separation = math.inf
        self.closest: tuple[float, int, int] | None = None  # (time s, drone, drone)
        self.collisions: set[tuple[int, int]] = set()
        self.formation_time: float | None = None
        self.samples: list[Sample] = []
        self.event_log: list[tuple[float, str]] = []
        self.unexpected_exits: list[int] = []
        self.nonce_of: dict[bytes, int] = {}
        self.t0 = time.monotonic()
        self.floor_m = scenario.fleet.ground_below_m - AGENT_MIN_HEIGHT_M
        energy = scenario.energy
        self.spares_left = energy.spares if energy is not None else 0
        self.swaps = 0
        self.swap_pct = energy.swap_pct if energy is not None else None
        if energy is not None and self.swap_pct is not None and self.swap_pct <= energy.reserve_pct:
            self.swap_pct = None  # the reserve comes first: no hand-over
        #: members a relief was launched for, and the reliefs not yet in the formation
        self.relieved: set[int] = set()
        self.reliefs: set[int] = set()
        self.slot_target = scenario.fleet.drones
        self.slot_gap_s = 0.0
        self._gap_since: float | None = None
        self._charge_rng = np.random.default_rng(scenario.run.seed + 104729)
        empty = np.zeros(0, dtype=np.int64)
        self._last: tuple[IntArray, IntArray, int] = (empty, empty, 0)

    # -- launching ---------------------------------------------------------------
    def agent_args(self, drone: int, now_s: float) -> tuple[str, ...]:
        sc = self.sc
        # one seed per drone, within the agent's --seed range (distinct for 1000 drones)
        seed = (sc.run.seed * 1000 + drone) % (MAX_SEED + 1)
        args = ["--seed", str(seed), "--takeoff-m", repr(_climb_m(sc))]
        if sc.fleet.protocol is not None:
            args += ["--protocol", sc.fleet.protocol]
        for key, value in sc.protocol_options:
            args += ["--protocol-option", f"{key}={value!r}"]
        for ob in self.obstacles:
            n, e, d = ob.position_m
            args += ["--obstacle", f"{n!r},{e!r},{d!r},{ob.radius_m!r}"]
        if sc.energy is not None:
            args += ["--reserve-pct", repr(sc.energy.reserve_pct)]
        if self.swap_pct is not None:
            args += ["--swap-pct", repr(self.swap_pct)]
        fe = self.follow_events.get(drone)
        if fe is not None and runs_event(sc, fe):
            args += [
                "--follow-at-s",
                repr(max(0.0, fe.t_s - now_s)),
                "--follow-rate-deg-s",
                repr(fe.rate_deg_s),
            ]
        return tuple(args)

    def launch(self, count: int, now_s: float, *, relief: bool = False) -> None:
        start = len(self.fleet.drones)
        pts = self.sc.fleet.ground_positions(count, start, self.sc.run.seed)
        for k in range(count):
            d = start + k
            extra = ("--relief",) if relief else ()
            self.fleet.add_drone(
                spawn_ne=(float(pts[k, 0]), float(pts[k, 1])),
                agent_args=self.agent_args(d, now_s) + extra,
                sim_args=self.sim_args + self._battery_args(d),
            )
            self.launched_at[d] = now_s
            (self.reliefs if relief else self.in_fleet).add(d)

    def _battery_args(self, drone: int) -> tuple[str, ...]:
        """The copter's pack: the scenario's capacity and charge (first take-off spread)."""
        e = self.sc.energy
        if e is None:
            return ()
        pct = e.start_pct
        if drone < self.sc.fleet.drones and e.start_spread_pct > 0:
            pct -= float(self._charge_rng.uniform()) * e.start_spread_pct
        return (
            "--battery-wh",
            repr(e.battery.capacity_wh),
            "--battery-pct",
            repr(pct),
        )

    def launch_spare(self, now_s: float) -> None:
        """A spare takes off into a vacated slot (each spare flies once here)."""
        if self.spares_left <= 0 or len(self.in_fleet) >= self.slot_target:
            return
        self.spares_left -= 1
        self.swaps += 1
        first = len(self.fleet.drones)
        self.launch(1, now_s)
        self.event_log.append((now_s, f"spare {first} takes off"))

    def launch_reliefs(self, charges: dict[int, float], now_s: float) -> None:
        """A spare takes off as a relief (``--relief``) for each member whose copter
        reports a charge at or below ``swap_pct`` (once per member).  Whom it relieves is
        the relief's own decision (:meth:`encircle.drone.DroneCore.relieve`)."""
        if self.swap_pct is None:
            return
        for d in sorted(self.in_fleet - self.relieved):
            pct = charges.get(d)
            if pct is None or pct > self.swap_pct or self.spares_left <= 0:
                continue
            self.relieved.add(d)
            self.spares_left -= 1
            self.swaps += 1
            first = len(self.fleet.drones)
            self.launch(1, now_s, relief=True)
            self.event_log.append(
                (now_s, f"spare {first} takes off as a relief ({d} at {pct:g} %)")
            )

    def tend_reliefs(self, now_mono: float, now_s: float) -> None:
        """A relieved member that announced its LEAVE is out of the formation; a relief
        whose broadcasts carry a slot is in it."""
        drone_of = self.nonce_of
        for nonce in self.fleet.departures:
            d = drone_of.get(nonce)
            if d is not None and d in self.in_fleet and d in self.relieved:
                self.in_fleet.discard(d)
                self.leaving.add(d)
                self.event_log.append((now_s, f"drone {d} leaves (relieved)"))
                if not self.reliefs:  # nobody up to take its slot: a spare joins
                    self.launch_spare(now_s)
        for nonce, ob in self.fleet.observations.items():
            d = drone_of.get(nonce)
            if d in self.reliefs and ob.slot is not None and now_mono - ob.time_s < STATE_FRESH_S:
                self.reliefs.discard(d)
                self.in_fleet.add(d)
                self.event_log.append((now_s, f"relief {d} in the formation (slot {ob.slot})"))

    def hand_overs(self) -> int:
        """Take-overs the reliefs logged (``take_over`` events in their agents' logs)."""
        count = 0
        for dr in self.fleet.drones:
            with contextlib.suppress(OSError):
                text = dr.agent_log.read_text(encoding="utf-8", errors="replace")
                for line in text.splitlines():
                    with contextlib.suppress(ValueError):
                        record = json.loads(line)
                        count += isinstance(record, dict) and record.get("event") == "take_over"
        return count

    # -- events ------------------------------------------------------------------
    def fire(self, ev: Event, now_s: float) -> None:
        if ev.kind == "leave":
            present = sorted(self.in_fleet)
            if ev.drones:
                chosen = [d for d in ev.drones if d in self.in_fleet]
            else:
                chosen = sorted(self.rng.sample(present, min(ev.count, len(present))))
            for d in chosen:
                self.in_fleet.discard(d)
                if ev.silent:
                    self.fleet.kill_agent(d, signal.SIGKILL, with_vehicle=True)
                else:
                    self.fleet.kill_agent(d, signal.SIGTERM)
                    self.leaving.add(d)
            kind = "crash" if ev.silent else "leave"
            self.event_log.append((now_s, f"{kind} {chosen}"))
        elif ev.kind == "join":
            first = len(self.fleet.drones)
            self.launch(ev.count, now_s)
            self.event_log.append((now_s, f"join {list(range(first, first + ev.count))}"))
        elif ev.kind == "pose":
            assert ev.pose is not None
            ref = ev.reference or self.sc.reference
            self.epoch += 1
            msg = proto.PoseMessage(
                epoch=self.epoch,
                scale=ev.pose.scale,
                rotation_rad=ev.pose.rotation_rad,
                tilt_axis=ev.pose.tilt_axis,
                tilt_angle_rad=ev.pose.tilt_angle_rad,
                lat_deg=ref.lat_deg,
                lon_deg=ref.lon_deg,
                alt_m=ref.alt_m,
            )
            self.pose_queue += [(now_s + POSE_REPEAT_S * k, msg) for k in range(POSE_REPEATS)]
            self.pose_queue.sort(key=lambda item: item[0])
            self.shape = self.sc.shape.with_pose(ev.pose)
            self.centre = np.asarray(
                geodetic_to_ned(ref.lat_deg, ref.lon_deg, ref.alt_m, self.sc.reference),
                dtype=np.float64,
            ).reshape(3)
            self.event_log.append((now_s, f"pose epoch {self.epoch}"))
        elif ev.kind == "follow":
            self.event_log.append((now_s, f"drone {ev.drone} follows at {ev.rate_deg_s:g}°/s"))
            if ev.drone in self.in_fleet:
                self.following.add(ev.drone)
        # obstacles at t_s = 0 were given to the agents at launch

    def check_agents(self, now_s: float) -> None:
        """Notice agents still in the fleet that exited on their own.

        Exit status 2 (the agent refused its command line, e.g. an option it does not
        know) raises :class:`FleetError`: the scenario cannot run.  Any other exit (a
        failsafe that ended the flight, a crash) takes the drone out of the fleet and is
        listed in the events and in ``extra.unexpected_exits``.
        """
        for d in sorted(self.in_fleet):
            agent = self.fleet.drones[d].agent
            if agent is None or agent.poll() is None:
                continue
            out = self.fleet.drones[d].agent_log.with_suffix(".out")
            last = ""
            with contextlib.suppress(OSError):
                lines = out.read_text(encoding="utf-8", errors="replace").strip().splitlines()
                last = f": {lines[-1].strip()}" if lines else ""
            if agent.returncode == 2:
                raise FleetError(f"agent {d} exited with status 2{last} (see {out})")
            self.in_fleet.discard(d)
            self.leaving.add(d)
            self.unexpected_exits.append(d)
            self.event_log.append((now_s, f"agent {d} exited by itself ({agent.returncode})"))
            self.launch_spare(now_s)

    # -- sampling ----------------------------------------------------------------
    def _learn_nonces(self) -> None:
        """Sender nonce -> drone id, from the status files of members and reliefs."""
        known = set(self.nonce_of.values())
        for d in self.fleet.drones:
            if d.index in known or d.index not in self.in_fleet | self.reliefs:
                continue
            status = self.fleet._last_status(d)
            if status and isinstance(status.get("nonce"), str):
                with contextlib.suppress(ValueError):
                    self.nonce_of[bytes.fromhex(status["nonce"])] = d.index

    def _slots(self, now_mono: float, pos: dict[int, FloatArray]) -> dict[int, tuple[int, int]]:
        """Drone id -> (slot, fleet size) from the fresh broadcasts.

        A broadcast is tied to its drone by the sender's nonce, which the agent's status
        file names; until then, by position (the broadcast position within 3 m of exactly
        one member copter's true position, which no other broadcast claims).
        """
        fleet = self.fleet
        self._learn_nonces()
        out: dict[int, tuple[int, int]] = {}
        unmatched: list[tuple[FloatArray, tuple[int, int]]] = []
        for nonce, ob in fleet.observations.items():
            if now_mono - ob.time_s > STATE_FRESH_S:
                continue
            belief = (ob.slot if ob.slot is not None else -1, ob.fleet_size or -1)
            d_id = self.nonce_of.get(nonce)
            if d_id is None:
                unmatched.append((ob.position_ned, belief))
            else:
                out[d_id] = belief
        free = [d for d in sorted(self.in_fleet) if d not in out and d in pos]
        for where, belief in unmatched:
            near = [d for d in free if float(np.linalg.norm(pos[d] - where)) < 3.0]
            if len(near) == 1:
                out[near[0]] = belief
                free.remove(near[0])
        return out

    def sample(self, now_s: float) -> None:
        states = self.fleet.sample_vehicles()
        now_mono = time.monotonic()
        if self.swap_pct is not None:
            charges = {
                d: float(st["battery_remaining_pct"])
                for d, st in states.items()
                if isinstance(st.get("battery_remaining_pct"), (int, float))
            }
            self.launch_reliefs(charges, now_s)
            self._learn_nonces()
            self.tend_reliefs(now_mono, now_s)
        ref: Reference = self.sc.reference
        pos: dict[int, FloatArray] = {}
        air: list[int] = []
        for d, st in states.items():
            try:
                q = np.asarray(
                    geodetic_to_ned(st["true_lat_deg"], st["true_lon_deg"], st["true_alt_m"], ref),
                    dtype=np.float64,
                ).reshape(3)
            except (KeyError, TypeError, ValueError):
                continue
            pos[d] = q
            if d in self.in_fleet or st.get("in_air"):
                air.append(d)
            elif d in self.leaving and self.fleet.drones[d].agent is not None:
                agent = self.fleet.drones[d].agent
                if agent is not None and agent.poll() is not None:  # landed and left
                    self.leaving.discard(d)
                    self.fleet.retire(d)
        air.sort()
        air_ids = np.array(air, dtype=np.int64)
        air_pos = np.array([pos[d] for d in air]).reshape(-1, 3)
        if len(air_ids) >= 2:
            dd = np.linalg.norm(air_pos[:, None] - air_pos[None, :], axis=2)
            np.fill_diagonal(dd, np.inf)
            k = int(np.argmin(dd))
            if dd.flat[k] < self.min_separation:
                self.min_separation = float(dd.flat[k])
                i, j = divmod(k, len(air_ids))
                self.closest = (now_s, int(air_ids[i]), int(air_ids[j]))
            self.collisions |= close_pairs(air_pos, air_ids, self.sc.avoidance.safety_radius_m)
        members = sorted(d for d in self.in_fleet if d in pos)
        ids = np.array(members, dtype=np.int64)
        p = np.array([pos[d] for d in members]).reshape(-1, 3)
        beliefs = self._slots(now_mono, pos)
        slots = np.array([beliefs.get(d, (-1, -1))[0] for d in members], dtype=np.int64)
        sizes = np.array([beliefs.get(d, (-1, -1))[1] for d in members], dtype=np.int64)
        targets = slot_targets(
            self.shape, slots, sizes, centre_ned=self.centre, max_down_m=self.floor_m
        )
        err = np.linalg.norm(p - targets, axis=1) if len(p) else np.zeros(0)
        follow = np.array([d in self.following for d in members], dtype=bool)
        if np.any(follow):
            beta = np.linspace(0.0, 2.0 * math.pi, 720, endpoint=False)
            curve = self.shape.points_ned(beta) + self.centre
            err[follow] = distance_to_curve(p[follow], curve)
        err = np.where(np.isnan(err), np.inf, err)
        n = len(members)
        self.samples.append(Sample(now_s, ids, p, slots, sizes, err, air_ids, air_pos))
        if n != len(self.in_fleet):
            return  # a copter did not answer (or is still starting): no formation sample
        agreed = n > 0 and slots_distinct(slots, sizes)
        spacing = math.nan
        if agreed:
            mask = ~follow
            spacing = 0.0
            if np.count_nonzero(mask) >= 2:
                theta = planar_bearings(p[mask], self.shape.pose, self.centre)
                spacing = spacing_error(theta, slots[mask], n)
        self.window.add(now_s, err, spacing)
        tol = self.sc.run.formation_tolerance_m
        if agreed and bool(np.all(err < tol)) and self.formation_time is None:
            self.formation_time = now_s
        if self.formation_time is not None:  # as World.slot_gap_s
            placed = int(np.count_nonzero(err < tol)) if agreed else 0
            if placed < self.slot_target:
                if self._gap_since is None:
                    self._gap_since = now_s
                self.slot_gap_s = max(self.slot_gap_s, now_s - self._gap_since)
            else:
                self._gap_since = None
        self._last = (slots, sizes, n)

    def summary(self, wall_s: float) -> dict[str, Any]:
        slots, sizes, n = self._last
        s: dict[str, Any] = {"drones_final": n, "time_to_formation_s": self.formation_time}
        s.update(self.window.summary(n))
        s["min_separation_m"] = self.min_separation
        s["collisions"] = len(self.collisions)
        s["messages"] = self.fleet.datagrams_seen
        s["realtime_factor"] = self.sc.run.duration_s / wall_s if wall_s > 0 else math.inf
        s["slots_distinct"] = bool(n == 0 or slots_distinct(slots, sizes))
        s["slot_gap_s"] = self.slot_gap_s
        s["swaps"] = self.swaps
        s["energy_used_wh"] = None  # not measured on real processes
        s["interior_violations"] = None  # keep-out is not checked on real processes
        s["extra"] = {
            "foreign_fleets": self.fleet.foreign_fleets(),
            "min_separation_time_s": self.closest[0] if self.closest else None,
            "min_separation_pair": list(self.closest[1:]) if self.closest else None,
            "collision_pairs": sorted(list(pair) for pair in self.collisions),
            "launched": len(self.fleet.drones),
            "unexpected_exits": list(self.unexpected_exits),
            "hand_overs": self.hand_overs(),
            "samples": len(self.samples),
            "wall_s": wall_s,
        }
        return s


def run_scenario(
    scenario: Scenario,
    *,
    workdir: str | None = None,
    key_path: str | None = None,
    group: str = "239.255.42.99",
    port: int = 14650,
    autopilot: str = "ardupilot",
    sample_hz: float = 5.0,
    progress: Callable[[float], None] | None = None,
    air_file: str | None = None,
) -> ScenarioRun:
    """Fly ``scenario`` on real processes (see the module docstring); bounded in time.

    ``progress`` is called with the scenario time (s) about once a second.  ``air_file``:
    the TOML file whose ``[wind]``/``[gps]`` the copters fly in (the scenario's own file;
    default: those tables of ``scenario`` written to the work directory).  Raises
    :class:`ScenarioError` for what cannot run (:func:`check_runnable`) and
    :class:`~encircle.runtime.fleet.FleetError` if a process fails.
    """
    check_runnable(scenario)
    initial = scenario.fleet.drones
    cfg = FleetConfig(
        mission_path="",  # set below, once the work directory exists
        drones=initial,
        group=group,
        port=port,
        key_path=key_path,
        workdir=workdir,
        keep_workdir=workdir is not None,
        autopilot=autopilot,
        flight_height_m=scenario.fleet.ground_below_m,
        seed=scenario.run.seed,
        control_hz=scenario.run.control_hz,
    )
    mission = Mission(scenario.reference, scenario.shape, {"scenario": scenario.name})
    fleet = Fleet(cfg, mission=mission)
    mission_path = fleet.workdir / "mission.toml"
    save_mission(mission, mission_path)
    fleet.config = replace(cfg, mission_path=str(mission_path))
    if air_file is None:
        air_file = str(write_air_file(scenario, fleet.workdir / "air.toml"))
    runner = _Runner(scenario, fleet, sample_hz, air_file)
    duration = scenario.run.duration_s
    events = [e for e in scenario.events if runs_event(scenario, e)]
    started = time.monotonic()
    try:
        fleet.start(launch=False)
        runner.t0 = fleet.t0 = time.monotonic()
        runner.launch(initial, 0.0)
        next_sample = 0.0
        next_progress = 1.0
        while True:
            now_s = time.monotonic() - runner.t0
            while events and events[0].t_s <= now_s:
                runner.fire(events.pop(0), now_s)
            while runner.pose_queue and runner.pose_queue[0][0] <= now_s:
                fleet.broadcast_pose(runner.pose_queue.pop(0)[1])
            if now_s >= next_sample:
                runner.sample(now_s)
                next_sample += runner.sample_dt
                if next_sample < now_s:  # fell behind: do not burst
                    next_sample = now_s + runner.sample_dt
            if progress is not None and now_s >= next_progress:
                progress(min(now_s, duration))
                next_progress += 1.0
            if now_s >= duration:
                break
            due = [next_sample, duration]
            if events:
                due.append(events[0].t_s)
            if runner.pose_queue:
                due.append(runner.pose_queue[0][0])
            fleet.observe(max(0.0, min(min(due) - now_s, 0.2)))
            runner.check_agents(now_s)
        wall = time.monotonic() - started
        summary = runner.summary(wall)
    except BaseException:
        fleet.stop()
        fleet.cleanup()  # a temporary work directory goes; a --workdir keeps the logs
        raise
    fleet.stop()
    run = ScenarioRun(
        summary,
        runner.samples,
        runner.event_log,
        fleet.workdir if workdir is not None else None,
        runner.shape,
        runner.centre.copy(),
    )
    if workdir is not None:
        write_samples_csv(run, fleet.workdir / "samples.csv")
    fleet.cleanup()
    return run


def write_air_file(scenario: Scenario, path: Path) -> Path:
    """Write the scenario's ``[wind]``, ``[gps]`` and ``[baro]`` tables (the copters'
    ``--air``)."""
    import tomli_w

    from encircle._io import atomic_write_text
    from encircle.sim.scenario import scenario_to_dict

    doc = scenario_to_dict(scenario)
    atomic_write_text(path, tomli_w.dumps({k: doc[k] for k in ("wind", "gps", "baro")}))
    return path


def write_samples_csv(run: ScenarioRun, path: Path) -> None:
    """The fleet members' samples as CSV: time_s, drone, slot, fleet_size, north/east/down_m."""
    from encircle._io import atomic_output_path

    with atomic_output_path(path) as tmp, open(tmp, "w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(["time_s", "drone", "slot", "fleet_size", "north_m", "east_m", "down_m"])
        for s in run.samples:
            for k in range(len(s.drones)):
                n, e, d = (f"{v:.3f}" for v in s.positions_ned[k])
                w.writerow(
                    [f"{s.time_s:.2f}", int(s.drones[k]), int(s.slots[k]), int(s.sizes[k]), n, e, d]
                )

"""The vectorised multi-drone world: takeoff, allocation, flight, events, metrics, log.

One :class:`World` runs one :class:`~encircle.sim.scenario.Scenario`.  The drones are
rows of (N, 3) arrays (true state, GPS output, controller state); the fleet changes size
only at events (leave, join), so every control step is a handful of numpy operations over
all drones plus a neighbour search.  Allocation is done by the very protocol agents that
``encircle allocate`` runs (one sans-IO agent per drone) over the seeded broadcast medium
of :mod:`encircle.sim.network`; the world drives them event-driven: between two control
steps it delivers every datagram due (``medium.next_time``) and ticks every agent whose
``next_deadline`` has come, in time order, at their exact times.  Agents are never
ticked just because 20 ms have passed.

Each drone flies the cascade controller of :mod:`encircle.control` to the target
``Shape.points_ned(slot_bearings(N)[slot])`` computed from the slot and the fleet size
*its own agent believes*, yaws toward C, and is repelled by the neighbours it knows of
(their GPS fixes, as their state broadcasts would carry them) and by static obstacles.

Simplifications, all listed in docs/flight.md: state broadcasts (position, velocity,
slot) used for avoidance are not pushed through the medium (that would be O(N²)
deliveries at 5 Hz); each drone sees its neighbours' latest GPS fix.  A pose broadcast
*is* sent through the medium (an operator node, repeated five times 0.5 s apart), so a
drone that misses every copy keeps the old pose.
"""

from __future__ import annotations

import heapq
import math
import random
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from encircle.control import (
    ControllerConfig,
    PIDState,
    PositionLoopState,
    candidate_pairs,
    nearest_guard,
    pair_offsets,
    position_step,
    repulsion_velocity,
    velocity_step,
)
from encircle.control.smoothing import HoltState
from encircle.errors import ProtocolError
from encircle.geo import Reference, geodetic_to_ned, ned_to_geodetic
from encircle.protocol import (
    DEFAULT_PROTOCOL,
    PROTOCOLS,
    Agent,
    Message,
    PoseMessage,
    create_agent,
    decode,
    encode,
)
from encircle.shapes import Pose, Shape
from encircle.sim.metrics import nearest_distances, planar_bearings, spacing_error
from encircle.sim.network import BroadcastMedium, NetworkConfig
from encircle.sim.scenario import Event, Scenario
from encircle.vehicle.model import GpsState, QuadrotorModel, QuadrotorParams, QuadState

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
#: Candidate pairs (P, 2) stored as the transpose of a C-contiguous (2, P) intp array, so
#: that each column is a contiguous index array the pair kernels use without a copy
PairArray = NDArray[np.intp]

#: Pairs closer than this (m) are checked every step for the exact minimum separation
#: (and the nearest guard); farther ones at the 10 Hz metric samples / once a second.
NEAR_RADIUS_M = 3.0

#: Node id of the operator (ground station) on the medium.
OPERATOR = "operator"


# ------------------------------------------------------------------------- takeoff


def takeoff_positions(
    pattern: str,
    count: int,
    spacing_m: float,
    *,
    start: int = 0,
    first_batch: int | None = None,
    origin_m: tuple[float, float] = (0.0, 0.0),
    explicit: tuple[tuple[float, float], ...] = (),
    seed: int = 0,
) -> FloatArray:
    """Ground positions (count, 2) north/east (m, relative to C) of drones ``start..``.

    The pattern is laid out for the ``first_batch`` drones (default ``start + count``)
    and continued for later ones (joiners), so a joiner never spawns on a drone still on
    the ground.  ``line``: along east, centred on the origin; ``grid``: rows of
    ``ceil(sqrt(first_batch))``, further rows to the south; ``random``: that grid
    jittered by up to 0.2·spacing per axis (drones stay at least 0.6·spacing apart);
    ``explicit``: the given positions, then a line 3·spacing north of them for drones
    beyond the list.
    """
    idx = np.arange(start, start + count)
    width = max(first_batch if first_batch is not None else start + count, 1)
    o = np.asarray(origin_m, dtype=np.float64)
    if pattern == "explicit":
        pts = np.zeros((count, 2))
        base = np.asarray(explicit, dtype=np.float64).reshape(-1, 2)
        inside = idx < len(base)
        pts[inside] = base[idx[inside]]
        extra = idx[~inside] - len(base)
        if len(extra):
            top = base[:, 0].max() if len(base) else 0.0
            pts[~inside, 0] = top + 3.0 * spacing_m
            pts[~inside, 1] = extra * spacing_m
        return pts
    if pattern == "line":
        return np.stack([np.zeros(count), (idx - (width - 1) / 2.0) * spacing_m], axis=1) + o
    cols = max(1, math.ceil(math.sqrt(width)))
    rows_, cols_ = idx // cols, idx % cols
    pts = np.stack([-rows_ * spacing_m, (cols_ - (cols - 1) / 2.0) * spacing_m], axis=1)
    pts[:, 0] += (math.ceil(width / cols) - 1) * spacing_m / 2.0
    if pattern == "random":
        rng = np.random.default_rng(seed + 7919 * (start + 1))
        pts += rng.uniform(-0.2 * spacing_m, 0.2 * spacing_m, pts.shape)
    return np.asarray(pts + o)


# ------------------------------------------------------------------------- results


@dataclass
class Trajectory:
    """The sampled log: one row per drone per sample (arrays of equal length R).

    ``time_s`` (R,), ``drone`` (R,) int ids, ``slot`` (R,) int (-1 when unallocated),
    ``fleet_size`` (R,) int (-1 unknown), ``position_ned`` (R, 3) m true, ``velocity_ned``
    (R, 3) m/s true, ``yaw_rad`` (R,), ``target_ned`` (R, 3) m (NaN when unallocated),
    ``nearest_m`` (R,) distance to the nearest other drone (inf alone).
    """

    time_s: FloatArray
    drone: IntArray
    slot: IntArray
    fleet_size: IntArray
    position_ned: FloatArray
    velocity_ned: FloatArray
    yaw_rad: FloatArray
    target_ned: FloatArray
    nearest_m: FloatArray

    def geodetic(self, reference: Reference) -> tuple[FloatArray, FloatArray, FloatArray]:
        """lat_deg, lon_deg, alt_m (R,) of the logged positions."""
        if len(self.time_s) == 0:
            empty = np.zeros(0)
            return empty, empty, empty
        lat, lon, alt = ned_to_geodetic(self.position_ned, reference)
        return np.asarray(lat), np.asarray(lon), np.asarray(alt)


@dataclass
class SimResult:
    """What a run produced: the summary, the log, the shape(s) and the event times."""

    summary: dict[str, Any]
    trajectory: Trajectory
    shape: Shape
    final_shape: Shape
    reference: Reference
    events: list[tuple[float, str]]
    obstacles: list[tuple[tuple[float, float, float], float]]
    min_separation_series: tuple[FloatArray, FloatArray] = field(
        default_factory=lambda: (np.zeros(0), np.zeros(0))
    )
    #: Where the last pose's reference point is, NED m relative to the original C.
    final_offset_ned: FloatArray = field(default_factory=lambda: np.zeros(3))


# ------------------------------------------------------------------------- the world


@dataclass
class _Fleet:
    """Per-drone arrays (rows aligned) of the drones currently in the world."""

    ids: IntArray
    quad: QuadState
    gps: GpsState
    pos_loop: PositionLoopState
    vel_loop: PIDState
    phase: NDArray[np.int8]  # 0 ground/climb, 1 formation
    targets: FloatArray  # (N, 3), NaN where unknown
    climb_z: FloatArray  # (N,)
    home: FloatArray  # (N, 2)


PHASE_CLIMB = 0
PHASE_FORMATION = 1


class World:
    """A multi-drone simulation of one scenario (see the module docstring).

    Parameters
    ----------
    scenario : Scenario
    controller : ControllerConfig, optional
        Gains; avoidance comes from the scenario.
    allocation : {"protocol", "direct"}
        "protocol" (default): the protocol agents over the medium.  "direct": each drone
        is handed slot = rank, fleet size = N (no messages) — only for speed benchmarks of
        the flight part at fleet sizes where O(N²) broadcast deliveries cannot be
        simulated in real time; never used by ``simulate``/``demo``/``reproduce``.
    record : bool
        Keep the sampled log (off for benchmarks).
    neighbour_skin_m, neighbour_every : float, int
        Verlet list for large fleets: candidate pairs within threshold + skin (m) are
        searched again as soon as any drone has moved more than skin/2 since the last
        search (so no pair can come within the threshold unseen, whatever the speeds), and
        at the latest every ``neighbour_every`` steps; exact distances every step.
    """

    def __init__(
        self,
        scenario: Scenario,
        *,
        controller: ControllerConfig | None = None,
        allocation: str = "protocol",
        record: bool = True,
        neighbour_skin_m: float = 3.0,
        neighbour_every: int = 10,
    ) -> None:
        if allocation not in ("protocol", "direct"):
            raise ValueError(f"allocation must be 'protocol' or 'direct', got {allocation!r}")
        self.scenario = scenario
        base = controller if controller is not None else ControllerConfig()
        self.config = replace(base, avoidance=scenario.avoidance)
        self.allocation = allocation
        self.record = record
        self.dt = scenario.run.dt_s
        self.time = 0.0
        self.step_index = 0
        ground_z = scenario.fleet.ground_below_m
        self.ground_z = ground_z
        params = QuadrotorParams(ground_z_ned=ground_z, wind=scenario.wind, gps=scenario.gps)
        self.model = QuadrotorModel(params)
        self.rng = np.random.default_rng(scenario.run.seed)
        self._py_rng = random.Random(scenario.run.seed)
        self.skin = neighbour_skin_m
        self.neighbour_every = max(1, int(neighbour_every))
        self._pairs: PairArray | None = None
        self._near_pairs: PairArray = np.zeros((2, 0), dtype=np.intp).T
        self._pairs_age = 0
        self._pairs_at: FloatArray = np.zeros((0, 3))  # positions when the list was built
        self._targets_dirty = False  # targets must be recomputed before the next control
        self._pose_repeats: list[tuple[float, PoseMessage]] = []  # (time, pose) to resend
        # stand-in targets (N, 1) m for drones without one: 1e9 m apart, never settled
        self._far_targets: FloatArray = np.zeros((0, 1))

        # shapes: pose epochs and per-drone pose knowledge
        self.base_shape = scenario.shape
        self._epochs: list[tuple[Pose, FloatArray]] = [(scenario.shape.pose, np.zeros(3))]
        self._drone_epoch: dict[int, int] = {}
        self._shape_cache: dict[int, Shape] = {}
        self._follow: dict[int, tuple[float, float]] = {}  # id -> (t0, rate rad/s)
        self.obstacles: list[tuple[tuple[float, float, float], float]] = []
        self._obstacle_arr: FloatArray = np.zeros((0, 3))
        self._obstacle_r: FloatArray = np.zeros(0)

        # network and agents
        self._next_id = 0
        self._launched = 0
        self.agents: dict[int, Agent] = {}
        self._boot_queue: list[int] = []  # drones waiting for their turn to join
        self._sequential_boot = False
        self._deadlines: list[tuple[float, int]] = []
        self._scheduled: dict[int, float] = {}
        self.medium: BroadcastMedium | None = None
        self._protocol_name: str | None = None
        self._protocol_dynamic = True
        if allocation == "protocol":
            self._setup_network()

        # metrics
        self.min_separation = math.inf
        self.min_separation_time = 0.0
        self.collision_pairs: set[tuple[int, int]] = set()
        self.formation_time: float | None = None
        self._formation_since: float | None = None
        self._pending_events = list(scenario.events)
        self.event_log: list[tuple[float, str]] = []
        self.reformation: list[dict[str, Any]] = []
        self._last_change: float | None = None
        self._window: list[tuple[float, FloatArray, float]] = []  # (t, errors, spacing)
        self._log: dict[str, list[Any]] = {
            k: []
            for k in (
                "time_s",
                "drone",
                "slot",
                "fleet_size",
                "position_ned",
                "velocity_ned",
                "yaw_rad",
                "target_ned",
                "nearest_m",
            )
        }
        self._sep_t: list[float] = []
        self._sep_v: list[float] = []
        self._log_every = (
            max(1, round(1.0 / (scenario.run.log_rate_hz * self.dt)))
            if scenario.run.log_rate_hz > 0
            else 0
        )
        self._metric_every = max(1, round(0.1 / self.dt))
        self.wall_s = 0.0

        self.fleet = self._empty_fleet()
        self._spawn(scenario.fleet.drones)

    # ----------------------------------------------------------------- setup helpers

    @property
    def _net(self) -> BroadcastMedium:
        """The medium (only used when the protocol allocates the slots)."""
        assert self.medium is not None, "no network: slots are allocated directly"
        return self.medium

    def _setup_network(self) -> None:
        net = self.scenario.network
        name = self.scenario.fleet.protocol or DEFAULT_PROTOCOL
        info = PROTOCOLS[name]
        cfg = NetworkConfig(
            loss=net.loss,
            delay_s=(net.delay_ms[0] / 1000.0, net.delay_ms[1] / 1000.0),
            duplicate=net.duplicate,
            reorder=net.reorder,
            total_order=info.assumes_total_order,
        )
        self.medium = BroadcastMedium(cfg, seed=self.scenario.run.seed)
        self._net.add_node(OPERATOR)
        self._protocol_name = name
        self._protocol_dynamic = not info.needs_fleet_size
        # paper-dynamic assumes enough time between two joins for a consensus (§3.2)
        self._sequential_boot = info.assumes_total_order

    def _empty_fleet(self) -> _Fleet:
        z3 = np.zeros((0, 3))
        z = np.zeros(0)
        return _Fleet(
            ids=np.zeros(0, dtype=np.int64),
            quad=QuadState.at_rest(z3),
            gps=GpsState(z3, z3, z3, z),
            pos_loop=PositionLoopState.start(z3),
            vel_loop=PIDState.zeros(0),
            phase=np.zeros(0, dtype=np.int8),
            targets=z3.copy(),
            climb_z=z.copy(),
            home=np.zeros((0, 2)),
        )

    def _new_agent(self, drone: int) -> Agent:
        rng = random.Random(self._py_rng.getrandbits(64))
        size = None if self._protocol_dynamic else self.scenario.fleet.drones
        assert self._protocol_name is not None
        return create_agent(self._protocol_name, rng=rng, fleet_size=size, now=self.time)

    def _spawn(self, count: int) -> None:
        fl = self.scenario.fleet
        home = takeoff_positions(
            fl.takeoff,
            count,
            fl.spacing_m,
            start=self._launched,
            origin_m=fl.origin_m,
            explicit=fl.positions_m,
            seed=self.scenario.run.seed,
        )
        self._launched += count
        ids = np.arange(self._next_id, self._next_id + count, dtype=np.int64)
        self._next_id += count
        pos = np.concatenate([home, np.full((count, 1), self.ground_z)], axis=1)
        yaw = np.arctan2(-pos[:, 1], -pos[:, 0])
        quad = QuadState.at_rest(pos, yaw, armed=True)
        gps = self.model.gps_start(quad, self.rng)
        f = self.fleet
        # take off vertically to a transit height below the formation (at most 5 m up),
        # then fly to the slot in a straight line
        climb_z = np.full(count, self.ground_z - min(5.0, max(self.ground_z, 2.0)))
        self.fleet = _Fleet(
            ids=np.concatenate([f.ids, ids]),
            quad=f.quad.concat(quad),
            gps=f.gps.concat(gps),
            pos_loop=_concat_pos_loop(f.pos_loop, PositionLoopState.start(pos)),
            vel_loop=PIDState(
                np.concatenate([f.vel_loop.integral, np.zeros((count, 3))]),
                np.concatenate([f.vel_loop.previous_error, np.zeros((count, 3))]),
                f.vel_loop.started,
            ),
            phase=np.concatenate([f.phase, np.zeros(count, dtype=np.int8)]),
            targets=np.concatenate([f.targets, np.full((count, 3), np.nan)]),
            climb_z=np.concatenate([f.climb_z, climb_z]),
            home=np.concatenate([f.home, home]),
        )
        for d in ids.tolist():
            self._drone_epoch[d] = 0
            if self.allocation == "protocol":
                self._net.add_node(d)
                if self._sequential_boot:
                    self._boot_queue.append(d)
                else:
                    self._boot(d)
        self._pairs = None
        if self.allocation == "direct":
            self._direct_allocation()
        self._refresh_targets()

    def _boot(self, drone: int) -> None:
        """Start the protocol agent of ``drone`` now."""
        agent = self._new_agent(drone)
        self.agents[drone] = agent
        self._schedule(drone, agent)

    def _boot_when_quiet(self) -> None:
        """Start the next queued agent once every running agent is settled and agrees.

        Only for protocols that assume time between joins (the paper's A2/A3); the
        others boot every drone at once.
        """
        if not self._boot_queue:
            return
        agents = list(self.agents.values())
        if agents:
            slots = {a.slot for a in agents}
            sizes = {a.fleet_size for a in agents}
            agreed = sizes == {len(agents)} and slots == set(range(len(agents)))
            if not (agreed and all(a.settled for a in agents)):
                return
        self._boot(self._boot_queue.pop(0))

    def _remove(self, drones: list[int], silent: bool) -> None:
        keep = ~np.isin(self.fleet.ids, np.asarray(drones, dtype=np.int64))
        if self.allocation == "protocol":
            for d in drones:
                if d in self._boot_queue:  # never joined: nothing to announce
                    self._boot_queue.remove(d)
                    self._net.remove_node(d)
                    continue
                agent = self.agents.pop(d)
                self._scheduled.pop(d, None)
                if silent:
                    self._net.crash(d)
                else:
                    for msg in agent.leave(self.time):
                        self._broadcast(d, msg)
                    self._net.remove_node(d)
        f = self.fleet
        self.fleet = _Fleet(
            ids=f.ids[keep],
            quad=f.quad.select(keep),
            gps=f.gps.select(keep),
            pos_loop=_select_pos_loop(f.pos_loop, keep),
            vel_loop=PIDState(
                f.vel_loop.integral[keep], f.vel_loop.previous_error[keep], f.vel_loop.started
            ),
            phase=f.phase[keep],
            targets=f.targets[keep],
            climb_z=f.climb_z[keep],
            home=f.home[keep],
        )
        for d in drones:
            self._follow.pop(d, None)
        self._pairs = None
        if self.allocation == "direct":
            self._direct_allocation()
            self._refresh_targets()

    def _direct_allocation(self) -> None:
        n = len(self.fleet.ids)
        self._direct_slots = {int(d): k for k, d in enumerate(self.fleet.ids.tolist())}
        self._direct_size = n

    # ----------------------------------------------------------------- protocol

    def _schedule(self, drone: int, agent: Agent) -> None:
        deadline = agent.next_deadline
        if deadline is None:
            self._scheduled.pop(drone, None)
            return
        deadline = float(deadline)
        if self._scheduled.get(drone) == deadline:
            return
        self._scheduled[drone] = deadline
        heapq.heappush(self._deadlines, (deadline, drone))

    def _broadcast(self, sender: int | str, msg: Message) -> None:
        self._net.broadcast(sender, encode(msg), self.time)

    def _run_protocol_until(self, t_end: float) -> bool:
        """Deliver datagrams and tick agents, in time order, up to ``t_end``.

        Returns True when any agent's slot or fleet size may have changed.
        """
        changed = False
        saved_time = self.time
        guard = 0
        while True:
            guard += 1
            if guard > 10_000_000:  # pragma: no cover - a protocol bug, not a user error
                raise RuntimeError("protocol does not settle within one control step")
            t_net = self._net.next_time
            while self._deadlines:
                dl, d = self._deadlines[0]
                if self._scheduled.get(d) != dl or d not in self.agents:
                    heapq.heappop(self._deadlines)
                    continue
                break
            t_dl = self._deadlines[0][0] if self._deadlines else None
            candidates = [t for t in (t_net, t_dl) if t is not None and t <= t_end]
            if not candidates:
                break
            now = min(candidates)
            self.time = max(now, saved_time)
            if t_net is not None and t_net <= now:
                for delivery in self._net.pop_due(now):
                    receiver = delivery.receiver
                    if not isinstance(receiver, int):
                        continue  # the operator's node (pose broadcasts only)
                    d = receiver
                    agent = self.agents.get(d)
                    if agent is None:
                        continue
                    payload = delivery.payload
                    try:
                        msg = decode(payload)
                    except ProtocolError:
                        msg = None
                    if isinstance(msg, PoseMessage):
                        self._apply_pose(d, msg)
                        continue
                    before = (agent.slot, agent.fleet_size)
                    out = agent.receive(msg if msg is not None else payload, self.time)
                    for m in out:
                        self._broadcast(d, m)
                    if (agent.slot, agent.fleet_size) != before:
                        changed = True
                    self._schedule(d, agent)
            else:
                dl, d = heapq.heappop(self._deadlines)
                self._scheduled.pop(d, None)
                agent = self.agents.get(d)
                if agent is None:
                    continue
                before = (agent.slot, agent.fleet_size)
                out = agent.tick(self.time)
                for m in out:
                    self._broadcast(d, m)
                if (agent.slot, agent.fleet_size) != before:
                    changed = True
                nd = agent.next_deadline
                if nd is not None and float(nd) <= self.time:
                    # never spin: an agent asking for "now" again is ticked next step
                    self._scheduled[d] = self.time + self.dt
                    heapq.heappush(self._deadlines, (self.time + self.dt, d))
                else:
                    self._schedule(d, agent)
        self.time = saved_time
        return changed

    def _beliefs(self) -> tuple[IntArray, IntArray]:
        """(slot, fleet size) per drone row, -1 where unknown."""
        n = len(self.fleet.ids)
        slots = np.full(n, -1, dtype=np.int64)
        sizes = np.full(n, -1, dtype=np.int64)
        if self.allocation == "direct":
            for k, d in enumerate(self.fleet.ids.tolist()):
                slots[k] = self._direct_slots[d]
                sizes[k] = self._direct_size
            return slots, sizes
        for k, d in enumerate(self.fleet.ids.tolist()):
            a = self.agents.get(d)  # None: still waiting for its turn to join
            if (
                a is not None
                and a.slot is not None
                and a.fleet_size is not None
                and a.fleet_size > 0
            ):
                slots[k] = int(a.slot)
                sizes[k] = int(a.fleet_size)
        return slots, sizes

    # ----------------------------------------------------------------- shape/targets

    def _shape_for_epoch(self, epoch: int) -> Shape:
        cache = self._shape_cache
        if epoch not in cache:
            cache[epoch] = self.base_shape.with_pose(self._epochs[epoch][0])
        return cache[epoch]

    def _refresh_targets(self) -> None:
        slots, sizes = self._beliefs()
        self._slots, self._sizes = slots, sizes
        n = len(slots)
        targets = np.full((n, 3), np.nan)
        if n == 0:
            self.fleet.targets = targets
            return
        ok = slots >= 0
        epochs = np.array([self._drone_epoch[d] for d in self.fleet.ids.tolist()])
        beta = np.where(
            ok, 2.0 * np.pi * np.mod(slots, np.maximum(sizes, 1)) / np.maximum(sizes, 1), 0.0
        )
        for k, d in enumerate(self.fleet.ids.tolist()):
            if d in self._follow and ok[k]:
                t0, rate = self._follow[d]
                beta[k] += rate * (self.time - t0)
        for e in np.unique(epochs[ok]).tolist():
            sel = ok & (epochs == e)
            shape = self._shape_for_epoch(int(e))
            targets[sel] = shape.points_ned(beta[sel]) + self._epochs[int(e)][1]
        self.fleet.targets = targets

    def _apply_pose(self, drone: int, msg: PoseMessage) -> None:
        epoch = int(msg.epoch)
        if epoch <= self._drone_epoch.get(drone, 0) or epoch >= len(self._epochs):
            return
        self._drone_epoch[drone] = epoch
        self._targets_dirty = True

    # ----------------------------------------------------------------- events

    def _fire(self, ev: Event) -> None:
        self.event_log.append((self.time, _describe(ev)))
        if ev.kind == "leave":
            present = self.fleet.ids.tolist()
            if ev.drones:
                chosen = [d for d in ev.drones if d in present]
            else:
                chosen = sorted(self._py_rng.sample(present, min(ev.count, len(present))))
            self._remove(chosen, ev.silent)
            self._mark_change()
        elif ev.kind == "join":
            self._spawn(ev.count)
            self._mark_change()
        elif ev.kind == "obstacle":
            self.obstacles.append((ev.position_m, ev.radius_m))
            self._obstacle_arr = np.array([o[0] for o in self.obstacles], dtype=np.float64)
            self._obstacle_r = np.array([o[1] for o in self.obstacles], dtype=np.float64)
        elif ev.kind == "pose":
            assert ev.pose is not None
            offset = np.zeros(3)
            if ev.reference is not None:
                offset = np.asarray(
                    geodetic_to_ned(
                        ev.reference.lat_deg,
                        ev.reference.lon_deg,
                        ev.reference.alt_m,
                        self.scenario.reference,
                    ),
                    dtype=np.float64,
                ).reshape(3)
            self._epochs.append((ev.pose, offset))
            epoch = len(self._epochs) - 1
            if self.allocation == "protocol":
                from encircle.protocol import PoseMessage

                ref = ev.reference or self.scenario.reference
                msg = PoseMessage(
                    epoch=epoch,
                    scale=ev.pose.scale,
                    rotation_rad=ev.pose.rotation_rad,
                    tilt_axis=ev.pose.tilt_axis,
                    tilt_angle_rad=ev.pose.tilt_angle_rad,
                    lat_deg=ref.lat_deg,
                    lon_deg=ref.lon_deg,
                    alt_m=ref.alt_m,
                )
                self._pose_repeats = [(self.time + 0.5 * k, msg) for k in range(5)]
            else:
                for d in self.fleet.ids.tolist():
                    self._drone_epoch[d] = epoch
            self._mark_change()
        elif ev.kind == "follow":
            self._follow[ev.drone] = (self.time, math.radians(ev.rate_deg_s))

    def _mark_change(self) -> None:
        self._last_change = self.time
        self._formation_since = None
        self._targets_dirty = True

    # ----------------------------------------------------------------- stepping

    def step(self) -> None:
        """Advance the world by one control step ``dt``."""
        dt = self.dt
        while self._pending_events and self._pending_events[0].t_s <= self.time + 1e-9:
            self._fire(self._pending_events.pop(0))
        repeats = self._pose_repeats
        while repeats and repeats[0][0] <= self.time + 1e-9:
            _, msg = repeats.pop(0)
            self._broadcast(OPERATOR, msg)
        if self.allocation == "protocol":
            self._boot_when_quiet()
            if self._run_protocol_until(self.time):
                self._targets_dirty = True
        follow_due = bool(self._follow) and self.step_index % self._metric_every == 0
        if self._targets_dirty or follow_due:
            self._refresh_targets()
            self._targets_dirty = False

        f = self.fleet
        n = len(f.ids)
        if n:
            gps, fresh = self.model.gps_step(f.gps, f.quad, dt, self.rng)
            known = gps.position_ned
            have = ~np.isnan(f.targets[:, 0])
            # climb phase: hold the takeoff spot, climb; formation once high and allocated
            z = f.quad.position_ned[:, 2]
            up = z <= f.climb_z + 0.5
            phase = np.where(up & have, PHASE_FORMATION, f.phase).astype(np.int8)
            tgt = f.targets.copy()
            climbing = (phase == PHASE_CLIMB) | ~have
            if np.any(climbing):
                tgt[climbing, 0] = f.home[climbing, 0]
                tgt[climbing, 1] = f.home[climbing, 1]
                tgt[climbing, 2] = f.climb_z[climbing]
            rep = self._repulsion(known, np.where(climbing[:, None], np.nan, tgt), gps.velocity_ned)
            vcmd, pos_loop = position_step(
                f.pos_loop, known, tgt, dt, self.config, repulsion_ned=rep, fresh=fresh
            )
            guarded = nearest_guard(
                vcmd.velocity_ned,
                known,
                self.config.avoidance,
                pairs=self._near_pairs if n > self.config.avoidance.kdtree_above else None,
            )
            att, vel_loop = velocity_step(
                f.vel_loop,
                guarded,
                gps.velocity_ned,
                f.quad.attitude_rad[:, 2],
                vcmd.yaw_rad,
                dt,
                self.config,
            )
            quad = self.model.step(f.quad, att, dt, self.rng)
            self.fleet = _Fleet(
                f.ids, quad, gps, pos_loop, vel_loop, phase, f.targets, f.climb_z, f.home
            )
        self.step_index += 1
        self.time = self.step_index * dt
        if self.allocation == "protocol" and self._run_protocol_until(self.time):
            self._targets_dirty = True
        self._metrics()

    def _repulsion(
        self, known: FloatArray, targets: FloatArray, velocities: FloatArray
    ) -> FloatArray:
        cfg = self.config.avoidance
        n = len(known)
        if n > cfg.kdtree_above:
            # Verlet list: a pair outside radius + skin at the build can only come inside
            # the radius once some drone has moved more than skin/2 since; rebuild then
            # (whatever the speeds), and at the latest every ``neighbour_every`` steps.
            stale = self._pairs is None or self._pairs_age >= self.neighbour_every
            if not stale:
                moved = known - self._pairs_at
                stale = float(np.max(np.einsum("ij,ij->i", moved, moved))) > (0.5 * self.skin) ** 2
            if stale:
                self._pairs_at = known.copy()
                found = candidate_pairs(known, cfg.threshold_m + self.skin, cfg)
                ij = np.ascontiguousarray(found.T, dtype=np.intp)  # (2, P)
                self._pairs = ij.T
                self._pairs_age = 0
                # the close subset (guard and exact minimum separation): pairs within
                # NEAR_RADIUS_M + skin now are all the pairs that can come within
                # NEAR_RADIUS_M before the next rebuild (closing speed <= skin / 0.2 s)
                cols = (known[:, 0].copy(), known[:, 1].copy(), known[:, 2].copy())
                _, _, _, d = pair_offsets(cols, ij[0], ij[1])
                near = max(NEAR_RADIUS_M, cfg.guard_radius_m) + self.skin
                self._near_pairs = np.ascontiguousarray(ij[:, d < near]).T
            self._pairs_age += 1
            pairs: PairArray | None = self._pairs
        else:
            pairs = None
        # pairs with an unknown target (climbing) use the full threshold
        safe_targets = None
        if cfg.target_aware:
            far = self._far_targets
            if len(far) != n:
                far = self._far_targets = np.asarray(
                    1e9 * (1 + np.arange(n))[:, None], dtype=np.float64
                )
            safe_targets = np.where(np.isnan(targets), far, targets)
        return repulsion_velocity(
            known,
            cfg,
            targets_ned=safe_targets,
            obstacles_ned=self._obstacle_arr if self.obstacles else None,
            obstacle_radii_m=self._obstacle_r,
            pairs=pairs,
            velocities_ned=velocities,
        )

    # ----------------------------------------------------------------- metrics

    def _nearest(self, p: FloatArray) -> FloatArray:
        return nearest_distances(p)

    def _metrics(self) -> None:
        f = self.fleet
        p = f.quad.position_ned
        n = len(p)
        safety = self.config.avoidance.safety_radius_m
        cfg = self.config.avoidance
        # exact minimum separation: every pair closer than the threshold is a candidate
        if n >= 2:
            pairs: NDArray[np.integer[Any]]
            if self._pairs is not None and n > cfg.kdtree_above:
                pairs = self._near_pairs
            else:
                pairs = candidate_pairs(p, cfg.threshold_m + self.skin, cfg)
            if len(pairs):
                work = np.float32 if n > cfg.kdtree_above else np.float64
                pc = np.ascontiguousarray(p.T, dtype=work)  # (3, N): one copy for 3 columns
                _, _, _, dist = pair_offsets(
                    (pc[0], pc[1], pc[2]),
                    np.ascontiguousarray(pairs[:, 0], dtype=np.intp),
                    np.ascontiguousarray(pairs[:, 1], dtype=np.intp),
                )
                k = int(np.argmin(dist))
                if dist[k] < self.min_separation:
                    self.min_separation = float(dist[k])
                    self.min_separation_time = self.time
                bad = dist < safety
                if np.any(bad):
                    for i, j in pairs[bad].tolist():
                        a, b = int(f.ids[i]), int(f.ids[j])
                        self.collision_pairs.add((min(a, b), max(a, b)))
        due_log = self._log_every and self.step_index % self._log_every == 0
        due_metric = self.step_index % self._metric_every == 0
        if not (due_log or due_metric):
            return
        sparse_check = n > cfg.kdtree_above and self.step_index % 50 == 0
        wanted = (due_log and self.record) or n <= 200 or sparse_check
        nearest = self._nearest(p) if wanted else None
        if n >= 2 and nearest is not None:
            m = float(nearest.min())
            if m < self.min_separation:
                self.min_separation, self.min_separation_time = m, self.time
        if due_metric:
            self._formation_metrics()
        if due_log and self.record and n:
            if nearest is None:
                nearest = self._nearest(p)
            lg = self._log
            lg["time_s"].append(np.full(n, self.time))
            lg["drone"].append(f.ids.copy())
            lg["slot"].append(self._slots.copy())
            lg["fleet_size"].append(self._sizes.copy())
            lg["position_ned"].append(p.copy())
            lg["velocity_ned"].append(f.quad.velocity_ned.copy())
            lg["yaw_rad"].append(f.quad.attitude_rad[:, 2].copy())
            lg["target_ned"].append(f.targets.copy())
            lg["nearest_m"].append(nearest)
            self._sep_t.append(self.time)
            self._sep_v.append(float(nearest.min()) if n >= 2 else math.inf)

    def _formation_metrics(self) -> None:
        f = self.fleet
        n = len(f.ids)
        if n == 0:
            return
        slots, sizes = self._slots, self._sizes
        err = np.linalg.norm(f.quad.position_ned - f.targets, axis=1)
        allocated = bool(np.all(slots >= 0))
        agreed = allocated and bool(np.all(sizes == n)) and len(np.unique(slots)) == n
        tol = self.scenario.run.formation_tolerance_m
        in_form = agreed and bool(np.all(err < tol))
        spacing = self.spacing_error(f.quad.position_ned, slots, sizes) if agreed else math.nan
        self._window.append((self.time, np.where(np.isnan(err), np.inf, err), spacing))
        horizon = self.time - 10.0 - 1e-9
        while self._window and self._window[0][0] < horizon:
            self._window.pop(0)
        if in_form:
            if self.formation_time is None:
                self.formation_time = self.time
            if self._last_change is not None:
                self.reformation.append(
                    {
                        "event_t_s": self._last_change,
                        "reformed_after_s": self.time - self._last_change,
                    }
                )
                self._last_change = None

    def spacing_error(self, positions: FloatArray, slots: IntArray, sizes: IntArray) -> float:
        """Angular spacing error (rad) of the fleet, border-following drones excluded."""
        if self._follow:
            mask = np.array([d not in self._follow for d in self.fleet.ids.tolist()])
        else:
            mask = np.ones(len(self.fleet.ids), dtype=bool)
        if np.count_nonzero(mask) < 2:
            return 0.0
        pose, offset = self._epochs[-1]
        theta = planar_bearings(positions[mask], pose, offset)
        return spacing_error(theta, slots[mask], int(sizes[0]))

    # ----------------------------------------------------------------- running

    @property
    def total_steps(self) -> int:
        """Number of control steps of the whole scenario."""
        return round(self.scenario.run.duration_s / self.dt)

    def run(
        self, steps: Callable[[range], Iterable[int]] | None = None, until_s: float | None = None
    ) -> SimResult:
        """Run the scenario (to ``until_s`` if given) and return the result.

        ``steps`` may wrap the range of step numbers, e.g. in a progress bar.  Calling
        ``run`` again continues from where the previous call stopped.
        """
        end = (
            self.total_steps if until_s is None else min(self.total_steps, round(until_s / self.dt))
        )
        todo = range(self.step_index, end)
        start = time.perf_counter()
        for _ in steps(todo) if steps is not None else todo:
            self.step()
        self.wall_s += time.perf_counter() - start
        return self.result()

    def summary(self) -> dict[str, Any]:
        """The summary of the issue's ``--json`` (keys fixed), plus a few extras."""
        window = self._window
        errs = [e for _, e, _ in window]
        n = len(self.fleet.ids)
        if errs and n:
            stack = np.concatenate(errs)
            finite = np.isfinite(stack)
            rms = float(np.sqrt(np.mean(stack[finite] ** 2))) if np.all(finite) else math.inf
            mx = float(np.max(stack)) if len(stack) else math.inf
        else:
            rms = mx = math.inf if n else 0.0
        spac = [s for _, _, s in window]
        spacing_max = (
            math.degrees(max(spac)) if spac and not any(math.isnan(s) for s in spac) else math.inf
        )
        slots, sizes = self._beliefs() if n else (np.zeros(0, np.int64), np.zeros(0, np.int64))
        distinct = bool(
            n == 0 or (np.all(slots >= 0) and len(np.unique(slots)) == n and np.all(sizes == n))
        )
        sim_s = self.time
        messages = self.medium.stats.sent if self.medium is not None else 0
        return {
            "drones_final": n,
            "time_to_formation_s": self.formation_time,
            "formation_error_m": {"rms": rms, "max": mx},
            "spacing_error_deg": {"max": spacing_max},
            "min_separation_m": self.min_separation,
            "collisions": len(self.collision_pairs),
            "messages": messages,
            "realtime_factor": sim_s / self.wall_s if self.wall_s > 0 else math.inf,
            "slots_distinct": distinct,
        }

    def result(self) -> SimResult:
        """The run's :class:`SimResult` (summary, log, shapes, events)."""
        lg = self._log
        if lg["time_s"]:
            traj = Trajectory(
                np.concatenate(lg["time_s"]),
                np.concatenate(lg["drone"]),
                np.concatenate(lg["slot"]),
                np.concatenate(lg["fleet_size"]),
                np.concatenate(lg["position_ned"]),
                np.concatenate(lg["velocity_ned"]),
                np.concatenate(lg["yaw_rad"]),
                np.concatenate(lg["target_ned"]),
                np.concatenate(lg["nearest_m"]),
            )
        else:
            z = np.zeros(0)
            zi = np.zeros(0, dtype=np.int64)
            traj = Trajectory(
                z, zi, zi, zi, np.zeros((0, 3)), np.zeros((0, 3)), z, np.zeros((0, 3)), z
            )
        summary = self.summary()
        summary["extra"] = {
            "min_separation_time_s": self.min_separation_time,
            "reformation": self.reformation,
            "protocol": self._protocol_name,
            "allocation": self.allocation,
            "simulated_s": self.time,
            "wall_s": self.wall_s,
            "rejected_datagrams": int(sum(getattr(a, "rejected", 0) for a in self.agents.values())),
        }
        return SimResult(
            summary,
            traj,
            self.base_shape,
            self._shape_for_epoch(len(self._epochs) - 1),
            self.scenario.reference,
            list(self.event_log),
            list(self.obstacles),
            (np.asarray(self._sep_t), np.asarray(self._sep_v)),
            np.asarray(self._epochs[-1][1], dtype=np.float64).copy(),
        )


# ------------------------------------------------------------------------- helpers


def _describe(ev: Event) -> str:
    if ev.kind == "leave":
        return f"{ev.count} leave" + (" (silent)" if ev.silent else "")
    if ev.kind == "join":
        return f"{ev.count} join"
    if ev.kind == "obstacle":
        return f"obstacle r={ev.radius_m:g} m"
    if ev.kind == "pose":
        return "new pose"
    return f"drone {ev.drone} follows the border at {ev.rate_deg_s:g}°/s"


def _concat_hs(a: HoltState, b: HoltState) -> HoltState:
    return HoltState(
        np.concatenate([a.level, b.level]),
        np.concatenate([a.trend, b.trend]),
        np.concatenate([a.elapsed, b.elapsed]),
    )


def _select_hs(a: HoltState, keep: NDArray[np.bool_]) -> HoltState:
    return HoltState(a.level[keep], a.trend[keep], a.elapsed[keep])


def _concat_pos_loop(a: PositionLoopState, b: PositionLoopState) -> PositionLoopState:
    return PositionLoopState(
        _concat_hs(a.distance, b.distance),
        _concat_hs(a.bearing, b.bearing),
        PIDState(
            np.concatenate([a.pid.integral, b.pid.integral]),
            np.concatenate([a.pid.previous_error, b.pid.previous_error]),
            a.pid.started and b.pid.started,
        ),
    )


def _select_pos_loop(a: PositionLoopState, keep: NDArray[np.bool_]) -> PositionLoopState:
    return PositionLoopState(
        _select_hs(a.distance, keep),
        _select_hs(a.bearing, keep),
        PIDState(a.pid.integral[keep], a.pid.previous_error[keep], a.pid.started),
    )

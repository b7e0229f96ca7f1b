"""The vectorised multi-drone world: one drone core per drone, physics and control vectorised.

One :class:`World` runs one :class:`~encircle.sim.scenario.Scenario`.  Every drone is a
:class:`~encircle.drone.DroneCore`, the same object a real drone's process hosts: it
runs the allocation protocol, adopts pose epochs, decides its flight phase and its
failsafes, follows the border and maps its slot to a target.  The world is its host:

* it carries the cores' datagrams over the seeded medium of :mod:`encircle.sim.network`
  and calls a core only when something is due for it (a delivery, its ``next_deadline``,
  or a vehicle event that matters to it, e.g. its climb is done): one protocol event loop
  (:class:`encircle.sim.loop.ProtocolLoop`);
* the continuous work is vectorised over all drones: each control step (``[run]
  control_hz``) calls
  :func:`encircle.control.formation_step` once for the whole fleet, with the references
  the cores decided (:func:`encircle.drone.core.references_for`) and the targets of
  :func:`encircle.shapes.targets.slot_targets`, then the velocity loop and the quadrotor
  model.

Rows of (N, 3) arrays hold the drones (true state, GPS output, loop state); the fleet
changes size only at events (leave, join).  Neighbour state for avoidance: with
``[network] state = "medium"`` each drone's state datagrams travel a
:class:`~encircle.sim.network.StateChannel` (same loss, delay, duplication; near pairs only)
and avoidance acts on what each drone received (the default); with ``"direct"`` (a
simplification listed in docs/flight.md) each drone sees its neighbours' latest GPS fix.
A pose broadcast is sent through the medium (an operator node, repeated five times 0.5 s
apart), so a drone that misses every copy keeps the old pose.
"""

from __future__ import annotations

import math
import random
import time
from collections.abc import Callable, Hashable, Iterable
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from encircle.control import (
    ControllerConfig,
    Obstacles,
    PIDState,
    PositionLoopState,
    VelocityCommand,
    formation_step,
    velocity_step,
)
from encircle.control.avoidance import search_radius
from encircle.control.keepout import KeepOut
from encircle.control.smoothing import HoltState
from encircle.drone import (
    Broadcast,
    CommandKind,
    CoreConfig,
    DirectAgent,
    DroneCore,
    Failsafe,
    Land,
    Log,
    OperatorCommand,
    Phase,
    ReturnHome,
    fix_plausible,
    heights_agree,
)
from encircle.drone.core import (
    HOME_RADIUS_M,
    PHASE_CODES,
    ReliefStatus,
    references_for,
)
from encircle.errors import ProtocolError
from encircle.geo import geodetic_to_ned
from encircle.mission import Mission
from encircle.protocol import (
    DEFAULT_PROTOCOL,
    PROTOCOLS,
    Agent,
    Message,
    PoseMessage,
    encode,
)
from encircle.protocol._order import stable_argsort_float, stable_argsort_int
from encircle.protocol.gossip_rank import BeatBoard, ClaimBoard, GossipRankAgent
from encircle.protocol.messages import (
    BeatMessage,
    ClaimMessage,
    FlightPhase,
    StateMessage,
    decode_cached,
)
from encircle.shapes import AnyShape, Pose
from encircle.shapes.targets import slot_targets
from encircle.sim.heard import HeardRows
from encircle.sim.loop import ProtocolLoop
from encircle.sim.metrics import nearest_distances, planar_bearings, spacing_error
from encircle.sim.neighbours import NEAR_RADIUS_M, VerletList
from encircle.sim.network import (
    BatchedMedium,
    BroadcastMedium,
    Delivery,
    NetworkConfig,
    StateChannel,
    Window,
)
from encircle.sim.recorder import SimResult, Trajectory
from encircle.sim.scenario import Event, Scenario, check_protocol_fleet, controller_config
from encircle.sim.takeoff import takeoff_positions
from encircle.vehicle.base import VehicleState
from encircle.vehicle.model import (
    BatteryConfig,
    BatteryState,
    GpsState,
    QuadrotorModel,
    QuadrotorParams,
    QuadState,
    hold_velocity,
)

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

__all__ = ["OPERATOR", "SimResult", "Trajectory", "World", "takeoff_positions"]

#: The reasons of the cores' failsafes, as their actions carry them (reported in the events).
_FAILSAFES = frozenset(f.value for f in Failsafe)
#: Node id of the operator (ground station) on the medium.
OPERATOR = "operator"
#: Period (s) of each drone's state datagram with ``[network] state = "medium"`` (the
#: runtime's default ``CoreConfig.state_period_s``).
STATE_PERIOD_S = 0.1
#: A neighbour unheard this long (s) is dropped from avoidance (the runtime's default
#: ``CoreConfig.neighbour_timeout_s``).
NEIGHBOUR_TIMEOUT_S = 3.0
#: State copies are simulated to every drone within the avoidance search radius plus
#: this margin (m): 0.3 s (three state periods) of two drones closing at 8 m/s each.
STATE_MARGIN_M = 5.0


def _phase_table(phases: tuple[Phase, ...]) -> NDArray[np.bool_]:
    """(phase codes,) True at the codes of ``phases`` (a row's phase code indexes it)."""
    table = np.zeros(len(PHASE_CODES), dtype=bool)
    table[[PHASE_CODES[p] for p in phases]] = True
    table.flags.writeable = False
    return table


#: by phase code: flying in the formation (forming, following, holding)
_FLYING_CODE = _phase_table((Phase.FORMING, Phase.FOLLOWING, Phase.HOLDING))
#: by phase code: a member of the formation (not returning, landing or gone)
_MEMBER_CODE = ~_phase_table((Phase.RETURNING, Phase.LANDING, Phase.LEFT))


@dataclass
class _Fleet:
    """Per-drone arrays (rows aligned) of the drones currently in the world."""

    ids: IntArray
    quad: QuadState
    gps: GpsState
    pos_loop: PositionLoopState
    vel_loop: PIDState

    def select(self, keep: NDArray[np.bool_]) -> _Fleet:
        return _Fleet(
            self.ids[keep],
            self.quad.select(keep),
            self.gps.select(keep),
            _select_pos_loop(self.pos_loop, keep),
            PIDState(
                self.vel_loop.integral[keep],
                self.vel_loop.previous_error[keep],
                self.vel_loop.started,
            ),
        )


class World:
    """A multi-drone simulation of one scenario (see the module docstring).

    Parameters
    ----------
    scenario : Scenario
    controller : ControllerConfig, optional
        Gains; avoidance comes from the scenario.
    allocation : {"protocol", "direct"}
        "protocol" (default): the protocol agents over the medium.  "direct": each drone
        core is handed slot = rank, fleet size = N (no messages) — only for speed
        benchmarks of the flight part; never used by ``simulate``/``demo``/``reproduce``.
    record : bool
        Keep the sampled log (off for benchmarks).
    neighbour_skin_m, neighbour_every : float, int
        Verlet list for large fleets (see :class:`encircle.sim.neighbours.VerletList`).
    tap : iterable of int
        Drones whose core inputs are recorded in :attr:`taps` (they always take the
        per-datagram path): ``("boot", t, (seed, first vehicle state))``, ``("start", t,
        None)``, ``("datagram", t, payload)``, ``("tick", t, None)``, ``("vehicle", t,
        state)``, and for a relief ``("relieve", t, None)`` and the states the host hands
        it, ``("state", t, (sender, StateMessage))``.
    bulk : bool
        True (default): the batched medium, and gossip-rank BEATs that change nothing
        applied to all their receivers at once (:class:`~encircle.protocol.gossip_rank.
        BeatBoard`).  False: one call per delivered copy (the reference path; same seeded
        draws, same events, same results).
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
        tap: Iterable[int] = (),
        bulk: bool = True,
    ) -> None:
        if allocation not in ("protocol", "direct"):
            raise ValueError(f"allocation must be 'protocol' or 'direct', got {allocation!r}")
        self.scenario = scenario
        # the scenario's own controller ([paper] reproduction: the paper's position loop)
        base = controller if controller is not None else controller_config(scenario)
        self.config = replace(base, avoidance=scenario.avoidance)
        self.allocation = allocation
        self.record = record
        self.dt = scenario.run.dt_s
        self.time = 0.0
        self.step_index = 0
        ground_z = scenario.fleet.ground_below_m
        self.ground_z = ground_z
        self.energy = scenario.energy
        params = QuadrotorParams(
            ground_z_ned=ground_z,
            wind=scenario.wind,
            gps=scenario.gps,
            battery=self.energy.battery if self.energy is not None else BatteryConfig(),
        )
        self.model = QuadrotorModel(params)
        # the vehicles' compiled loops (a fleet of FLEET_FROM or more), loaded now and not
        # at the first step
        from encircle.vehicle import _kernels

        _kernels.warm()
        self.rng = np.random.default_rng(scenario.run.seed)
        self._py_rng = random.Random(scenario.run.seed)
        self.neighbours = VerletList(self.config.avoidance, neighbour_skin_m, neighbour_every)
        #: inputs of the tapped drones' cores, in order: (kind, time, data), for replays
        self.taps: dict[int, list[tuple[str, float, Any]]] = {d: [] for d in tap}
        #: the inputs and outputs of the last control step (for differential tests)
        self.last_control: dict[str, Any] = {}
        #: with taps, the last step's fixes: time, ids, positions, velocities, fresh
        self.last_fixes: dict[str, Any] = {}
        self._pose_repeats: list[tuple[float, PoseMessage]] = []

        # shapes: pose epochs (pose, centre of the shape in the world frame)
        self.base_shape = scenario.shape
        self.mission = Mission(scenario.reference, scenario.shape)
        self._epochs: list[tuple[Pose, FloatArray]] = [(scenario.shape.pose, np.zeros(3))]
        self._shape_cache: dict[int, AnyShape] = {}
        self.obstacles: list[tuple[tuple[float, float, float], float]] = []
        self._obstacles = Obstacles.none()

        # drone cores, network
        self._next_id = 0
        self._launched = 0
        self.cores: dict[int, DroneCore] = {}
        self._boot_queue: list[int] = []  # drones waiting for their turn to join
        self._sequential_boot = False
        self.medium: BroadcastMedium | None = None
        self.bulk = bulk
        #: cores poll their protocol events once per physics step ([network] events)
        self._step_events = scenario.network.events == "step"
        self._poll_time = 0.0
        self._outbox: list[tuple[Hashable, bytes, int]] = []  # sent during a poll
        # moves with every send, deadline and removal: a poll at the instant of the last
        # one, with nothing moved since, has nothing to do (see step())
        self._proto_moves = 0
        self._polled: tuple[float, int] | None = None  # (time, _proto_moves) of the last
        self._board: BeatBoard | None = None
        self._claims: ClaimBoard | None = None  # the initial cohort's CLAIMs in bulk
        self._operator_row = -1  # the medium row of the operator node
        self._mrow: dict[int, int] = {}  # drone -> medium row (drones seen by _execute)
        self._bulk_ok = np.zeros(0, dtype=bool)  # medium row -> may take the bulk path
        self._bulk_in = np.zeros(0, dtype=np.int64)  # medium row -> copies taken in bulk
        self._loop: ProtocolLoop | None = None
        self._protocol_name: str | None = None
        name = scenario.fleet.protocol or DEFAULT_PROTOCOL
        info = PROTOCOLS[name]
        climb = min(5.0, max(ground_z, 2.0))
        self.core_config = CoreConfig(
            protocol=name,
            fleet_size=scenario.fleet.drones if info.needs_fleet_size else None,
            protocol_options=scenario.protocol_options,
            takeoff_m=climb,
            reached_m=0.5,
            min_height_m=None,
            state_period_s=None,  # state is shared directly (see the module docstring)
            pose_rebroadcast_s=None,  # the operator node repeats poses instead
            neighbour_timeout_s=None,
            position_timeout_s=None,
            reserve_pct=self.energy.reserve_pct if self.energy is not None else None,
            swap_pct=self.energy.swap_pct if self.energy is not None else None,
            spacing=scenario.shape_spec.spacing,
            keep_out_margin_m=(
                scenario.shape_spec.keep_out_margin_m if scenario.shape_spec.keep_out else None
            ),
            controller=self.config,
        )
        # batteries and spares (only with a [battery] table)
        self._battery: BatteryState | None = None
        self._told_reserve = np.zeros(0, dtype=bool)
        self._told_swap = np.zeros(0, dtype=bool)
        #: drones flying as reliefs (DroneCore.relieve) that have not taken a slot yet
        self._reliefs: set[int] = set()
        self.hand_overs = 0
        self.spares_ready = self.energy.spares if self.energy is not None else 0
        self._recharging: list[float] = []  # times at which landed drones are charged
        self.swaps = 0
        self.energy_used_wh = 0.0
        self.depleted = 0
        self.slot_target = scenario.fleet.drones
        self.slot_gap_s = 0.0
        self._gap_since: float | None = None
        #: one row a second: (t s, formation members, drones in place, RMS error m,
        #: nearest distance m, swaps so far)
        self.series: list[tuple[float, int, int, float, float, int]] = []
        #: drones that entered the keep-out interior (less its margin) after their climb
        self.interior_violations = 0
        self._inside: set[int] = set()
        self._keep_outs: dict[int, KeepOut] = {}
        if allocation == "protocol":
            self._setup_network(name)
        self.state_channel: StateChannel | None = None
        self._state_every = max(1, round(STATE_PERIOD_S / self.dt))
        #: steps per control step (``[run] control_hz``); between them the velocity
        #: setpoints are held, as the autopilot holds the runtime's last one
        self._control_every = scenario.run.control_every
        self._held: tuple[VelocityCommand, NDArray[np.int64]] | None = None  # (command, ids)
        self._held_step = 0
        self._purged_at = 0  # the step the state channel last forgot stale entries
        self._fresh_seen = np.zeros(0, dtype=bool)  # fixes since the last control step
        self._state_radius = 0.0  # m: heard neighbours farther than this are not used
        # (epoch, fleet size) -> (targets (size, 3) m, computed (size,)) of heard slots
        self._target_cache: dict[tuple[int, int], tuple[FloatArray, NDArray[np.bool_]]] = {}
        if scenario.network.state == "medium":
            net = scenario.network
            state_cfg = NetworkConfig(
                loss=net.loss,
                delay_s=(net.delay_ms[0] / 1000.0, net.delay_ms[1] / 1000.0),
                duplicate=net.duplicate,
                reorder=net.reorder,
                range_m=net.range_m,
            )
            av = self.config.avoidance
            self._state_radius = max(search_radius(av), av.guard_radius_m, NEAR_RADIUS_M)
            reach = self._state_radius + STATE_MARGIN_M
            self.state_channel = StateChannel(state_cfg, scenario.run.seed, reach_m=reach)
            self._heard = HeardRows(
                self.state_channel,
                self._state_radius,
                av.guard_radius_m,
                NEIGHBOUR_TIMEOUT_S,
                extrapolate_s=av.extrapolate_max_s,
            )
        self._changed = False  # the fleet changed (rows added/removed): refresh all rows
        self._dirty: set[int] = set()  # drones whose core's decisions changed

        # per-row views of the cores' decisions (refreshed when a core's revision moves)
        self._revisions: dict[int, int] = {}
        self._slots = np.zeros(0, dtype=np.int64)
        self._sizes = np.zeros(0, dtype=np.int64)
        self._phase = np.zeros(0, dtype=np.int8)
        self._climbing = np.zeros(0, dtype=bool)  # in TAKEOFF, climb not yet reported
        # each row's last fix its core accepted (m NED, s) and whether its latest was refused
        self._fix_ned: FloatArray = np.zeros((0, 3))
        self._fix_s: FloatArray = np.zeros(0)
        self._refused = np.zeros(0, dtype=bool)
        self._apart_since: FloatArray = np.zeros(0)  # heights apart since (s; NaN: together)
        self._height_fs = np.zeros(0, dtype=bool)  # in the height_disagreement failsafe
        self._apart_rows = False  # some row's _apart_since is set
        self._epoch_rows = np.zeros(0, dtype=np.int64)
        self._following = np.zeros(0, dtype=bool)
        self.targets: FloatArray = np.zeros((0, 3))
        self._references: FloatArray = np.zeros((0, 3))
        self._commanded = np.zeros(0, dtype=bool)
        self._priority: FloatArray = np.zeros((0, 3))
        self._top_z = np.zeros(0)
        self._homes: FloatArray = np.zeros((0, 3))
        self._holds: FloatArray = np.zeros((0, 3))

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
    def agents(self) -> dict[int, Agent]:
        """The protocol agent of every drone core that has joined (id -> agent)."""
        return {d: c.agent for d, c in self.cores.items() if c.agent is not None}

    @property
    def _net(self) -> BroadcastMedium:
        assert self.medium is not None, "no network: slots are allocated directly"
        return self.medium

    def _setup_network(self, name: str) -> None:
        check_protocol_fleet(self.scenario, name)
        net = self.scenario.network
        info = PROTOCOLS[name]
        cfg = NetworkConfig(
            loss=net.loss,
            delay_s=(net.delay_ms[0] / 1000.0, net.delay_ms[1] / 1000.0),
            duplicate=net.duplicate,
            reorder=net.reorder,
            total_order=info.assumes_total_order,
            range_m=net.range_m,
        )
        if self.bulk:
            # a poll takes the copies due since the last step: buckets a step wide
            bucket = self.dt if self._step_events else 0.001
            self.medium = BatchedMedium(cfg, seed=self.scenario.run.seed, bucket_s=bucket)
            if name == GossipRankAgent.name:
                self._board = BeatBoard()
                if self._step_events:
                    self._claims = ClaimBoard()
        else:
            self.medium = BroadcastMedium(cfg, seed=self.scenario.run.seed)
        self.medium.add_node(OPERATOR)
        self._operator_row = int(self.medium.index_of([OPERATOR])[0])
        self._loop = ProtocolLoop(self.medium, respin_s=self.dt)
        self._protocol_name = name
        # paper-dynamic assumes enough time between two joins for a consensus (§3.2)
        self._sequential_boot = info.assumes_total_order

    def _empty_fleet(self) -> _Fleet:
        z3 = np.zeros((0, 3))
        return _Fleet(
            ids=np.zeros(0, dtype=np.int64),
            quad=QuadState.at_rest(z3),
            gps=GpsState(z3, z3, z3, np.zeros(0)),
            pos_loop=PositionLoopState.start(z3),
            vel_loop=PIDState.zeros(0),
        )

    def _spawn(self, count: int) -> None:
        home = self.scenario.fleet.ground_positions(count, self._launched, self.scenario.run.seed)
        self._launched += count
        ids = np.arange(self._next_id, self._next_id + count, dtype=np.int64)
        self._next_id += count
        pos = np.concatenate([home, np.full((count, 1), self.ground_z)], axis=1)
        yaw = np.arctan2(-pos[:, 1], -pos[:, 0])
        quad = QuadState.at_rest(pos, yaw, armed=True)
        gps = self.model.gps_start(quad, self.rng)
        f = self.fleet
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
        )
        if self.energy is not None:
            soc = np.full(count, self.energy.start_pct / 100.0)
            if self._launched == count and self.energy.start_spread_pct > 0:  # first take-off
                draw = np.random.default_rng(self.scenario.run.seed + 104729).uniform(size=count)
                soc -= draw * self.energy.start_spread_pct / 100.0
            fresh_packs = self.model.battery_start(count, soc=soc)
            self._battery = (
                fresh_packs if self._battery is None else self._battery.concat(fresh_packs)
            )
            self._told_reserve = np.concatenate([self._told_reserve, np.zeros(count, bool)])
            self._told_swap = np.concatenate([self._told_swap, np.zeros(count, bool)])
        for k, d in enumerate(ids.tolist()):
            agent: Agent | None = None
            if self.allocation == "direct":
                agent = DirectAgent(0, 1, now=self.time)
            core = DroneCore(
                self.mission,
                self.core_config,
                rng=random.Random(seed := self._py_rng.getrandbits(64)),
                now=self.time,
                agent=agent,
            )
            self.cores[d] = core
            first = self._vehicle_state(len(f.ids) + k, quad_row=k, quad=quad)
            if d in self.taps:
                self.taps[d].append(("boot", self.time, (seed, first)))
            core.on_vehicle(first, self.time)
            if self.allocation == "protocol":
                self._net.add_node(d)
                if self._sequential_boot:
                    self._boot_queue.append(d)
                    continue
            self._boot(d)
        new = [self.cores[d] for d in ids.tolist()]  # the fixes their cores accepted
        nan3 = np.full(3, np.nan)
        fixes = [c.position_ned if c.position_ned is not None else nan3 for c in new]
        self._fix_ned = np.concatenate([self._fix_ned, np.array(fixes).reshape(count, 3)])
        self._fix_s = np.concatenate([self._fix_s, [c.position_s for c in new]])
        self._refused = np.concatenate([self._refused, np.zeros(count, dtype=bool)])
        self._apart_since = np.concatenate([self._apart_since, np.full(count, np.nan)])
        self._height_fs = np.concatenate([self._height_fs, np.zeros(count, dtype=bool)])
        self.neighbours.invalidate()
        if self.allocation == "direct":
            self._direct_allocation()
        self._changed = True
        self._refresh()

    def _vehicle_state(
        self, row: int, *, quad_row: int | None = None, quad: QuadState | None = None
    ) -> VehicleState:
        """The VehicleState a core sees for fleet row ``row`` (measured position)."""
        gnss = math.nan  # a drone not yet in the fleet: no fix of its own yet
        if quad is not None and quad_row is not None:
            p = quad.position_ned[quad_row]
            v = quad.velocity_ned[quad_row]
            att = quad.attitude_rad[quad_row]
        else:
            p = self.fleet.gps.position_ned[row]
            v = self.fleet.gps.velocity_ned[row]
            att = self.fleet.quad.attitude_rad[row]
            gnss = float(self.fleet.gps.fix_ned[row, 2])
        return VehicleState(
            self.time, p.copy(), v.copy(), att.copy(), True, True, True, gnss_down_m=gnss
        )

    def _boot(self, drone: int) -> None:
        """Start drone ``drone``'s core now: it joins the fleet and takes off."""
        if drone in self.taps:
            self.taps[drone].append(("start", self.time, None))
        self._execute(drone, self.cores[drone].start(self.time))
        self._reschedule(drone)

    def _boot_when_quiet(self) -> None:
        """Start the next queued core once every running agent is settled and agrees.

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
        for d in drones:
            core = self.cores.pop(d)
            if self.allocation != "protocol":
                continue
            self._revisions.pop(d, None)
            assert self._loop is not None
            self._loop.forget(d)
            self._proto_moves += 1
            if d in self._boot_queue:  # never joined: nothing to announce
                self._boot_queue.remove(d)
                self._net.remove_node(d)
                continue
            if silent:
                self._net.crash(d)
            else:
                self._execute(d, core.leave(self.time))
                self._flush_outbox()  # the goodbye goes out before the node goes
                self._net.remove_node(d)
        if self.state_channel is not None and not silent:  # neighbours mark it departed
            self.state_channel.forget(np.asarray(drones, dtype=np.int64))
        self.fleet = self.fleet.select(keep)
        self._fix_ned, self._fix_s = self._fix_ned[keep], self._fix_s[keep]
        self._refused = self._refused[keep]
        self._apart_since, self._height_fs = self._apart_since[keep], self._height_fs[keep]
        if self._battery is not None:
            self._battery = self._battery.select(keep)
            self._told_reserve = self._told_reserve[keep]
            self._told_swap = self._told_swap[keep]
        self.neighbours.invalidate()
        if self.allocation == "direct":
            self._direct_allocation()
        self._changed = True
        self._refresh()

    def _direct_allocation(self) -> None:
        n = len(self.fleet.ids)
        for k, d in enumerate(self.fleet.ids.tolist()):
            agent = self.cores[d].agent
            assert isinstance(agent, DirectAgent)
            agent.assign(k, n)
            self._execute(d, self.cores[d].refresh(self.time))

    # ----------------------------------------------------------------- protocol

    def _execute(self, drone: int, actions: list[Any]) -> None:
        """Carry out a core's actions (the simulator's side of the host contract)."""
        core = self.cores.get(drone)
        agent = core.agent if core is not None else None
        if (
            self._board is not None
            and isinstance(agent, GossipRankAgent)
            and drone not in self._mrow
        ):
            self._attach(drone, agent)
        for a in actions:
            if isinstance(a, Broadcast):
                self._send(drone, a.payload, a.message)
            elif isinstance(a, Log) and a.event in ("failsafe", "failsafe_cleared"):
                what = a.event.replace("_", " ")
                self.event_log.append((self.time, f"drone {drone} {what} ({a.fields['reason']})"))
            elif isinstance(a, (Land, ReturnHome)) and a.reason in _FAILSAFES:
                how = "lands" if isinstance(a, Land) else "returns home"
                self.event_log.append((self.time, f"drone {drone} {how} ({a.reason})"))
        if core is not None and self._revisions.get(drone) != core.revision:
            self._dirty.add(drone)

    def _attach(self, drone: int, agent: GossipRankAgent) -> None:
        """Let ``drone``'s agent take BEATs in bulk (once, when its core has an agent)."""
        assert self._board is not None
        row = int(self._net.index_of([drone])[0])
        self._mrow[drone] = row
        self._board.attach(agent, row)
        if self._bulk_ok.size <= row:
            size = max(16, 2 * (row + 1))
            ok = np.zeros(size, dtype=bool)
            ok[: self._bulk_ok.size] = self._bulk_ok
            cnt = np.zeros(size, dtype=np.int64)
            cnt[: self._bulk_in.size] = self._bulk_in
            self._bulk_ok, self._bulk_in = ok, cnt
        self._bulk_ok[row] = drone not in self.taps
        if self._claims is not None and drone not in self.taps:
            self._claims.attach(agent, row)

    def _send(self, sender: Hashable, payload: bytes, message: Message | None = None) -> None:
        """Broadcast ``payload``; a BEAT is decoded once here and tagged for the board.

        With ``[network] events = "step"`` the datagram waits in the outbox until the
        poll at this instant ends (:meth:`_flush_outbox`): every datagram of a poll is
        drawn on the medium at once."""
        net = self._net
        self._proto_moves += 1
        tag = -1
        board = self._board
        if (
            isinstance(net, BatchedMedium)
            and board is not None
            and isinstance(sender, int)
            and sender in self._mrow
        ):
            msg = message
            if not isinstance(msg, (BeatMessage, ClaimMessage)):  # none, or another kind
                try:
                    msg = decode_cached(payload)
                except ProtocolError:
                    msg = None
            if isinstance(msg, BeatMessage):
                tag = board.record(msg, self._mrow[sender])
            elif isinstance(msg, ClaimMessage) and self._claims is not None:
                tag = self._claims.record(msg, self._mrow[sender])
        if self._step_events:
            self._outbox.append((sender, payload, tag))
        elif isinstance(net, BatchedMedium):
            net.broadcast(sender, payload, self.time, tag)
        else:
            net.broadcast(sender, payload, self.time)

    def _flush_outbox(self) -> None:
        if self._outbox:
            sends, self._outbox = self._outbox, []
            self._net.broadcast_many(sends, self.time)

    def _reschedule(self, drone: int) -> None:
        self._proto_moves += 1
        if self._loop is not None:
            core = self.cores.get(drone)
            self._loop.schedule(drone, core.next_deadline if core is not None else None)

    def _broadcast(self, sender: Hashable, msg: Message) -> None:
        self._send(sender, encode(msg))

    def _deliver_one(self, d: Hashable, payload: bytes, now: float) -> None:
        """One copy, per-datagram: decoded (memoised), handed to the receiver's core."""
        self._deliver_many(d, [payload], now)

    def _deliver_many(self, d: Hashable, payloads: list[bytes], now: float) -> None:
        """Copies seen by one receiver at one poll, in arrival order, handed to its core
        one by one; its actions are carried out after the last."""
        if not isinstance(d, int):
            return  # the operator's node
        core = self.cores.get(d)
        if core is None or core.agent is None:
            return
        if self._claims is not None:
            row = self._mrow.get(d)
            if row is not None:
                self._claims.quit(row)
        saved = self.time
        self.time = max(now, saved)
        tap = self.taps.get(d)
        items: list[tuple[Message | None, bytes]] = []
        for payload in payloads:
            try:
                msg: Message | None = decode_cached(payload)
            except ProtocolError:
                msg = None
            if tap is not None:
                tap.append(("datagram", self.time, payload))
            items.append((msg, payload))
        self._execute(d, core.on_messages(items, None, self.time))
        self._reschedule(d)
        self.time = saved

    def _deliver(self, deliveries: list[Delivery], now: float) -> None:
        if not self._step_events:
            for delivery in deliveries:
                self._deliver_one(delivery.receiver, delivery.payload, now)
            return
        # a poll: receivers in medium-row order, each with its copies in arrival order
        index = self._net.index_of([dv.receiver for dv in deliveries])
        groups: dict[int, list[bytes]] = {}
        for row, dv in zip(index.tolist(), deliveries, strict=True):
            groups.setdefault(row, []).append(dv.payload)
        nodes = self._net._nodes
        for row in sorted(groups):
            self._deliver_many(nodes[row], groups[row], now)

    def _poll_window(self, win: Window) -> int:
        """A poll (``[network] events = "step"``): every copy of ``win`` is seen at the
        poll time.  Receivers whose every copy is a CLAIM of the initial cohort that the
        claim board can take get them in bulk (:class:`~encircle.protocol.gossip_rank.
        ClaimBoard`).  Per other receiver, the copies before its first one that the BEAT
        board cannot take (a BEAT with another digest, a CLAIM, a FULL ...) go to the
        board in bulk; that copy and the receiver's later ones go to its core in arrival
        order.  The receivers are handled in row order (as :meth:`_deliver` does on the
        per-datagram path).  ``win`` may come in any order (the bulk effects commute);
        the rest is put in arrival order first.  Returns ``len(win)``."""
        k = len(win)
        r, tags = win.receivers, win.tags
        live = win.live
        claimed: list[tuple[int, int]] = []
        claims = self._claims
        if claims is not None and claims.active:
            taken = claims.take(r, tags, live)
            if taken.any():
                claimed = claims.apply(r[taken], tags[taken])
                live = live & ~taken
        times = np.full(k, self._poll_time)
        elig = self._bulk_eligible(win, times) | ~live  # a dropped copy: nothing
        if elig.all():
            sel = live if claimed else slice(None)
            self._apply_bulk(r[sel], tags[sel], times[sel])
            self._claims_heard(claimed)
            return k
        order = stable_argsort_float(win.times)  # the delivery order
        r, tags, elig = r[order], tags[order], elig[order]
        live, win_batches = live[order], win.batches[order]
        bad = np.flatnonzero(~elig)
        rows, first = np.unique(r[bad], return_index=True)
        cut = np.full(int(r.max()) + 1, k, dtype=np.int64)
        cut[rows] = bad[first]
        bulk = np.arange(k) < cut[r]
        if bulk.any():
            sel = bulk & live
            self._apply_bulk(r[sel], tags[sel], times[sel])
        rest = np.flatnonzero(~bulk & live)
        rest = rest[stable_argsort_int(r[rest])]
        if not rest.size:
            self._claims_heard(claimed)
            return k
        nodes = self._net._nodes
        rr = r[rest]
        cuts = np.flatnonzero(rr[1:] != rr[:-1]) + 1
        payloads = win.payloads
        batches = win_batches[rest].tolist()
        bounds = [0, *cuts.tolist(), rest.size]
        pending = iter(claimed)  # claim receivers, merged in row order with the rest
        nxt = next(pending, None)
        for a, b, row in zip(bounds[:-1], bounds[1:], rr[bounds[:-1]].tolist(), strict=True):
            while nxt is not None and nxt[0] < row:
                self._claims_heard([nxt])
                nxt = next(pending, None)
            if b > a:
                self._deliver_many(nodes[row], [payloads[x] for x in batches[a:b]], self._poll_time)
        if nxt is not None:
            self._claims_heard([nxt, *pending])
        return k

    def _claims_heard(self, claimed: list[tuple[int, int]]) -> None:
        """Hand each receiver (medium row, copies) of the claim board's last apply its
        new keys, then let its core see them (as :meth:`_deliver_many` does)."""
        if not claimed:
            return
        claims = self._claims
        assert claims is not None
        nodes = self._net._nodes
        now = self._poll_time
        saved = self.time
        self.time = max(now, saved)
        for row, count in claimed:
            d = nodes[row]
            core = self.cores.get(d) if isinstance(d, int) else None
            if core is None or core.agent is None:
                continue
            assert isinstance(d, int)
            claimed_before = core.agent.slot is not None
            claims.materialise(row, self.time)
            out = core.on_claims_heard(count, self.time)
            if claimed_before or out or self._revisions.get(d) != core.revision:
                self._execute(d, out)
                self._reschedule(d)
            # else: a drone that has not claimed yet only learnt keys - no action, no
            # decision, the same deadline (its claim time): nothing to carry out
        self.time = saved

    def _bulk_eligible(self, win: Window, times: FloatArray) -> NDArray[np.bool_]:
        """(K,) the copies of ``win`` (seen at ``times`` (K,) s) the board may take: to a
        live, attached, untapped drone and changing nothing its core would see, or to the
        operator (whose copies change nothing)."""
        board = self._board
        assert board is not None
        r = win.receivers
        ok_rows = self._bulk_ok
        allowed = win.live & (r < ok_rows.size)
        allowed &= ok_rows[np.where(allowed, r, 0)]
        elig = allowed & board.eligible(r, win.tags, times)
        return np.asarray(elig | (r == self._operator_row))

    def _deliver_window(self, win: Window) -> int:
        """Handle a prefix of ``win`` in order: runs of BEATs that change nothing go to
        the board at once, every other copy to its receiver's core (see
        :class:`~encircle.sim.loop.ProtocolLoop`); returns the number of copies handled."""
        net = self._net
        assert isinstance(net, BatchedMedium)
        k = len(win)
        r, tags, times = win.receivers, win.tags, win.times
        elig = self._bulk_eligible(win, times)
        if elig.all():
            self._apply_bulk(r, tags, times)
            return k
        nodes = net._nodes
        version = net.version
        pos = 0
        while pos < k:
            rest = elig[pos:]
            j = pos + int(np.argmin(rest))
            if elig[j]:  # all the rest is eligible
                self._apply_bulk(r[pos:], tags[pos:], times[pos:])
                return k
            if j > pos:
                self._apply_bulk(r[pos:j], tags[pos:j], times[pos:j])
            pos = j + 1
            if not win.live[j]:
                continue  # dropped by consume()
            node = nodes[int(r[j])]
            self._deliver_one(node, win.payload(j), float(times[j]))
            if net.version != version:
                return pos  # new copies were merged before the rest of the window
            if pos < k:
                core = self.cores.get(node) if isinstance(node, int) else None
                nd = core.next_deadline if core is not None else None
                if nd is not None and nd <= times[pos]:
                    return pos  # its deadline now comes first
                elig[pos:] &= r[pos:] != r[j]  # its later copies: re-test per datagram
        return k

    def _apply_bulk(self, r: IntArray, tags: IntArray, times: FloatArray) -> None:
        assert self._board is not None
        drones = r != self._operator_row
        if not drones.all():
            r, tags, times = r[drones], tags[drones], times[drones]
        self._board.apply(r, tags, times)
        if r.size:  # (a bincount: several times faster than np.add.at, same counts)
            self._bulk_in += np.bincount(r, minlength=self._bulk_in.size)

    def _flush_bulk_counts(self) -> None:
        """Credit the cores with the copies the board took for them (messages_in)."""
        if not self._bulk_in.any():
            return
        for d, row in self._mrow.items():
            n = int(self._bulk_in[row])
            core = self.cores.get(d)
            if n and core is not None:
                core.messages_in += n
                core.heard_any = True
        self._bulk_in[:] = 0

    def _fire(self, node: Hashable, now: float) -> float | None:
        core = self.cores.get(node) if isinstance(node, int) else None
        if core is None:
            return None
        saved = self.time
        self.time = max(now, saved)
        assert isinstance(node, int)
        if node in self.taps:
            self.taps[node].append(("tick", self.time, None))
        self._execute(node, core.tick(self.time))
        t = self.time
        self.time = saved
        nd = core.next_deadline
        if nd is not None and nd <= t:
            return t + self.dt  # never spin: asked for "now" again, ticked next step
        return nd

    def _run_protocol_until(self, t_end: float) -> None:
        assert self._loop is not None
        if self._step_events:
            self._poll_time = t_end
            saved = self.time
            self.time = max(saved, t_end)
            self._flush_outbox()  # sent since the last poll (events, the operator)
            poll = self._poll_window if self._board is not None else None
            self._loop.run_step(t_end, self._deliver, self._fire, poll)
            self._flush_outbox()
            self.time = saved
        else:
            window = self._deliver_window if self._board is not None else None
            self._loop.run_until(t_end, self._deliver, self._fire, window)
        self._polled = (t_end, self._proto_moves)

    # ----------------------------------------------------------------- decisions -> rows

    def _shape_for_epoch(self, epoch: int) -> AnyShape:
        cache = self._shape_cache
        if epoch not in cache:
            cache[epoch] = self.base_shape.with_pose(self._epochs[epoch][0])
        return cache[epoch]

    def _refresh(self) -> None:
        """Re-read every core's decisions into the per-row arrays and the targets."""
        ids = self.fleet.ids.tolist()
        n = len(ids)
        cores = [self.cores[d] for d in ids]
        slots = np.array([c.slot if c.slot is not None else -1 for c in cores], dtype=np.int64)
        sizes = np.array(
            [c.fleet_size if c.fleet_size else -1 for c in cores], dtype=np.int64
        ).reshape(n)
        epochs = np.array([min(c.epoch, len(self._epochs) - 1) for c in cores], dtype=np.int64)
        old_epochs = self._epoch_rows if len(self._epoch_rows) == n else epochs
        moved = np.flatnonzero(epochs != old_epochs)
        if len(moved):  # C moved for these drones: restart their smoothers around it
            self._reset_loop_rows(moved, epochs)
        self._slots, self._sizes, self._epoch_rows = slots.reshape(n), sizes, epochs.reshape(n)
        self._phase = np.array([PHASE_CODES[c.phase] for c in cores], dtype=np.int8).reshape(n)
        self._climbing = np.array([c.climbing for c in cores], dtype=bool).reshape(n)
        self._following = np.array([c.follow is not None for c in cores], dtype=bool).reshape(n)
        self._revisions = {d: c.revision for d, c in zip(ids, cores, strict=True)}
        self._changed = False
        homes = np.array([c.home_ned for c in cores], dtype=np.float64).reshape(n, 3)
        self._top_z = homes[:, 2] - self.core_config.takeoff_m
        self._homes = homes
        self._holds = np.array(
            [c.hold_point_ned if c.hold_point_ned is not None else (np.nan,) * 3 for c in cores],
            dtype=np.float64,
        ).reshape(n, 3)
        self._dirty.clear()
        self._refresh_targets(cores)

    def _refresh_rows(self, rows: list[int]) -> None:
        """Re-read the decisions of the cores of ``rows`` only (the others did not change)."""
        ids = self.fleet.ids
        nan3 = np.full(3, np.nan)
        moved: list[int] = []
        new_epochs = self._epoch_rows.copy()
        retarget = False
        for r in rows:
            d = int(ids[r])
            c = self.cores[d]
            slot = c.slot if c.slot is not None else -1
            size = c.fleet_size if c.fleet_size else -1
            retarget |= bool(slot != self._slots[r] or size != self._sizes[r])
            retarget |= bool(self._following[r] or c.follow is not None or c.follow_base_rad)
            self._slots[r] = slot
            self._sizes[r] = size
            e = min(c.epoch, len(self._epochs) - 1)
            if e != new_epochs[r]:
                moved.append(r)
                new_epochs[r] = e
            self._phase[r] = PHASE_CODES[c.phase]
            self._climbing[r] = c.climbing
            self._following[r] = c.follow is not None
            self._holds[r] = c.hold_point_ned if c.hold_point_ned is not None else nan3
            self._revisions[d] = c.revision
            self._dirty.discard(d)
        if moved:  # C moved for these drones: restart their smoothers around it
            self._reset_loop_rows(np.asarray(moved, dtype=np.int64), new_epochs)
        self._epoch_rows = new_epochs
        if retarget or moved:
            self._refresh_targets()
        else:  # only phases changed (a climb done): the targets stand
            self._refresh_references()

    def _refresh_dirty(self) -> None:
        """Bring the rows of the cores whose decisions changed up to date."""
        if not self._dirty:
            return
        if 4 * len(self._dirty) > len(self.fleet.ids):
            self._refresh()
            return
        ids = self.fleet.ids  # ascending
        dirty = np.fromiter(self._dirty, dtype=np.int64, count=len(self._dirty))
        at = np.minimum(np.searchsorted(ids, dirty), max(ids.size - 1, 0))
        found = ids[at] == dirty if ids.size else np.zeros(dirty.size, dtype=bool)
        rows = np.unique(at[found]).tolist()
        self._dirty.clear()
        self._refresh_rows(rows)

    def _refresh_targets(self, cores: list[DroneCore] | None = None) -> None:
        """Slot targets of every row (one slot_targets call per pose epoch)."""
        if cores is None:
            cores = [self.cores[d] for d in self.fleet.ids.tolist()]
        n = len(cores)
        targets = np.full((n, 3), np.nan)
        if n:
            if np.any(self._following) or any(c.follow_base_rad for c in cores):
                offsets = np.array([c.bearing_offset_rad(self.time) for c in cores])
            else:
                offsets = np.zeros(n)
            for e in np.unique(self._epoch_rows).tolist():
                sel = self._epoch_rows == e
                targets[sel] = slot_targets(
                    self._shape_for_epoch(int(e)),
                    self._slots[sel],
                    self._sizes[sel],
                    offset_rad=offsets[sel],
                    centre_ned=self._epochs[int(e)][1],
                    spacing=self.core_config.spacing,
                )
        self.targets = targets
        self._refresh_references()

    def _refresh_references(self) -> None:
        """Where each row's position loop goes, from the phases and the current targets."""
        refs, commanded, priority = references_for(
            self._phase,
            self.targets,
            self._homes,
            self._top_z,
            self._holds,
            self.fleet.gps.position_ned,
        )
        self._references = refs
        self._commanded = commanded
        self._priority = priority

    def _keep_out(self) -> KeepOut | None:
        """The keep-out of the newest pose epoch any drone flies (None without one).

        The simulator routes every drone around that epoch's shape (a drone core routes
        around its own epoch's; they differ only while a pose update spreads).
        """
        if self.core_config.keep_out_margin_m is None or len(self._epoch_rows) == 0:
            return None
        e = int(np.max(self._epoch_rows))
        ko = self._keep_outs.get(e)
        if ko is None:
            ko = KeepOut.around(
                self._shape_for_epoch(e),
                self.core_config.keep_out_margin_m,
                centre_ned=self._epochs[e][1],
            )
            self._keep_outs[e] = ko
        return ko

    def _count_interior(self) -> None:
        """Count drones entering the interior (true positions, after their climb)."""
        ko = self._keep_out()
        if ko is None:
            return
        f = self.fleet
        airborne = self._phase != PHASE_CODES[Phase.TAKEOFF]
        inside = ko.inside(f.quad.position_ned) & airborne
        now_in = {int(d) for d in f.ids[inside]}
        self.interior_violations += len(now_in - self._inside)
        self._inside = now_in

    def _reset_loop_rows(self, rows: IntArray, epochs: IntArray) -> None:
        centres = np.array([self._epochs[int(epochs[r])][1] for r in rows]).reshape(-1, 3)
        fresh = PositionLoopState.start(self.fleet.gps.position_ned[rows] - centres)
        pl = self.fleet.pos_loop
        for dst, src in ((pl.distance, fresh.distance), (pl.bearing, fresh.bearing)):
            dst.level[rows] = src.level
            dst.trend[rows] = src.trend
            dst.elapsed[rows] = src.elapsed
        pl.pid.integral[rows] = 0.0
        pl.pid.previous_error[rows] = 0.0

    def _beliefs(self) -> tuple[IntArray, IntArray]:
        """(slot, fleet size) per drone row, -1 where unknown."""
        return self._slots, self._sizes

    # ----------------------------------------------------------------- events

    def _fire_event(self, ev: Event) -> None:
        self._proto_moves += 1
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
            self._obstacles = Obstacles(
                np.array([o[0] for o in self.obstacles], dtype=np.float64),
                np.array([o[1] for o in self.obstacles], dtype=np.float64),
            )
        elif ev.kind == "pose":
            assert ev.pose is not None
            ref = ev.reference or self.scenario.reference
            offset = np.asarray(
                geodetic_to_ned(ref.lat_deg, ref.lon_deg, ref.alt_m, self.scenario.reference),
                dtype=np.float64,
            ).reshape(3)
            self._epochs.append((ev.pose, offset))
            msg = PoseMessage(
                epoch=len(self._epochs) - 1,
                scale=ev.pose.scale,
                rotation_rad=ev.pose.rotation_rad,
                tilt_axis=ev.pose.tilt_axis,
                tilt_angle_rad=ev.pose.tilt_angle_rad,
                lat_deg=ref.lat_deg,
                lon_deg=ref.lon_deg,
                alt_m=ref.alt_m,
            )
            if self.allocation == "protocol":
                self._pose_repeats = [(self.time + 0.5 * k, msg) for k in range(5)]
            else:
                cmd = OperatorCommand(CommandKind.POSE, pose=msg)
                for d, core in self.cores.items():
                    self._execute(d, core.on_command(cmd, self.time))
            self._mark_change()
        elif ev.kind == "follow":
            follower = self.cores.get(ev.drone)
            if follower is not None:
                rate = math.radians(ev.rate_deg_s)
                cmd = OperatorCommand(CommandKind.FOLLOW, rate_rad_s=rate)
                self._execute(ev.drone, follower.on_command(cmd, self.time))

    def _mark_change(self) -> None:
        self._last_change = self.time
        self._formation_since = None
        self._changed = True

    # ----------------------------------------------------------------- stepping

    def step(self) -> None:
        """Advance the world by one physics step ``dt``.

        The drones' control step (received state, avoidance, the position loop: the
        drone core's :func:`~encircle.control.formation_step`) runs every
        ``[run] control_hz``-th of a second (every ``control_every`` steps, and whenever
        the fleet changed), as the runtime's control step does; between two, each
        autopilot holds its last velocity and yaw setpoint, and its velocity loop, the
        take-off climbs, the fixes, the protocol and the physics run every step."""
        dt = self.dt
        while self._pending_events and self._pending_events[0].t_s <= self.time + 1e-9:
            self._fire_event(self._pending_events.pop(0))
        repeats = self._pose_repeats
        while repeats and repeats[0][0] <= self.time + 1e-9:
            _, msg = repeats.pop(0)
            self._broadcast(OPERATOR, msg)
        if self.allocation == "protocol":
            self._boot_when_quiet()
            if self._net.config.range_m is not None:  # radio range: where the drones are now
                ids = self.fleet.ids
                self._net.set_positions(
                    self._net.index_of(ids.tolist()), self.fleet.quad.position_ned
                )
            # the last step's poll was at this instant: unless something was sent,
            # scheduled or removed since, nothing is due (copies arrive after a delay > 0,
            # and that poll left no deadline at or before it)
            if self._polled != (self.time, self._proto_moves):
                self._run_protocol_until(self.time)
        if self._changed:
            self._refresh()
        elif self._dirty:
            self._refresh_dirty()
        elif (np.any(self._following) and self.step_index % self._metric_every == 0) or (
            self.energy is not None and not np.all(self._members())
        ):
            self._refresh_targets()

        f = self.fleet
        n = len(f.ids)
        if n:
            gps, fresh = self.model.gps_step(f.gps, f.quad, dt, self.rng)
            if self._check_fixes(gps, fresh):  # refusals handed to their cores
                f = self.fleet
            known = gps.position_ned
            # vehicle events that matter to a core: the climb is done
            if np.any(self._climbing):
                reach = self.core_config.reached_m
                done = np.flatnonzero(self._climbing & (known[:, 2] <= self._top_z + reach))
                if len(done):
                    self.fleet = f = replace(f, gps=gps)
                    for r in done.tolist():
                        self._hand_vehicle(r, self._vehicle_state(r))
                        self._dirty.add(int(f.ids[r]))  # its climb flag changed, if nothing else
                    self._refresh_dirty()
            if self.taps:  # every step's fixes (the control step sees those since the last)
                self.last_fixes = {
                    "time": self.time,
                    "ids": f.ids.copy(),
                    "positions": known.copy(),
                    "velocities": gps.velocity_ned.copy(),
                    "fresh": np.asarray(fresh).copy(),
                }
            every = self._control_every
            if every > 1 and self._fresh_seen.shape == fresh.shape:
                fresh = fresh | self._fresh_seen  # the fixes since the last control step
            held = self._held
            due = held is None or self.step_index % every == 0 or not np.array_equal(held[1], f.ids)
            if due:
                # the time since the last control step (dt for the first)
                control_dt = dt if held is None else dt * (self.step_index - self._held_step)
                pairs, guard_pairs = self.neighbours.pairs(known)
                rows_p, rows_v, rows_t = known, gps.velocity_ned, self._priority
                if self.state_channel is not None:
                    rows_p, rows_v, rows_t, pairs, guard_pairs = self._received_state(
                        known, gps.velocity_ned
                    )
                centres = None
                if len(self._epochs) > 1:
                    centres = np.array([e[1] for e in self._epochs])[self._epoch_rows]
                cmd, pos_loop = formation_step(
                    f.pos_loop,
                    rows_p,
                    rows_v,
                    np.where(self._commanded[:, None], self._references, known),
                    rows_t,
                    control_dt,
                    self.config,
                    centre_ned=centres,
                    fresh=fresh,
                    obstacles=self._obstacles,
                    pairs=pairs,
                    guard_pairs=guard_pairs,
                    keep_out=self._keep_out(),
                    keep_out_rows=~self._climbing,
                )
                self._held, self._held_step = (cmd, f.ids), self.step_index
                if every > 1:
                    self._fresh_seen = np.zeros(n, dtype=bool)
            else:
                # between control steps the autopilot holds the last setpoint (the runtime
                # controls at its control_hz); the state datagrams still go out
                if self.state_channel is not None:
                    self._send_state(known, gps.velocity_ned)
                assert held is not None
                cmd, pos_loop = held[0], f.pos_loop
                self._fresh_seen = fresh
            vcmd = cmd.velocity_ned
            climbing = self._climbing
            if np.any(climbing):
                # as on a real drone: the autopilot's take-off climbs straight up (the
                # runtime streams no formation setpoint until the climb is done)
                rows = np.flatnonzero(climbing)
                vcmd = vcmd.copy()
                top = np.column_stack([self._homes[rows, :2], self._top_z[rows]])
                vcmd[rows] = hold_velocity(top, known[rows])
            if self.taps and due:  # what the drones' control step computed
                self.last_control = {
                    "time": self.time,
                    "dt_s": control_dt,  # since the last control step
                    "ids": f.ids.copy(),
                    "positions": known.copy(),
                    "velocities": gps.velocity_ned.copy(),
                    "fresh": np.asarray(fresh).copy(),
                    "loop": f.pos_loop,
                    "velocity_ned": vcmd.copy(),
                    "yaw_rad": np.asarray(cmd.yaw_rad).copy(),
                    # state on the medium: what each drone heard (rows n.. of the step)
                    "heard_positions": rows_p[n:].copy(),
                    "heard_velocities": rows_v[n:].copy(),
                    "heard_pairs": None if self.state_channel is None else np.array(pairs),
                    # ... and as heard: positions, times, slots and fleet sizes (the rows
                    # above are these dead-reckoned to the step's time)
                    **({} if self.state_channel is None else self._heard.snapshot()),
                }
            if not np.all(self._commanded):
                vcmd = np.where(self._commanded[:, None], vcmd, 0.0)
            att, vel_loop = velocity_step(
                f.vel_loop,
                vcmd,
                gps.velocity_ned,
                f.quad.attitude_rad[:, 2],
                cmd.yaw_rad,
                dt,
                self.config,
            )
            quad = self.model.step(f.quad, att, dt, self.rng)
            self.fleet = _Fleet(f.ids, quad, gps, pos_loop, vel_loop)
        self.step_index += 1
        self.time = self.step_index * dt
        if self.energy is not None:
            self._energy_step(dt)
        if self.allocation == "protocol":
            self._run_protocol_until(self.time)
        self._metrics()

    def _check_fixes(self, gps: GpsState, fresh: NDArray[np.bool_]) -> bool:
        """Check the new fixes (``fresh`` (N,) rows of ``gps``) as the drones' cores do.

        One :func:`~encircle.drone.telemetry.fix_plausible` for all N, each row measured
        from the fix its core accepted last (``_fix_ned``, ``_fix_s``) over the time since;
        on the accepted ones one :func:`~encircle.drone.telemetry.heights_agree` (the
        estimate's height against the fix's, ``_apart_since``: since when they disagree).
        Accepted fixes become the rows' last ones.  Handed to its core
        (:meth:`_hand_vehicle`), whose own checks and failsafes act on it: a refused fix
        and the first plausible one after a refusal (``position_implausible``: hold,
        cleared by a plausible fix, a landing after ``failsafe_land_s``), and an accepted
        one whose heights have disagreed for longer than ``height_gap_s``, or agree
        again after that (``height_disagreement``).  Returns True when some were handed
        (``self.fleet`` then carries ``gps``).
        """
        ok = fix_plausible(
            gps.position_ned,
            self._fix_ned,
            self.time - self._fix_s,
            max_speed_ms=self.core_config.max_speed_ms,
        )
        # (few array operations, in place where it can: this runs on every step)
        hand = ~ok
        hand |= self._refused
        hand &= fresh
        take = fresh ^ hand  # fresh and not handed (hand is within fresh): accepted
        gap = self.core_config.height_gap_m
        if gap is not None:
            agree = heights_agree(gps.position_ned[:, 2], gps.fix_ned[:, 2], max_gap_m=gap)
            apart = take > agree  # accepted, heights apart
            since = self._apart_since
            handed = False
            if apart.any():  # a disagreement goes on, or starts now (NaN: none yet)
                due = apart & (self.time - since > self.core_config.height_gap_s)
                due &= ~self._height_fs
                np.copyto(since, self.time, where=apart & np.isnan(since))
                self._apart_rows = True
                hand |= due
                handed = bool(due.any())
            if self._height_fs.any():  # together again after the failsafe
                back = take & agree & self._height_fs
                hand |= back
                handed = handed or bool(back.any())
            if handed:
                take = fresh ^ hand
            if self._apart_rows:  # the agreeing accepted rows end their disagreement
                np.copyto(since, np.nan, where=take & agree)
                self._apart_rows = not bool(np.isnan(since).all())
        np.copyto(self._fix_ned, gps.position_ned, where=take[:, None])
        np.copyto(self._fix_s, self.time, where=take)
        if not hand.any():
            return False
        self._refused[hand] = ~ok[hand]
        self.fleet = replace(self.fleet, gps=gps)
        for r in np.flatnonzero(hand).tolist():
            self._hand_vehicle(r, self._vehicle_state(r))
        self._refresh_dirty()
        return True

    def _hand_vehicle(self, row: int, state: VehicleState) -> None:
        """Hand fleet row ``row``'s vehicle report ``state`` to its core and execute what
        it decides.

        The core first takes the row's last accepted fix and since when its heights
        disagree (:meth:`DroneCore.last_fix`: what it would hold had it been handed
        every report, as the runtime hands it), so its own checks measure from them;
        what it keeps is the row's record after.  Tapped drones record both inputs
        (``"fix"``, then ``"vehicle"``).
        """
        d = int(self.fleet.ids[row])
        core = self.cores[d]
        fix, fix_s = self._fix_ned[row].copy(), float(self._fix_s[row])
        since = float(self._apart_since[row])
        record = (fix, fix_s, None if math.isnan(since) else since)
        core.last_fix(*record)
        tap = self.taps.get(d)
        if tap is not None:
            tap.append(("fix", self.time, record))
            tap.append(("vehicle", self.time, state))
        before = core.failsafe
        self._execute(d, core.on_vehicle(state, self.time))
        if core.failsafe is not before:
            self._reschedule(d)  # a failsafe's hold sets (or its end drops) a timer
        if core.position_ned is not None:
            self._fix_ned[row] = core.position_ned
            self._fix_s[row] = core.position_s
        if core.height_gap_since is None:
            self._apart_since[row] = math.nan
        else:
            self._apart_since[row] = core.height_gap_since
            self._apart_rows = True
        self._height_fs[row] = core.failsafe is Failsafe.HEIGHT_DISAGREEMENT

    # ----------------------------------------------------------------- energy

    def _energy_step(self, dt: float) -> None:
        """Drain the packs; tell the cores that reach their reserve; land, recharge, swap."""
        assert self.energy is not None
        while self._recharging and self._recharging[0] <= self.time:
            self._recharging.pop(0)
            self.spares_ready += 1
        f = self.fleet
        if len(f.ids) == 0 or self._battery is None:
            return
        before = self._battery.energy_wh
        self._battery = self.model.battery_step(self._battery, f.quad, dt)
        self.energy_used_wh += float(np.sum(before - self._battery.energy_wh))
        pct = self._battery.remaining_pct
        flying = (self._phase == PHASE_CODES[Phase.TAKEOFF]) | self._flying_rows()
        if self.energy.swap_pct is not None:
            relieve = flying & ~self._told_swap & (pct <= self.energy.swap_pct)
            for r in np.flatnonzero(relieve).tolist():
                self._told_swap[r] = True
                self._launch_spare(relief=True)
            if self._reliefs:
                self._tend_reliefs()
            f = self.fleet
            flying = np.concatenate([flying, np.zeros(len(f.ids) - len(flying), dtype=bool)])
            pct = self._battery.remaining_pct
        low = flying & ~self._told_reserve & (pct <= self.energy.reserve_pct)
        for r in np.flatnonzero(low).tolist():
            self._told_reserve[r] = True
            d = int(f.ids[r])
            self._hand_vehicle(r, replace(self._vehicle_state(r), battery_pct=float(pct[r])))
            self.event_log.append((self.time, f"drone {d} battery reserve ({pct[r]} %)"))
        f = self.fleet  # spares may have joined
        gone: list[int] = []
        dead = self._battery.depleted & (f.quad.position_ned[:, 2] < self.ground_z - 0.2)
        if np.any(dead):
            self.depleted += int(np.count_nonzero(dead))
            self._remove([int(d) for d in f.ids[dead]], silent=True)
            f = self.fleet
        home_codes = (PHASE_CODES[Phase.RETURNING], PHASE_CODES[Phase.LANDING])
        down = np.isin(self._phase, home_codes)
        if np.any(down):
            p = f.quad.position_ned
            gap = np.hypot(*(p[:, :2] - self._homes[:, :2]).T)
            landed = down & (p[:, 2] >= self._homes[:, 2] - 0.3)
            landed &= (gap < HOME_RADIUS_M) | (self._phase == PHASE_CODES[Phase.LANDING])
            gone = [int(d) for d in f.ids[landed]]
        if gone:
            self._remove(gone, silent=False)
            self._recharging += [self.time + self.energy.recharge_s] * len(gone)
            self._recharging.sort()
            self.event_log.append((self.time, f"{len(gone)} landed, recharging"))
        # a vacated slot: a charged spare takes off (one per step, so they never collide
        # at the staging area)
        members = np.count_nonzero(self._members()) + len(self._reliefs)  # reliefs will join
        if self.spares_ready > 0 and members < self.slot_target:
            self._launch_spare()

    def _launch_spare(self, relief: bool = False) -> None:
        """A charged spare takes off from the staging area (if one is ready).

        Without ``relief`` it joins at once (a vacated slot).  With ``relief`` (a drone
        reached its swap charge) it flies as a relief (:meth:`DroneCore.relieve`): its core
        picks the drone to relieve from the states it hears and takes the slot over when
        that drone hands over (:meth:`_tend_reliefs` only carries the states).
        """
        if self.energy is None or self.spares_ready <= 0:
            return
        self.spares_ready -= 1
        self.swaps += 1
        self.event_log.append((self.time, "spare takes off"))
        self._spawn(1)
        d = self._next_id - 1
        if relief and self.allocation == "protocol":
            if d in self.taps:
                self.taps[d].append(("relieve", self.time, None))
            actions = self.cores[d].relieve(self.time)
            if self.cores[d].relief is not None:
                self._reliefs.add(d)
            self._execute(d, actions)
            self._reschedule(d)
        if d not in self._reliefs:
            self._mark_change()

    def _tend_reliefs(self) -> None:
        """The host's side of the hand-over: state between the reliefs and the drones.

        Every state period (:data:`STATE_PERIOD_S`) each relief's core gets its own fix
        and charge and the state of every other drone (as its state broadcasts would
        carry it: GPS fix, slot, fleet size, epoch, phase, charge), and every drone at its
        swap charge its charge and the state of the reliefs; the decisions are the cores'
        (:meth:`DroneCore.relieve`): whom to relieve, where to wait, when to hand over and
        to take over.  A relief that took a slot over counts a hand-over; one that joined
        instead marks a change of the formation.
        """
        ids = self.fleet.ids.tolist()
        rows = {d: r for r, d in enumerate(ids)}
        for s in sorted(self._reliefs):
            core = self.cores.get(s)
            duty = core.relief if core is not None else None
            if s not in rows or duty is None:
                self._reliefs.discard(s)
                continue
            if duty.status is ReliefStatus.WAITING:
                continue
            self._reliefs.discard(s)
            if duty.status is ReliefStatus.TOOK_OVER:
                self.hand_overs += 1
                self.event_log.append(
                    (self.time, f"drone {s} takes over drone {duty.sender}'s slot")
                )
            else:
                self._mark_change()
        if not self._reliefs or self.step_index % self._state_every or self._battery is None:
            return
        pct = self._battery.remaining_pct
        gps = self.fleet.gps
        states: dict[int, StateMessage] = {}
        silent = (Phase.GROUND, Phase.RETURNING, Phase.LANDING, Phase.LEFT)
        for r, d in enumerate(ids):
            c = self.cores[d]
            p, v = gps.position_ned[r], gps.velocity_ned[r]
            if c.phase in silent:  # no state broadcasts after the LEAVE
                continue
            states[d] = StateMessage(
                (float(p[0]), float(p[1]), float(p[2])),
                (float(v[0]), float(v[1]), float(v[2])),
                c.slot,
                c.fleet_size,
                c.epoch,
                FlightPhase[c.phase.name],
                battery_pct=int(min(max(float(pct[r]), 0.0), 100.0)),
            )
            if d in self._reliefs or self._told_swap[r]:
                self._hand_vehicle(r, replace(self._vehicle_state(r), battery_pct=float(pct[r])))
                self._dirty.add(d)  # its climb flag may have changed
        waiting = [(s, states[s]) for s in sorted(self._reliefs) if s in states]
        flying = (Phase.FORMING, Phase.FOLLOWING)
        for r, d in enumerate(ids):
            c = self.cores[d]
            if d in self._reliefs:
                heard = [(o, m) for o, m in states.items() if o != d]
            elif self._told_swap[r] and c.phase in flying:
                heard = waiting
            else:
                continue
            tap = self.taps.get(d)
            for o, m in heard:
                if tap is not None:
                    tap.append(("state", self.time, (o, m)))
                self._execute(d, c.on_message(m, b"", o, self.time))
            self._reschedule(d)

    def _flying_rows(self) -> NDArray[np.bool_]:
        return _FLYING_CODE.take(self._phase)

    def _members(self) -> NDArray[np.bool_]:
        """Rows that are part of the formation (not returning, landing or gone, and not a
        relief waiting to take a slot over)."""
        member = _MEMBER_CODE.take(self._phase)
        if self._reliefs:
            member &= ~np.isin(self.fleet.ids, list(self._reliefs))
        return member

    def _neighbour_targets(self, epochs: IntArray, slots: IntArray, sizes: IntArray) -> FloatArray:
        """Slot targets (P, 3) m NED of heard neighbours (the receiver's epoch, no
        following; NaN where the neighbour has no slot), each (epoch, fleet size, slot)
        computed once."""
        has = (slots >= 0) & (sizes > 0) & (slots < sizes)
        if not has.any():
            return np.full((slots.size, 3), np.nan)
        sel = np.flatnonzero(has)
        code = (epochs[sel] << 32) | sizes[sel]
        if int(code.min()) == int(code.max()):  # one epoch and one size (a settled fleet)
            groups = [np.arange(sel.size)]
        else:
            order = np.argsort(code, kind="stable")
            sc = code[order]
            groups = np.split(order, np.flatnonzero(sc[1:] != sc[:-1]) + 1)
        out = np.full((slots.size, 3), np.nan) if len(groups) > 1 or sel.size < slots.size else None
        cache = self._target_cache
        if len(cache) > 4096:  # a long run of many sizes: start over
            cache.clear()
        for grp in groups:
            c = int(code[grp[0]])
            e, size = c >> 32, c & 0xFFFFFFFF
            entry = cache.get((e, size))
            if entry is None:
                entry = (np.full((size, 3), np.nan), np.zeros(size, dtype=bool))
                cache[(e, size)] = entry
            table, known = entry
            rows = sel[grp]
            want = slots[rows]
            unknown = ~known[want]
            if unknown.any():
                missing = np.unique(want[unknown])
                table[missing] = np.asarray(
                    slot_targets(
                        self._shape_for_epoch(e),
                        missing,
                        np.full(missing.size, size, dtype=np.int64),
                        centre_ned=self._epochs[e][1],
                        spacing=self.core_config.spacing,
                    ),
                    dtype=np.float64,
                ).reshape(-1, 3)
                known[missing] = True
            if out is None:  # every heard row in one group: no scatter
                return table.take(want, axis=0)
            out[rows] = table.take(want, axis=0)
        assert out is not None
        return out

    def _send_state(self, known: FloatArray, velocity: FloatArray) -> None:
        """The drones due this step send their measured state, position ``known`` and
        ``velocity`` (N, 3), through the state channel (each every ``STATE_PERIOD_S``,
        staggered by id, once it has booted)."""
        ch = self.state_channel
        assert ch is not None
        f = self.fleet
        booted = self._phase != PHASE_CODES[Phase.GROUND]
        sending = booted & ((self.step_index + f.ids) % self._state_every == 0)
        ch.send(
            self.time,
            f.ids,
            f.quad.position_ned,
            sending,
            known,
            velocity,
            self._slots,
            self._sizes,
        )

    def _received_state(
        self, known: FloatArray, velocity: FloatArray
    ) -> tuple[FloatArray, FloatArray, FloatArray, IntArray, IntArray]:
        """Avoidance inputs from the state each drone *received* (``[network] state =
        "medium"``): the drones due send their measured state through the state channel,
        the due copies are delivered, and every (receiver, sender) entry heard within the
        neighbour timeout becomes one extra row (the sender as that receiver last heard
        it) paired with its receiver only (:class:`encircle.sim.heard.HeardRows`: every
        such entry within the search radius, and a few beyond it).

        Returns positions (M, 3), velocities (M, 3), slot targets (M, 3) (rows 0..N-1
        the drones themselves, then the P heard rows), the (P, 2) pairs
        (receiver row, N + k) for :func:`encircle.control.formation_step`, and the (Q, 2)
        subset of them that can be within the nearest guard's radius (its candidates).
        """
        ch = self.state_channel
        assert ch is not None
        ids = self.fleet.ids
        self._send_state(known, velocity)
        ch.receive(self.time)
        if self.step_index >= self._purged_at + 50:  # about once a second at dt 0.02 s
            self._purged_at = self.step_index
            ch.purge(self.time, NEIGHBOUR_TIMEOUT_S)
        # only what avoidance can use: heard within its search radius of the receiver
        # (a candidate set kept between steps, see encircle.sim.heard)
        return self._heard.update(
            self.time,
            ids,
            known,
            velocity,
            self._priority,
            self._epoch_rows,
            self._neighbour_targets,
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
            pairs = self.neighbours.metric_pairs(p)
            if len(pairs):
                work = np.float32 if n > cfg.kdtree_above else np.float64
                pc = np.ascontiguousarray(p.T, dtype=work)  # (3, N): one copy for 3 columns
                # the distances as avoidance's pair_offsets computes them, in one pass
                from encircle.sim.kernels import closest_pair

                _, closest, bad = closest_pair(
                    pc,
                    np.ascontiguousarray(pairs[:, 0], dtype=np.intp),
                    np.ascontiguousarray(pairs[:, 1], dtype=np.intp),
                    safety,
                )
                if closest < self.min_separation:
                    self.min_separation = float(closest)
                    self.min_separation_time = self.time
                if bad.size:
                    for i, j in pairs[bad].tolist():
                        a, b = int(f.ids[i]), int(f.ids[j])
                        self.collision_pairs.add((min(a, b), max(a, b)))
        due_log = self._log_every and self.step_index % self._log_every == 0
        due_metric = self.step_index % self._metric_every == 0
        if not (due_log or due_metric):
            return
        sparse_check = n > cfg.kdtree_above and self.step_index % 50 == 0
        # the pairs above hold every pair closer than their radius: below it, the minimum
        # is exact already and the nearest distances cannot lower it
        exact_m = self.neighbours.metric_radius_m(n)
        wanted = (due_log and self.record) or (
            (n <= 200 or sparse_check) and self.min_separation >= exact_m
        )
        nearest = self._nearest(p) if wanted else None
        if n >= 2 and nearest is not None:
            m = float(nearest.min())
            if m < self.min_separation:
                self.min_separation, self.min_separation_time = m, self.time
        if due_metric:
            self._formation_metrics()
            self._count_interior()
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
            lg["target_ned"].append(self.targets.copy())
            lg["nearest_m"].append(nearest)
            self._sep_t.append(self.time)
            self._sep_v.append(float(nearest.min()) if n >= 2 else math.inf)

    def _formation_metrics(self) -> None:
        f = self.fleet
        member = self._members()
        n = int(np.count_nonzero(member))
        if n == 0:
            return
        slots, sizes = self._slots[member], self._sizes[member]
        p = f.quad.position_ned[member]
        err = np.linalg.norm(p - self.targets[member], axis=1)
        allocated = bool(np.all(slots >= 0))
        agreed = allocated and bool(np.all(sizes == n)) and len(np.unique(slots)) == n
        tol = self.scenario.run.formation_tolerance_m
        in_form = agreed and bool(np.all(err < tol))
        spacing = self.spacing_error(p, slots, sizes, member) if agreed else math.nan
        self._window.append((self.time, np.where(np.isnan(err), np.inf, err), spacing))
        horizon = self.time - 10.0 - 1e-9
        while self._window and self._window[0][0] < horizon:
            self._window.pop(0)
        placed = int(np.count_nonzero(err < tol)) if agreed else 0
        if self.step_index % (10 * self._metric_every) == 0:
            finite = err[np.isfinite(err)]
            rms = float(np.sqrt(np.mean(finite**2))) if len(finite) else math.nan
            near = (
                float(nearest_distances(f.quad.position_ned).min()) if len(f.ids) > 1 else math.inf
            )
            self.series.append((self.time, n, placed, rms, near, self.swaps))
        # slot gap: after the first formation, the longest time with fewer drones in place
        # (within tolerance of their targets, in an agreed allocation) than the slots
        if self.formation_time is not None or in_form:
            if placed < self.slot_target:
                if self._gap_since is None:
                    self._gap_since = self.time
                self.slot_gap_s = max(self.slot_gap_s, self.time - self._gap_since)
            else:
                self._gap_since = None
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

    def spacing_error(
        self,
        positions: FloatArray,
        slots: IntArray,
        sizes: IntArray,
        rows: NDArray[np.bool_] | None = None,
    ) -> float:
        """Angular spacing error (rad) of the fleet, border-following drones excluded.

        ``positions``, ``slots``, ``sizes`` are of the fleet rows selected by ``rows``
        (default: all rows).
        """
        following = self._following if rows is None else self._following[rows]
        mask = ~following
        if np.count_nonzero(mask) < 2:
            return 0.0
        pose, offset = self._epochs[-1]
        if self.core_config.spacing == "arc":
            # the slots' phases are arc fractions: gaps along the curve, 360° a lap
            shape = self._shape_for_epoch(len(self._epochs) - 1)
            frac = shape.nearest_arc_fractions(positions[mask] - offset)
            theta = 2.0 * math.pi * np.asarray(frac, dtype=np.float64)
        else:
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
        self._flush_bulk_counts()
        return self.result()

    def summary(self) -> dict[str, Any]:
        """The summary of the issue's ``--json`` (keys fixed), plus a few extras."""
        window = self._window
        errs = [e for _, e, _ in window]
        member = self._members() if len(self._phase) == len(self.fleet.ids) else None
        n = len(self.fleet.ids) if member is None else int(np.count_nonzero(member))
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
        if n and member is not None:
            slots, sizes = slots[member], sizes[member]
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
            "slot_gap_s": self.slot_gap_s,
            "swaps": self.swaps,
            "energy_used_wh": self.energy_used_wh if self.energy is not None else None,
            "battery_depleted": self.depleted,
            "interior_violations": self.interior_violations,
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
            # messages too large for one datagram, never sent (as the runtime refuses them)
            "oversize_datagrams": self.medium.stats.oversize if self.medium is not None else 0,
            "rejected_datagrams": int(
                sum(a.rejected for a in self.agents.values())
                + sum(c.rejected for c in self.cores.values())
            ),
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

"""The drone core: one sans-IO object per drone that makes every decision of that drone.

Modelled on h11: no socket, clock, thread or sleep.  Inputs come in with the time they
happened (``now``, s, the host's monotonic clock); outputs are lists of
:mod:`~encircle.drone.actions`::

    core = DroneCore(mission, config, rng=random.Random(seed), now=0.0)
    core.on_vehicle(state, now)            # vehicle telemetry (VehicleState)
    core.start(now)                        # join the fleet, take off
    core.relieve(now)                      # (a relief: take a tired drone's slot over)
    core.on_datagram(payload, sender, now) # a datagram from the group (sender: any id)
    core.on_command(command, now)          # an operator command
    core.tick(now); core.next_deadline     # timers (protocol, broadcasts, failsafes)
    core.control(now, dt)                  # one formation step (N = 1) -> [Setpoint]

The core owns the protocol agent, the neighbour table (with staleness), the mission and
its epoch (pose updates), the flight phase (:class:`~encircle.drone.phase.Phase`) with its
failsafes, the battery hand-over (:meth:`DroneCore.relieve`), border following and the
slot -> target mapping
(:func:`encircle.shapes.targets.slot_targets`).  The continuous control law is
:func:`encircle.control.formation_step`: the simulator calls it for all drones at once
with the targets the cores decided (:meth:`DroneCore.reference_ned`), a real drone's host
through :meth:`DroneCore.control`.

Frames: positions are NED in metres relative to the mission's *original* reference point
C (the frame never moves); a pose update that moves C moves ``centre_ned`` instead.
"""

from __future__ import annotations

import bisect
import enum
import math
import random
from collections.abc import Hashable
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from encircle._io import jsonable
from encircle.control import ControllerConfig, Obstacles, PositionLoopState, formation_step
from encircle.control.avoidance import extrapolated
from encircle.control.keepout import KeepOut
from encircle.drone.actions import Action, Broadcast, Hold, Land, Log, ReturnHome, Setpoint, Takeoff
from encircle.drone.phase import Failsafe, Phase
from encircle.drone.telemetry import MAX_RANGE_M, fix_plausible, heights_agree
from encircle.errors import EncircleError, ProtocolError
from encircle.geo import Reference, geodetic_to_ned
from encircle.mission import Mission
from encircle.protocol import (
    DEFAULT_PROTOCOL,
    PROTOCOLS,
    Agent,
    DynamicMessage,
    DynamicType,
    LeaveMessage,
    Message,
    PoseMessage,
    StateMessage,
    check_options,
    create_agent,
    decode,
    encode,
)
from encircle.protocol.commands import MissionAdopted, MissionReassembler, OperatorEpochs
from encircle.protocol.gossip_rank import GossipRankAgent
from encircle.protocol.messages import (
    ALLOCATION_KINDS,
    ClaimMessage,
    CommandMessage,
    FlightPhase,
    FullMessage,
    MissionChunkMessage,
)
from encircle.protocol.messages import CommandKind as WireCommand
from encircle.protocol.messages import Failsafe as WireFailsafe
from encircle.protocol.parameters import Options
from encircle.shapes import AnyShape, Pose
from encircle.shapes.targets import slot_targets
from encircle.vehicle.base import VehicleState

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class CoreConfig:
    """Settings of a drone core (SI units).

    protocol / fleet_size: the allocation protocol (default protocol when None) and, for
    static protocols, the fleet size.  protocol_options: that protocol's parameters,
    ``((name, value), ...)``, passed to its agent (checked here against the protocol's
    table, :func:`encircle.protocol.check_options`; the simulator's ``[protocol]`` table
    and ``encircle agent --protocol-option``).  takeoff_m: climb height above the take-off point
    before flying to the slot; reached_m: within this of the take-off height the climb is
    done.  min_height_m: targets never lie lower than home + this (None: no floor).
    state_period_s: period of the state broadcast (None: the host shares state itself, as
    the simulator does); pose_rebroadcast_s: the latest pose is repeated this often (None:
    never).  neighbour_timeout_s: a neighbour unheard this long is stale (None: no
    neighbour failsafe); isolation_hold_s: all neighbours stale this long -> leave and land.
    position_timeout_s: no new fix this long -> FAILSAFE hold (None: never); max_speed_ms:
    jumps beyond what this speed allows are refused.  height_gap_m / height_gap_s: the
    estimate's height (the baro's) and the GNSS fix's apart by more than ``height_gap_m``
    (m) on every accepted fix for longer than ``height_gap_s`` (s) -> FAILSAFE hold
    (``height_disagreement``; None: not checked).  obstacles: static obstacles (NED).
    reserve_pct: at or below this battery charge (%) the drone leaves the fleet and
    returns to its take-off point to land (None: batteries are not watched).
    swap_pct: at or below this charge (%) a member hands its slot over to a relief that
    holds at its relief point (:meth:`DroneCore.relieve`); a relief picks the drone it
    relieves among those at or below it (None: no hand-over; a relief then picks the
    lowest charge it hears).
    spacing: ``"bearing"`` or ``"arc"`` (see :func:`encircle.shapes.targets.slot_targets`).
    keep_out_margin_m: keep out of the shape's interior less this margin (m), going round
    along an offset of the curve (None: no keep-out).
    """

    protocol: str | None = None
    fleet_size: int | None = None
    protocol_options: Options = ()
    takeoff_m: float = 5.0
    reached_m: float = 0.6
    min_height_m: float | None = 2.0
    state_period_s: float | None = 0.1
    pose_rebroadcast_s: float | None = 2.0
    neighbour_timeout_s: float | None = 3.0
    isolation_hold_s: float = 10.0
    position_timeout_s: float | None = 1.0
    max_speed_ms: float = 25.0
    height_gap_m: float | None = 15.0
    height_gap_s: float = 5.0
    on_exit: str = "land"
    link_hold_s: float = 5.0
    failsafe_land_s: float = 30.0
    reserve_pct: float | None = None
    swap_pct: float | None = None
    spacing: str = "bearing"
    keep_out_margin_m: float | None = None
    controller: ControllerConfig = field(default_factory=ControllerConfig)
    obstacles: Obstacles = field(default_factory=Obstacles.none)

    def __post_init__(self) -> None:
        name = self.protocol or DEFAULT_PROTOCOL
        if name not in PROTOCOLS and name != "direct":
            known = ", ".join(sorted(PROTOCOLS))
            raise EncircleError(f"unknown protocol {name!r} (known: {known})")
        if self.protocol_options:
            if name == "direct":
                raise EncircleError("the direct allocation takes no protocol options")
            checked = check_options(name, dict(self.protocol_options))
            object.__setattr__(self, "protocol_options", checked)
        if self.on_exit not in ("land", "rtl"):
            raise EncircleError(f"on_exit must be 'land' or 'rtl', got {self.on_exit!r}")
        for name_, value in (
            ("takeoff_m", self.takeoff_m),
            ("max_speed_ms", self.max_speed_ms),
            ("height_gap_m", 1.0 if self.height_gap_m is None else self.height_gap_m),
            ("height_gap_s", self.height_gap_s),
        ):
            if not (math.isfinite(value) and value > 0):
                raise EncircleError(f"{name_} must be finite and > 0, got {value!r}")


@dataclass
class Neighbour:
    """What a core knows of one peer (keyed by the host's sender id)."""

    position_ned: FloatArray  # (3,) m
    velocity_ned: FloatArray  # (3,) m/s
    slot: int | None
    fleet_size: int | None
    heard_s: float  # s: the last datagram of any kind from this peer
    departed: bool = False
    phase: FlightPhase = FlightPhase.UNKNOWN
    battery_pct: int | None = None
    epoch: int = 0
    state_s: float = -math.inf  # s: when the position and velocity above were received


class CommandKind:
    """Operator command kinds (strings, as on the station's API)."""

    POSE = "pose"
    HOLD = "hold"
    RESUME = "resume"
    LAND = "land"
    RETURN = "return"
    FOLLOW = "follow"


@dataclass(frozen=True)
class LinkHealth:
    """What the host's authentication layer measured about the group.

    ``clock_offset_s``: median (peer timestamp - our clock) over recent peers, s;
    ``clock_skewed``: a majority of peers puts our clock outside the acceptance window
    (their datagrams are refused as stale, ours by them); ``foreign_fleets``: key ids
    (hex) of other fleets heard on our group recently.
    """

    clock_offset_s: float = 0.0
    clock_skewed: bool = False
    foreign_fleets: tuple[str, ...] = ()


@dataclass(frozen=True)
class OperatorCommand:
    """An operator's command: ``kind`` (:class:`CommandKind`), a pose for ``pose``, a
    border-following rate (rad/s, bearing per second; 0 stops) for ``follow``."""

    kind: str
    pose: PoseMessage | None = None
    rate_rad_s: float = 0.0


class DirectAgent(Agent):
    """A stand-in "protocol" whose slot and fleet size are handed to it (no messages).

    For speed benchmarks of the flight part only (``allocation = "direct"``).
    """

    def __init__(self, slot: int, fleet_size: int, *, now: float = 0.0) -> None:
        super().__init__(rng=random.Random(0), fleet_size=fleet_size, now=now)
        self._slot_value = slot
        self._size_value = fleet_size

    def assign(self, slot: int, fleet_size: int) -> None:
        """Hand a new slot and fleet size."""
        self._slot_value, self._size_value = slot, fleet_size

    @property
    def slot(self) -> int | None:
        return self._slot_value

    @property
    def fleet_size(self) -> int | None:
        return self._size_value

    @property
    def settled(self) -> bool:
        return True

    @property
    def next_deadline(self) -> float | None:
        return None

    def _on_message(self, msg: Message, now: float) -> list[Message]:
        return []

    def _on_tick(self, now: float) -> list[Message]:
        return []

    def _on_leave(self, now: float) -> list[Message]:
        return []


def is_leave(msg: object) -> bool:
    """True for an announced departure (gossip-rank LEAVE or the paper's A2/A3 LEAVE)."""
    if isinstance(msg, LeaveMessage):
        return True
    return isinstance(msg, DynamicMessage) and msg.type == DynamicType.LEAVE


def pose_from_message(msg: PoseMessage) -> tuple[Pose, Reference]:
    """The pose and reference point a pose message carries; raises on bad values."""
    ax = msg.tilt_axis
    pose = Pose(msg.scale, msg.rotation_rad, (ax[0], ax[1], ax[2]), msg.tilt_angle_rad)
    ref = Reference(float(msg.lat_deg), float(msg.lon_deg), float(msg.alt_m))
    return pose, ref


#: int8 codes of the phases, for hosts that keep the phases of many drones in an array
PHASE_CODES: dict[Phase, int] = {ph: k for k, ph in enumerate(Phase)}
_TAKEOFF = PHASE_CODES[Phase.TAKEOFF]
_FLYING = (PHASE_CODES[Phase.FORMING], PHASE_CODES[Phase.FOLLOWING])
_HOLDING = PHASE_CODES[Phase.HOLDING]
_RETURNING = PHASE_CODES[Phase.RETURNING]
_LANDING = PHASE_CODES[Phase.LANDING]
#: A returning drone descends once it is this close (m, horizontally) to its home.
HOME_RADIUS_M = 1.5

#: A relief waits this far (m) above the slot target of the drone it relieves: beyond the
#: avoidance threshold D̄ (6 m), so neither pushes the other, and out of the way of the
#: relieved drone, which descends to its transit height on its way home.
RELIEF_ABOVE_M = 7.0
#: The relieved drone hands over once its relief holds this close (m) to its relief point
RELIEF_READY_M = 1.5
#: ... and moves slower than this (m/s): a relief passing by on its way is no signal.
RELIEF_STILL_MS = 1.0
#: A relief chooses among the states heard within this long (s) ...
RELIEF_FRESH_S = 0.35
#: ... and its member is gone when unheard this long (s).
RELIEF_GONE_S = 1.5
#: A relief with nobody to relieve this long (s) after its climb joins as a joiner.
RELIEF_PATIENCE_S = 10.0
#: Hysteresis (m) of a relief's choice against another relief nearer to the same point.
RELIEF_MARGIN_M = 1.0
#: A member hands over only once its slot and fleet size have stood this long (s): a
#: relief waiting above a slot that a re-spacing just gave it waits for another drone.
RELIEF_SETTLE_S = 2.0
#: A hand-over's LEAVE goes out this many more times, this far apart (s): the relief
#: takes the slot over when it hears one (a lost LEAVE would leave it waiting).
HAND_OVER_COPIES = 3
HAND_OVER_COPY_S = 0.2
#: A LEAVE a relief that has arrived cannot tie to its member (its view, which takes no
#: repairs before it claims, may hold a key too many) is its member's when the member's
#: state broadcasts stop with it: checked this long (s) after the LEAVE.
RELIEF_SILENT_S = 0.3
#: Period (s) of a relief's decision.
RELIEF_PERIOD_S = 0.1
#: Phases (as broadcast) of a member a relief may relieve.
_RELIEVABLE = (
    FlightPhase.FORMING,
    FlightPhase.FOLLOWING,
    FlightPhase.HOLDING,
    FlightPhase.FAILSAFE,
)


class ReliefStatus(enum.Enum):
    """Where a relief is in its duty (:meth:`DroneCore.relieve`)."""

    WAITING = "waiting"  # climbing, flying to or holding at the relief point
    TOOK_OVER = "took_over"  # claimed beside the relieved drone's key
    JOINED = "joined"  # nobody to relieve: joined as an ordinary joiner


@dataclass
class Relief:
    """A relief's duty: since when (s), the member it relieves (the host's sender id of
    its state broadcasts, None until chosen), that member's protocol key ``(seq, token)``
    in this drone's view (None until the views agree), since when it found nobody (s)."""

    since_s: float
    status: ReliefStatus = ReliefStatus.WAITING
    sender: Hashable | None = None
    key: tuple[int, int] | None = None
    idle_since: float | None = None
    arrived: bool = False  # within 2 RELIEF_READY_M of the member's relief point
    #: a LEAVE (seq, token, heard at s) not tied to the member, heard once arrived
    pending: tuple[int, int, float] | None = None


def references_for(
    phases: NDArray[np.int8],
    slot_targets_ned: FloatArray,
    homes_ned: FloatArray,
    top_z_ned: FloatArray,
    holds_ned: FloatArray,
    positions_ned: FloatArray | None = None,
) -> tuple[FloatArray, NDArray[np.bool_], FloatArray]:
    """Where the position loop of each drone goes in its phase, vectorised (N drones).

    Parameters
    ----------
    phases : (N,) int8
        :data:`PHASE_CODES` of each drone's phase.
    slot_targets_ned : (N, 3)
        Slot targets (NaN: no slot).
    homes_ned : (N, 3)
        Take-off points on the ground.
    top_z_ned : (N,)
        Down coordinate of the top of the climb.
    holds_ned : (N, 3)
        Hold points (NaN: none).
    positions_ned : (N, 3), optional
        Where the drones are (for RETURNING: climb-level transit home, then descend).

    Returns
    -------
    references : (N, 3)
        TAKEOFF: above home at the top of the climb; FORMING/FOLLOWING: the slot target,
        or the hold point without a slot; HOLDING: the hold point; RETURNING: above home
        at the top of the climb, then home on the ground once within
        :data:`HOME_RADIUS_M`; LANDING: the ground under the hold point; other phases:
        NaN.  (Over MAVLink the autopilot flies RETURNING/LANDING itself: RTL, LAND.)
    commanded : (N,) bool
        Rows with a finite reference (the others get no setpoint: zero velocity).
    priority_targets : (N, 3)
        The targets avoidance's priority uses: the slot target while flying to it, NaN
        while climbing or holding.
    """
    ph = np.asarray(phases)
    n = len(ph)
    refs = np.full((n, 3), np.nan)
    takeoff = ph == _TAKEOFF
    flying = (ph == _FLYING[0]) | (ph == _FLYING[1])
    holding = ph == _HOLDING
    if np.any(takeoff):
        refs[takeoff, :2] = homes_ned[takeoff, :2]
        refs[takeoff, 2] = top_z_ned[takeoff]
    if np.any(flying):
        has = flying & ~np.isnan(slot_targets_ned[:, 0])
        refs[has] = slot_targets_ned[has]
        lost = flying & ~has
        refs[lost] = holds_ned[lost]
    if np.any(holding):
        refs[holding] = holds_ned[holding]
    returning = ph == _RETURNING
    if np.any(returning):
        refs[returning, :2] = homes_ned[returning, :2]
        refs[returning, 2] = top_z_ned[returning]
        if positions_ned is not None:
            gap = np.hypot(*(positions_ned[:, :2] - homes_ned[:, :2]).T)
            down = returning & (gap < HOME_RADIUS_M)
            refs[down, 2] = homes_ned[down, 2]
    landing = ph == _LANDING
    if np.any(landing):
        refs[landing, :2] = holds_ned[landing, :2]
        refs[landing, 2] = homes_ned[landing, 2]
    commanded = np.all(np.isfinite(refs), axis=1)
    priority = np.where(flying[:, None], slot_targets_ned, np.nan)
    return refs, commanded, priority


class DroneCore:
    """All decisions of one drone (see the module docstring).

    Parameters
    ----------
    mission : Mission
        Reference point C (the frame's origin) and the posed shape.
    config : CoreConfig
    rng : random.Random
        The only randomness (the protocol agent's).
    now : float
        Boot time, s.
    agent : Agent, optional
        A protocol agent to use instead of creating one at :meth:`start` (the simulator's
        ``direct`` allocation).
    """

    def __init__(
        self,
        mission: Mission,
        config: CoreConfig | None = None,
        *,
        rng: random.Random,
        now: float,
        agent: Agent | None = None,
    ) -> None:
        self.config = config if config is not None else CoreConfig()
        self.mission = mission
        self.base_shape: AnyShape = mission.shape
        self.shape: AnyShape = mission.shape
        self.reference = mission.reference
        self.centre_ned: FloatArray = np.zeros(3)
        self.epoch = 0
        self.pose_message: PoseMessage | None = None
        self.rng = rng
        self.boot_s = now
        self.agent: Agent | None = agent
        self.phase = Phase.GROUND
        self.failsafe: Failsafe | None = None
        self.stop_reason: str | None = None
        self.neighbours: dict[Hashable, Neighbour] = {}
        self.heard_any = False
        self.home_ned: FloatArray | None = None
        self.position_ned: FloatArray | None = None
        self.velocity_ned: FloatArray = np.zeros(3)
        self.position_s = -math.inf  # time of the last accepted fix
        #: since when (s) the estimate's and the GNSS's heights disagree (None: they agree)
        self.height_gap_since: float | None = None
        self.follow: tuple[float, float] | None = None  # (t0 s, rate rad/s)
        self.follow_base_rad = 0.0  # bearing offset accumulated by earlier following
        self.hold_point_ned: FloatArray | None = None
        self.climbed = False
        self._resume_phase = Phase.FORMING
        self.isolated_since: float | None = None
        self.failsafe_since: float | None = None
        self.link_lost_since: float | None = None
        self.health = LinkHealth()
        self.foreign_heard: set[str] = set()
        self.skew_hold = False
        #: wall clock minus the host's ``now`` (s): the runtime sets it to
        #: time.time() - time.monotonic() so that operator commands' issue times compare
        self.wall_offset_s = 0.0
        self.operator = OperatorEpochs()
        self.reassembler = MissionReassembler(validate=self._check_mission)
        self.battery_pct: float | None = None
        self.yaw_rad: float | None = None
        self.revision = 0  # bumps whenever slot, size, epoch, phase or following change
        self.rejected = 0  # datagrams refused by the core (decode errors, bad values)
        self.messages_in = 0
        self.messages_out = 0
        self._loop: PositionLoopState | None = None
        self._keep_out: tuple[int, KeepOut] | None = None
        self._targets: dict[tuple[int, int, int, float, float | None], FloatArray] = {}
        self._fresh = False
        self._next_state: float | None = None
        self._next_pose: float | None = None
        self._next_check: float | None = None
        self._last_alloc: tuple[int | None, int | None] = (None, None)
        self._alloc_since = now  # when slot or fleet size last changed (s)
        self._leave_copies: tuple[Broadcast, int] | None = None  # a hand-over's LEAVE
        self._next_leave: float | None = None
        #: this drone's relief duty (None: not a relief, see :meth:`relieve`)
        self.relief: Relief | None = None
        self._next_relief: float | None = None

    # ------------------------------------------------------------------ read-only views

    @property
    def slot(self) -> int | None:
        """This drone's slot, None when unknown."""
        return self.agent.slot if self.agent is not None else None

    @property
    def fleet_size(self) -> int | None:
        """The fleet size this drone believes in, None when unknown."""
        return self.agent.fleet_size if self.agent is not None else None

    @property
    def settled(self) -> bool:
        """True when the protocol agent believes its allocation is final."""
        return bool(self.agent.settled) if self.agent is not None else False

    @property
    def next_deadline(self) -> float | None:
        """When :meth:`tick` must be called next (s), None when nothing is scheduled."""
        # the earliest of those set (a loop, not a list and min(): it runs at every event)
        best = self.agent.next_deadline if self.agent is not None else None
        for t in (
            self._next_state,
            self._next_pose,
            self._next_check,
            self._next_relief,
            self._next_leave,
        ):
            if t is not None and (best is None or t < best):
                best = t
        return best

    def bearing_offset_rad(self, now: float) -> float:
        """The border-following bearing offset φ (rad) at time ``now``."""
        if self.follow is None:
            return self.follow_base_rad
        t0, rate = self.follow
        return self.follow_base_rad + rate * (now - t0)

    @property
    def max_down_m(self) -> float | None:
        """Lowest target allowed (NED down, m): home + min_height, None when unknown."""
        if self.config.min_height_m is None or self.home_ned is None:
            return None
        return float(self.home_ned[2]) - self.config.min_height_m

    @property
    def takeoff_point_ned(self) -> FloatArray | None:
        """Where the climb goes: above home by ``takeoff_m`` (m NED)."""
        if self.home_ned is None:
            return None
        p = self.home_ned.copy()
        p[2] -= self.config.takeoff_m
        return p

    @property
    def climbing(self) -> bool:
        """In take-off and not yet at its take-off height: the autopilot's take-off flies
        it (the runtime streams no formation setpoint, the simulator's climbing rows)."""
        return self.phase is Phase.TAKEOFF and not self.climbed

    @property
    def has_target(self) -> bool:
        """True when :meth:`target_ned` is not None (a slot in a known fleet size)."""
        slot, size = self.slot, self.fleet_size
        return slot is not None and bool(size) and 0 <= slot < (size or 0)

    def target_ned(self, now: float) -> FloatArray | None:
        """This drone's slot target (3,) m NED, None when it has no slot."""
        slot, size = self.slot, self.fleet_size
        if slot is None or not size or not 0 <= slot < size:
            return None
        offset = self.bearing_offset_rad(now)
        return self._slot_target(slot, size, offset).copy()

    def _slot_target(self, slot: int, size: int, offset: float) -> FloatArray:
        """``slot_targets`` of one slot, memoised per (epoch, slot, size, offset, floor): a
        target changes only with them, and a 250-harmonic synthesis costs ~0.7 ms."""
        floor = self.max_down_m
        key = (self.epoch, slot, size, offset, floor)
        hit = self._targets.get(key)
        if hit is not None:
            return hit
        row = slot_targets(
            self.shape,
            [slot],
            [size],
            offset_rad=offset,
            centre_ned=self.centre_ned,
            max_down_m=floor,
            spacing=self.config.spacing,
        )
        out: FloatArray = np.asarray(row[0], dtype=np.float64)
        if len(self._targets) > 1024:
            self._targets.clear()
        self._targets[key] = out
        return out

    def reference_ned(self, now: float) -> FloatArray | None:
        """Where the position loop goes in the current phase (None: send no setpoint).

        The rule is :func:`references_for` (the simulator applies it to all drones).
        """
        ref, ok, _ = self._references(now)
        return ref[0] if ok[0] else None

    def _references(self, now: float) -> tuple[FloatArray, NDArray[np.bool_], FloatArray]:
        nan3 = np.full((1, 3), np.nan)
        t = self.target_ned(now)
        home = self.home_ned.reshape(1, 3) if self.home_ned is not None else nan3
        hold = self.hold_point_ned.reshape(1, 3) if self.hold_point_ned is not None else nan3
        return references_for(
            np.array([PHASE_CODES[self.phase]], dtype=np.int8),
            t.reshape(1, 3) if t is not None else nan3,
            home,
            home[:, 2] - self.config.takeoff_m,
            hold,
        )

    def refresh(self, now: float) -> list[Action]:
        """The host changed the agent directly (``direct`` allocation): re-check it."""
        out: list[Action] = []
        self._check_allocation(now, out)
        return out

    # ------------------------------------------------------------------ inputs

    def start_refusal(self) -> str | None:
        """Why this drone must not join and take off now (None: it may).

        Another fleet heard on the group (two formations on the same targets), or a clock
        the peers disagree with (it would hear nobody and fly as a fleet of one).
        """
        if self.foreign_heard:
            ids = ", ".join(sorted(self.foreign_heard))
            return f"another fleet (key id {ids}) is on this group"
        if self.health.clock_skewed:
            return (
                f"this drone's clock is {-self.health.clock_offset_s:+.1f} s off the fleet's "
                "(fix the clock, e.g. NTP/GPS time)"
            )
        return None

    def on_link_health(self, health: LinkHealth, now: float) -> list[Action]:
        """The authentication layer's measurements: clock skew, other fleets."""
        out: list[Action] = []
        self.health = health
        for key_id in health.foreign_fleets:
            if key_id not in self.foreign_heard:
                self.foreign_heard.add(key_id)
                out.append(Log("foreign_fleet", {"key_id": key_id, "phase": self.phase.value}))
        flying = self.phase in (Phase.FORMING, Phase.FOLLOWING, Phase.HOLDING, Phase.TAKEOFF)
        if health.clock_skewed and not self.skew_hold and flying:
            self.skew_hold = True
            out.append(
                Log(
                    "failsafe",
                    {"reason": Failsafe.CLOCK_SKEW.value, "offset_s": health.clock_offset_s},
                )
            )
            if self.phase is not Phase.TAKEOFF:
                self.hold_point_ned = self._here()
                self._set_phase(Phase.HOLDING, now, out)
        elif not health.clock_skewed and self.skew_hold:
            self.skew_hold = False
            out.append(Log("failsafe_cleared", {"reason": Failsafe.CLOCK_SKEW.value}))
            if self.phase is Phase.HOLDING:
                self._set_phase(Phase.FOLLOWING if self.follow else Phase.FORMING, now, out)
        return out

    def start(self, now: float) -> list[Action]:
        """Join the fleet (start the protocol agent) and take off.

        Refused (nothing happens, a ``start_refused`` log) while :meth:`start_refusal`
        gives a reason: the host must not take off then.
        """
        if self.phase is not Phase.GROUND:
            return []
        why = self.start_refusal()
        if why is not None:
            return [Log("start_refused", {"reason": why})]
        out: list[Action] = []
        if self.agent is None:
            name = self.config.protocol or DEFAULT_PROTOCOL
            size = self.config.fleet_size if PROTOCOLS[name].needs_fleet_size else None
            self.agent = create_agent(
                name,
                rng=self.rng,
                fleet_size=size,
                now=now,
                **dict(self.config.protocol_options),
            )
        self._set_phase(Phase.TAKEOFF, now, out)
        out.append(Takeoff(self.config.takeoff_m))
        if self.config.state_period_s is not None:
            self._next_state = now
        if self._watching:
            self._next_check = now + 0.5
        self._check_allocation(now, out)
        return out

    def on_datagram(self, payload: bytes, sender: Hashable, now: float) -> list[Action]:
        """A datagram received from the group (``sender``: the host's id of the peer)."""
        try:
            msg: Message | None = decode(payload)
        except ProtocolError:
            msg = None
        return self.on_message(msg, payload, sender, now)

    def on_messages(
        self, items: list[tuple[Message | None, bytes]], sender: Hashable, now: float
    ) -> list[Action]:
        """Decoded datagrams ``(msg, payload)`` received at the same instant, in order:
        the same decisions as one :meth:`on_message` each; runs of CLAIMs, and runs of
        FULLs, go to the agent together (:meth:`~encircle.protocol.base.Agent.
        receive_many`), the allocation checked after the run (one ``slot`` log with the
        allocation after it, where one each could log a slot held for no time)."""
        out: list[Action] = []
        agent = self.agent
        k = 0
        while k < len(items):
            j = k
            kind = type(items[k][0])
            if kind is ClaimMessage or kind is FullMessage:
                while j < len(items) and type(items[j][0]) is kind:
                    j += 1
            if j - k >= 2 and agent is not None and sender not in self.neighbours:
                self.heard_any = True
                self.messages_in += j - k
                run: list[Message] = [m for m, _ in items[k:j] if m is not None]
                self._emit(agent.receive_many(run, now), out)
                self._check_allocation(now, out)
                k = j
                continue
            msg, payload = items[k]
            out += self.on_message(msg, payload, sender, now)
            k += 1
        return out

    def on_claims_heard(self, count: int, now: float) -> list[Action]:
        """``count`` CLAIMs that the host's claim board handed to the agent in bulk (the
        simulator's :class:`~encircle.protocol.gossip_rank.ClaimBoard`): counted, then
        the allocation checked, as :meth:`on_messages` of them does."""
        out: list[Action] = []
        if self.agent is None:
            return out
        self.heard_any = True
        self.messages_in += count
        self._check_allocation(now, out)
        return out

    def on_message(
        self, msg: Message | None, payload: bytes, sender: Hashable, now: float
    ) -> list[Action]:
        """A decoded datagram (``msg`` None when it did not decode; ``payload`` its bytes)."""
        out: list[Action] = []
        if msg is None:
            self.rejected += 1
            if self.agent is not None:
                self._emit(self.agent.receive(payload, now), out)  # counted by the agent
            return out
        self.heard_any = True
        if isinstance(msg, StateMessage):
            self._on_state(msg, sender, now)
            if msg.slot is None and msg.phase is FlightPhase.HOLDING:  # a relief, maybe
                self._check_relieved(sender, now, out)
            return out
        nb = self.neighbours.get(sender)
        if nb is not None:
            nb.heard_s = now
            if is_leave(msg):
                nb.departed = True
        elif is_leave(msg):
            nan3 = np.full(3, np.nan)
            self.neighbours[sender] = Neighbour(nan3, np.zeros(3), None, None, now, True)
        if isinstance(msg, PoseMessage):
            self._adopt_pose(msg, now, out)
            return out
        if isinstance(msg, CommandMessage):
            if self.operator.accept_command(msg, now + self.wall_offset_s):
                out += self.on_command(_operator_command(msg), now)
            return out
        if isinstance(msg, MissionChunkMessage):
            outcome = self.reassembler.feed(msg, now)
            if isinstance(outcome, MissionAdopted):
                self._adopt_mission(outcome.mission, outcome.epoch, now, out)
            elif outcome is not None:
                out.append(
                    Log(
                        "mission_refused",
                        {
                            "epoch": outcome.epoch,
                            "reason": outcome.reason.value,
                            "detail": outcome.detail,
                        },
                    )
                )
            return out
        if isinstance(msg, ALLOCATION_KINDS) and self.agent is not None:
            self.messages_in += 1
            self._emit(self.agent.receive(msg, now), out)
            self._check_allocation(now, out)
            if isinstance(msg, LeaveMessage) and self.relief is not None:
                self._relief_heard_leave(msg, sender, now, out)
        return out

    def on_vehicle(self, state: VehicleState, now: float) -> list[Action]:
        """A vehicle report: validate the fix, then advance take-off."""
        out: list[Action] = []
        if state.fresh_fix or self.position_ned is None:
            p = np.asarray(state.position_ned, dtype=np.float64).reshape(1, 3)
            prev = (
                self.position_ned.reshape(1, 3)
                if self.position_ned is not None
                else np.full((1, 3), np.nan)
            )
            ok = bool(
                fix_plausible(
                    p,
                    prev,
                    np.array([now - self.position_s]),
                    max_speed_ms=self.config.max_speed_ms,
                )[0]
            )
            if not ok:
                self._enter_failsafe(Failsafe.POSITION_IMPLAUSIBLE, now, out, position=p[0])
                return out
            self.position_ned = p[0].copy()
            v = np.asarray(state.velocity_ned, dtype=np.float64).reshape(3)
            self.velocity_ned = np.where(np.isfinite(v), v, 0.0)
            self.position_s = now
            self._fresh = True
            if self.home_ned is None:
                self.home_ned = self.position_ned.copy()
            if self.failsafe in (Failsafe.POSITION_STALE, Failsafe.POSITION_IMPLAUSIBLE):
                self._leave_failsafe(now, out)
            self._check_height(float(p[0, 2]), state.gnss_down_m, now, out)
        self.battery_pct = state.battery_pct
        yaw = float(state.attitude_rad[2]) if len(state.attitude_rad) == 3 else math.nan
        self.yaw_rad = yaw if math.isfinite(yaw) else None
        reserve = self.config.reserve_pct
        if (
            reserve is not None
            and state.battery_pct is not None
            and state.battery_pct <= reserve
            and self.stop_reason is None
            and self.phase in (Phase.TAKEOFF, Phase.FORMING, Phase.FOLLOWING, Phase.HOLDING)
        ):
            out.append(Log("battery_reserve", {"battery_pct": float(state.battery_pct)}))
            self._stop("battery_reserve", now, out, home=True)
            return out
        if self.climbing and self.position_ned is not None:
            top = self.takeoff_point_ned
            if top is not None and self.position_ned[2] <= top[2] + self.config.reached_m:
                self.climbed = True
                out.append(Log("climbed", {"height_m": float(-self.position_ned[2])}))
                self._check_allocation(now, out)
        return out

    def last_fix(
        self,
        position_ned: NDArray[np.float64],
        time_s: float,
        height_gap_since_s: float | None = None,
    ) -> None:
        """Take ``position_ned`` (3,) m NED, reported at ``time_s`` (s), as the last fix
        accepted by :meth:`on_vehicle`: the fix and time its check measures the next jump
        from; ``height_gap_since_s``: since when its heights disagree (s, None: they
        agreed at that fix; see :attr:`CoreConfig.height_gap_m`).

        For a host that runs the same check itself
        (:func:`~encircle.drone.telemetry.fix_plausible`), e.g. the simulator for all
        drones at once, and hands a core only the reports that matter (a refused fix, the
        first plausible one after it, a climb done, a battery charge): before such a
        report it passes the fix the core would have accepted last had it been handed
        every report.  Nothing else changes (no phase, failsafe or log); a position that
        is not finite (the host's record before any accepted fix) changes nothing at all.
        """
        p = np.asarray(position_ned, dtype=np.float64).reshape(3)
        if not np.all(np.isfinite(p)):
            return
        self.position_ned = p.copy()
        self.position_s = float(time_s)
        self.height_gap_since = None if height_gap_since_s is None else float(height_gap_since_s)

    def _check_height(
        self, down_m: float, gnss_down_m: float, now: float, out: list[Action]
    ) -> None:
        """The accepted fix's height against the GNSS's (:func:`heights_agree`): apart for
        longer than ``height_gap_s``, the ``height_disagreement`` failsafe; together
        again, it clears."""
        gap = self.config.height_gap_m
        if gap is None:
            return
        agree = heights_agree(np.array([down_m]), np.array([gnss_down_m]), max_gap_m=gap)
        if bool(agree[0]):
            self.height_gap_since = None
            if self.failsafe is Failsafe.HEIGHT_DISAGREEMENT:
                self._leave_failsafe(now, out)
            return
        if self.height_gap_since is None:
            self.height_gap_since = now
        if now - self.height_gap_since > self.config.height_gap_s:
            self._enter_failsafe(
                Failsafe.HEIGHT_DISAGREEMENT, now, out, gap_m=round(gnss_down_m - down_m, 2)
            )

    def on_command(self, cmd: OperatorCommand, now: float) -> list[Action]:
        """An operator command (already authenticated by the host)."""
        out: list[Action] = []
        if cmd.kind == CommandKind.POSE and cmd.pose is not None:
            self._adopt_pose(cmd.pose, now, out)
        elif cmd.kind == CommandKind.FOLLOW:
            rate = float(cmd.rate_rad_s)
            if not math.isfinite(rate):
                self.rejected += 1
                return out
            self.follow_base_rad = self.bearing_offset_rad(now)
            self.follow = (now, rate) if rate != 0.0 else None
            self.revision += 1
            if self.phase in (Phase.FORMING, Phase.FOLLOWING):
                self._set_phase(Phase.FOLLOWING if rate else Phase.FORMING, now, out)
            out.append(Log("follow", {"rate_rad_s": rate}))
        elif cmd.kind == CommandKind.HOLD:
            if self.phase.flies_setpoints:
                self.hold_point_ned = self._here()
                self._set_phase(Phase.HOLDING, now, out)
        elif cmd.kind == CommandKind.RESUME:
            if self.phase is Phase.HOLDING and self.failsafe is None:
                self._set_phase(Phase.FOLLOWING if self.follow else Phase.FORMING, now, out)
        elif cmd.kind == CommandKind.LAND:
            out += self.leave(now)
            self._set_phase(Phase.LANDING, now, out)
            out.append(Land("operator"))
        elif cmd.kind == CommandKind.RETURN:
            out += self.leave(now)
            self._set_phase(Phase.RETURNING, now, out)
            out.append(ReturnHome("operator"))
        else:
            self.rejected += 1
        return out

    # ------------------------------------------------------------------ battery relief

    def relieve(self, now: float) -> list[Action]:
        """Become a relief: take a tired member's slot over instead of joining.

        The host calls it right after :meth:`start` (before the agent's first tick, so
        that it never claims).  The agent defers its claim and keeps learning the view;
        every :data:`RELIEF_PERIOD_S` the core picks, from the state broadcasts it hears,
        the member to relieve (:meth:`relief_choice`), flies to :data:`RELIEF_ABOVE_M`
        above that member's slot target and holds there (phase HOLDING, no slot).  The
        member hands over when it sees that (:meth:`_check_relieved`: its LEAVE), and the
        relief takes over when it hears that LEAVE (:meth:`take_over`).  With nobody to
        relieve for :data:`RELIEF_PATIENCE_S` after the climb, or when its member
        vanishes without a LEAVE (crashed, unheard), it joins as an ordinary joiner
        (:meth:`join_instead`).  Only a ``gossip-rank`` agent can wait: with another
        protocol nothing happens (the drone joins as it would).
        """
        agent = self.agent
        if not isinstance(agent, GossipRankAgent) or agent.slot is not None:
            return []
        if self.relief is None:
            agent.defer_claim()
            self.relief = Relief(since_s=now)
            self._next_relief = now
        return [Log("relief", {"swap_pct": self.config.swap_pct})]

    def relief_point(self, slot: int, fleet_size: int, now: float) -> FloatArray:
        """Where a relief of ``slot`` (of ``fleet_size``) waits: :data:`RELIEF_ABOVE_M`
        above that slot's target (m NED, this drone's epoch and bearing offset)."""
        p = self._slot_target(slot, fleet_size, self.bearing_offset_rad(now)).copy()
        p[2] -= RELIEF_ABOVE_M
        return p

    def relief_choice(self, now: float) -> tuple[Hashable, Neighbour, FloatArray] | None:
        """The member this relief should relieve, from what it heard: (sender, its
        neighbour entry, the relief point m NED), None when there is none.

        Candidates: members heard within :data:`RELIEF_FRESH_S` that did not announce a
        departure, with a slot, this drone's mission epoch, a reported battery at or below
        ``swap_pct`` (any charge without one), in a phase of the formation.  The reliefs
        heard (no slot, HOLDING, as fresh) and this one share them out the same way on
        every relief: the nearest (relief, relief point) pair first, then the nearest of
        the rest, and so on (this drone's distance to its current point counts
        :data:`RELIEF_MARGIN_M` less, so that a near tie does not flip back and forth).  A
        relief flying to its point gets nearer to it than to any other, so the sharing
        stands as the reliefs fly, and two reliefs do not wait for the same member.
        """
        if self.position_ned is None:
            return None
        swap = self.config.swap_pct
        live = self._heard_since(now - RELIEF_FRESH_S)
        cands: list[tuple[Hashable, Neighbour, FloatArray]] = []
        for sender, nb in live:
            slot, size, pct = nb.slot, nb.fleet_size, nb.battery_pct
            if slot is None or not size or not 0 <= slot < size or pct is None:
                continue
            if nb.epoch != self.epoch or nb.phase not in _RELIEVABLE:
                continue
            if swap is None or pct <= swap:
                cands.append((sender, nb, self.relief_point(slot, size, now)))
        if not cands:
            return None
        reliefs = np.array(
            [self.position_ned]
            + [n.position_ned for _, n in live if n.slot is None and n.phase is FlightPhase.HOLDING]
        ).reshape(-1, 3)
        points = np.array([c[2] for c in cands]).reshape(-1, 3)
        gaps = np.linalg.norm(reliefs[:, None, :] - points[None, :, :], axis=2)  # (R, C)
        current = self.relief.sender if self.relief is not None else None
        for j, c in enumerate(cands):
            if c[0] == current:
                gaps[0, j] -= RELIEF_MARGIN_M
        for _ in range(min(gaps.shape)):
            i, j = divmod(int(np.argmin(gaps)), gaps.shape[1])
            if i == 0:
                sender, nb, point = cands[j]
                return sender, nb, point
            gaps[i, :] = np.inf  # that relief's member
            gaps[:, j] = np.inf
        return None

    def _relief_step(self, now: float, out: list[Action]) -> None:
        """A relief's periodic decision (see :meth:`relieve`)."""
        r = self.relief
        agent = self.agent
        if (
            r is None
            or r.status is not ReliefStatus.WAITING
            or not isinstance(agent, GossipRankAgent)
        ):
            self._next_relief = None
            return
        if self.stop_reason is not None or self.phase not in (Phase.TAKEOFF, Phase.HOLDING):
            return  # a failsafe, a skewed clock: wait
        if self.climbing:
            return  # climb first, over the take-off point
        if r.pending is not None:  # a LEAVE we could not tie to our member: is it silent?
            seq, token, heard = r.pending
            if now < heard + RELIEF_SILENT_S:
                return
            r.pending = None
            nb = self.neighbours.get(r.sender) if r.sender is not None else None
            if nb is not None and nb.heard_s < heard + RELIEF_PERIOD_S:
                self._relief_takes_over((seq, token), now, out)  # it fell silent at once
                return
        if r.sender is not None and self._relief_member_gone(r.sender, now):
            if r.arrived:
                # gone without a LEAVE we heard (it crashed, or the LEAVE was lost: then
                # our view, which takes no repairs before it claims, still holds its key)
                self._relief_join("relieved_drone_gone", now, out)
                return
            r.sender, r.key = None, None  # on the way: choose again
        if r.sender is not None and r.arrived:
            # there: stay with this member (its LEAVE and copies may still be on the way
            # when its states stop), following its slot while it broadcasts one
            nb = self.neighbours[r.sender]
            if nb.heard_s >= now - RELIEF_FRESH_S and nb.epoch == self.epoch:
                self._relief_wait_for(r.sender, nb, now, out)
            return
        choice = self.relief_choice(now)
        if choice is None:
            if r.idle_since is None:
                r.idle_since = now
            if now - r.idle_since > RELIEF_PATIENCE_S:
                self._relief_join("nobody_to_relieve", now, out)
                return
            if self.phase is Phase.TAKEOFF:
                self.hold_point_ned = self._here()
                self._set_phase(Phase.HOLDING, now, out)
            return
        r.idle_since = None
        self._relief_wait_for(choice[0], choice[1], now, out)

    def _relief_wait_for(
        self, sender: Hashable, nb: Neighbour, now: float, out: list[Action]
    ) -> None:
        """Wait for member ``sender`` (its state ``nb``): its key in our view, the hold
        point above its slot target."""
        r = self.relief
        assert r is not None and isinstance(self.agent, GossipRankAgent)
        slot, size = nb.slot, nb.fleet_size
        assert slot is not None and size is not None
        if sender != r.sender:
            r.sender, r.key, r.arrived = sender, None, False
            out.append(
                Log(
                    "relief_target",
                    {"slot": slot, "fleet_size": size, "battery_pct": nb.battery_pct},
                )
            )
        view = self.agent.view
        if len(view) == size:  # our view agrees with the member's: its key
            r.key = view[slot]
        point = self.relief_point(slot, size, now)
        if self.hold_point_ned is None or not np.array_equal(self.hold_point_ned, point):
            self.hold_point_ned = point
            self.revision += 1
        here = self.position_ned
        r.arrived = here is not None and float(np.linalg.norm(here - point)) < 2 * RELIEF_READY_M
        self._set_phase(Phase.HOLDING, now, out)

    def _relief_member_gone(self, sender: Hashable, now: float) -> bool:
        """The member a relief waits for is silent (:data:`RELIEF_GONE_S`), announced
        its departure, lost its slot or is on its way down."""
        nb = self.neighbours.get(sender)
        return (
            nb is None
            or nb.departed
            or nb.heard_s < now - RELIEF_GONE_S
            or nb.slot is None
            or nb.phase in (FlightPhase.RETURNING, FlightPhase.LANDING, FlightPhase.LEFT)
        )

    def _relief_heard_leave(
        self, msg: LeaveMessage, sender: Hashable, now: float, out: list[Action]
    ) -> None:
        """A LEAVE reached a relief: the member it waits for -> take its slot over."""
        r = self.relief
        if r is None or r.status is not ReliefStatus.WAITING or self.stop_reason is not None:
            return
        if self._relieving(msg, sender):
            self._relief_takes_over((msg.seq, msg.token), now, out)
        elif r.arrived and r.pending is None:
            r.pending = (msg.seq, msg.token, now)  # ours if our member falls silent now

    def _relief_takes_over(self, key: tuple[int, int], now: float, out: list[Action]) -> None:
        r = self.relief
        assert r is not None
        r.status = ReliefStatus.TOOK_OVER
        self._next_relief = None
        out.append(Log("take_over", {"seq": key[0], "since_relief_s": now - r.since_s}))
        out += self.take_over(key, now)

    def _relieving(self, msg: LeaveMessage, sender: Hashable) -> bool:
        """Is ``msg`` (just handed to the agent) the LEAVE of the member we relieve?

        Its key is the one we mapped the member's slot to, or it comes from the member's
        sender, or (the views agreed only now) the key that left ranked at the member's
        slot in a view of the member's fleet size.
        """
        r = self.relief
        assert r is not None and isinstance(self.agent, GossipRankAgent)
        if r.key is not None and r.key[1] == msg.token:
            return True
        if r.sender is None:
            return False
        if sender is not None and sender == r.sender:
            return True
        nb = self.neighbours.get(r.sender)
        view = self.agent.view  # the LEAVE is out of it
        return (
            nb is not None
            and nb.fleet_size == len(view) + 1
            and nb.slot == bisect.bisect_left(view, (msg.seq, msg.token))
        )

    def _relief_join(self, why: str, now: float, out: list[Action]) -> None:
        r = self.relief
        assert r is not None
        r.status = ReliefStatus.JOINED
        self._next_relief = None
        out.append(Log("relief_joins", {"reason": why}))
        out += self.join_instead(now)

    def _check_relieved(self, sender: Hashable, now: float, out: list[Action]) -> None:
        """A member at its swap charge hands over when ``sender`` (just heard) is a relief
        waiting for it: no slot, HOLDING, nearly still (:data:`RELIEF_STILL_MS`) within
        :data:`RELIEF_READY_M` of this drone's relief point, in this drone's epoch, and
        this drone's slot has stood :data:`RELIEF_SETTLE_S`."""
        swap = self.config.swap_pct
        pct = self.battery_pct
        if swap is None or pct is None or pct > swap or self.stop_reason is not None:
            return
        if self.phase not in (Phase.FORMING, Phase.FOLLOWING):
            return
        if now - self._alloc_since < RELIEF_SETTLE_S:
            return
        nb = self.neighbours.get(sender)
        target = self.target_ned(now)
        if nb is None or target is None or nb.epoch != self.epoch:
            return
        target[2] -= RELIEF_ABOVE_M
        if float(np.linalg.norm(nb.position_ned - target)) >= RELIEF_READY_M:
            return
        if float(np.linalg.norm(nb.velocity_ned)) >= RELIEF_STILL_MS:
            return
        out += self.hand_over(now)

    def take_over(self, key: tuple[int, int], now: float) -> list[Action]:
        """The relief claims the key right after ``key`` (the relieved drone's, which
        leaves at the same time): it gets that drone's slot and nobody else's changes
        (:meth:`encircle.protocol.gossip_rank.GossipRankAgent.claim_beside`)."""
        out: list[Action] = []
        agent = self.agent
        if not isinstance(agent, GossipRankAgent):
            return out
        agent.claim_beside(key[0], key[1], now)
        self._emit(agent.tick(now), out)
        if self.phase is Phase.HOLDING:
            self._set_phase(Phase.FOLLOWING if self.follow else Phase.FORMING, now, out)
        self._check_allocation(now, out)
        return out

    def join_instead(self, now: float) -> list[Action]:
        """The relief's slot is gone (its drone left first): join as an ordinary joiner."""
        out: list[Action] = []
        agent = self.agent
        if isinstance(agent, GossipRankAgent) and agent.slot is None:
            agent.release_claim(now)
            self._emit(agent.tick(now), out)
            if self.phase is Phase.HOLDING:
                self._set_phase(Phase.FORMING, now, out)
            self._check_allocation(now, out)
        return out

    def hand_over(self, now: float) -> list[Action]:
        """The relieved drone: announce the departure (LEAVE) and fly home; the relief
        that waits above its slot claims beside its key when it hears the LEAVE."""
        out: list[Action] = [Log("hand_over", {"slot": self.slot, "battery_pct": self.battery_pct})]
        self._stop("battery_swap", now, out, home=True)
        leaves = [
            a for a in out if isinstance(a, Broadcast) and isinstance(a.message, LeaveMessage)
        ]
        if leaves:  # the relief must hear it: copies (a receiver drops the duplicates)
            self._leave_copies = (leaves[0], HAND_OVER_COPIES)
            self._next_leave = now + HAND_OVER_COPY_S
        return out

    def on_link(self, alive: bool, now: float) -> list[Action]:
        """The host's view of the autopilot link (MAVLink messages arriving or not)."""
        out: list[Action] = []
        if not alive and self.link_lost_since is None:
            self.link_lost_since = now
            out.append(Log("autopilot_link_lost", {}))
        elif alive and self.link_lost_since is not None:
            out.append(Log("autopilot_link_restored", {"after_s": now - self.link_lost_since}))
            self.link_lost_since = None
        elif (
            not alive
            and self.link_lost_since is not None
            and now - self.link_lost_since > self.config.link_hold_s
            and self.stop_reason is None
        ):
            self._stop(Failsafe.LINK_LOST.value, now, out)
        return out

    def _stop(self, reason: str, now: float, out: list[Action], *, home: bool = False) -> None:
        """End the flight: announce the departure, then land or return (``on_exit``, or
        always return with ``home``)."""
        self.stop_reason = reason
        self.hold_point_ned = self._here()
        out += self.leave(now)
        if home or self.config.on_exit == "rtl":
            self._set_phase(Phase.RETURNING, now, out)
            out.append(ReturnHome(reason))
        else:
            self._set_phase(Phase.LANDING, now, out)
            out.append(Land(reason))

    def tick(self, now: float) -> list[Action]:
        """Timers: protocol, state broadcast, pose rebroadcast, failsafe checks."""
        out: list[Action] = []
        if self.agent is not None:
            dl = self.agent.next_deadline
            if dl is not None and dl <= now:
                self._emit(self.agent.tick(now), out)
                self._check_allocation(now, out)
        if self._next_state is not None and now >= self._next_state:
            period = self.config.state_period_s or 0.1
            self._next_state = max(self._next_state + period, now - period)
            if self.position_ned is not None and self.phase is not Phase.LEFT:
                out.append(Broadcast(encode(self.state_message())))
        if self._next_pose is not None and now >= self._next_pose:
            self._next_pose = now + (self.config.pose_rebroadcast_s or 2.0)
            if self.pose_message is not None:
                out.append(Broadcast(encode(self.pose_message)))
        if self._next_check is not None and now >= self._next_check:
            # on a fixed grid (as the state broadcasts): a host that ticks late does not
            # drift the checks off the broadcasts' instants (one wake-up serves both)
            self._next_check = max(self._next_check + 0.1, now - 0.1)
            self._check_failsafes(now, out)
        if self._next_relief is not None and now >= self._next_relief:
            self._next_relief = max(self._next_relief + RELIEF_PERIOD_S, now - RELIEF_PERIOD_S)
            self._relief_step(now, out)
        if self._next_leave is not None and now >= self._next_leave:
            self._copy_leave(now, out)
        return out

    def _copy_leave(self, now: float, out: list[Action]) -> None:
        """One more copy of a hand-over's LEAVE (:data:`HAND_OVER_COPIES` in all)."""
        assert self._leave_copies is not None
        leave, left = self._leave_copies
        out.append(leave)
        self.messages_out += 1
        left -= 1
        self._leave_copies = (leave, left) if left > 0 else None
        self._next_leave = now + HAND_OVER_COPY_S if left > 0 else None

    def leave(self, now: float) -> list[Action]:
        """Announce the departure (the protocol's LEAVE); no more setpoints after it."""
        out: list[Action] = []
        if self.agent is not None and not self.agent.left:
            self._emit(self.agent.leave(now), out)
            out.append(Log("leave", {}))
        if self.phase not in (Phase.LANDING, Phase.RETURNING):
            self._set_phase(Phase.LEFT, now, out)
        self._next_state = None
        self._next_pose = None
        self._next_check = None
        self._next_relief = None
        return out

    # ------------------------------------------------------------------ control (N = 1)

    def live_neighbours(self, now: float) -> list[Neighbour]:
        """Neighbours heard within the timeout that did not announce a departure."""
        timeout = self.config.neighbour_timeout_s
        horizon = now - timeout if timeout is not None else -math.inf
        return [n for _, n in self._heard_since(horizon)]

    def _heard_since(self, horizon: float) -> list[tuple[Hashable, Neighbour]]:
        """(sender, neighbour) of the peers heard at or after ``horizon`` (s) that did not
        announce a departure and whose position is known."""
        return [
            (s, n)
            for s, n in self.neighbours.items()
            if not n.departed and n.heard_s >= horizon and math.isfinite(float(n.position_ned[0]))
        ]

    def control(self, now: float, dt: float) -> list[Action]:
        """One formation step for this drone on its own neighbour table -> [Setpoint] or []."""
        refs, ok, priority = self._references(now)
        if not ok[0] or self.position_ned is None or not self.phase.flies_setpoints:
            self._loop = None
            return []
        ref = refs[0]
        live = self.live_neighbours(now)
        pos = np.empty((1 + len(live), 3))
        vel = np.empty((1 + len(live), 3))
        tgt = np.full((1 + len(live), 3), np.nan)
        pos[0], vel[0] = self.position_ned, self.velocity_ned
        tgt[0] = priority[0]
        if live:
            vel[1:] = np.array([n.velocity_ned for n in live])
            # each neighbour where it is now by its last state (dead reckoning, capped)
            pos[1:] = extrapolated(
                np.array([n.position_ned for n in live]),
                vel[1:],
                now - np.array([n.state_s for n in live]),
                self.config.controller.avoidance.extrapolate_max_s,
            )
            tgt[1:] = self.neighbour_targets(live, now)
        if self._loop is None:
            self._loop = PositionLoopState.start((pos[:1] - self.centre_ned).reshape(1, 3))
        cmd, self._loop = formation_step(
            self._loop,
            pos,
            vel,
            ref.reshape(1, 3),
            tgt,
            dt,
            self.config.controller,
            centre_ned=self.centre_ned.reshape(1, 3),
            fresh=np.array([self._fresh]),
            obstacles=self.config.obstacles,
            # not while climbing from the take-off point (formation_step's keep_out_rows)
            keep_out=None if self.climbing else self.keep_out(),
        )
        self._fresh = False
        return [Setpoint(cmd.velocity_ned[0].copy(), float(cmd.yaw_rad[0]))]

    def neighbour_targets(self, neighbours: list[Neighbour], now: float) -> FloatArray:
        """Slot targets (M, 3) of neighbours from their broadcast slot and fleet size.

        Computed with this drone's mission epoch, without border following (a neighbour's
        following offset is not broadcast); a neighbour that broadcast no slot gets NaN.
        """
        out = np.full((len(neighbours), 3), np.nan)
        for i, n in enumerate(neighbours):
            if n.slot is not None and n.fleet_size and 0 <= n.slot < n.fleet_size:
                out[i] = self._slot_target(n.slot, n.fleet_size, 0.0)
        return out

    def keep_out(self) -> KeepOut | None:
        """The keep-out of the current shape (None without one); cached per epoch."""
        margin = self.config.keep_out_margin_m
        if margin is None:
            return None
        cached = self._keep_out
        if cached is None or cached[0] != self.epoch:
            ko = KeepOut.around(self.shape, margin, centre_ned=self.centre_ned)
            self._keep_out = cached = (self.epoch, ko)
        return cached[1]

    def state_message(self) -> StateMessage:
        """This drone's state broadcast (position and velocity NED, slot, fleet size)."""
        assert self.position_ned is not None
        p, v = self.position_ned, self.velocity_ned
        fs = WireFailsafe.NONE
        reason = self.failsafe.value if self.failsafe is not None else self.stop_reason
        if self.skew_hold:
            reason = Failsafe.CLOCK_SKEW.value
        if reason is not None:
            fs = WireFailsafe.__members__.get(reason.upper(), WireFailsafe.OTHER)
        battery = None
        if self.battery_pct is not None and math.isfinite(self.battery_pct):
            battery = int(min(max(self.battery_pct, 0.0), 100.0))
        yaw = None if self.yaw_rad is None else float(np.mod(self.yaw_rad, 2.0 * math.pi))
        if yaw is not None and yaw >= 2.0 * math.pi:
            yaw = 0.0
        return StateMessage(
            position_ned=(float(p[0]), float(p[1]), float(p[2])),
            velocity_ned=(float(v[0]), float(v[1]), float(v[2])),
            slot=self.slot,
            fleet_size=self.fleet_size,
            mission_epoch=self.epoch,
            phase=FlightPhase[self.phase.name],
            failsafe=fs,
            battery_pct=battery,
            yaw_rad=yaw,
        )

    # ------------------------------------------------------------------ internals

    def _emit(self, messages: list[Message], out: list[Action]) -> None:
        for m in messages:
            out.append(Broadcast(encode(m), m))
            self.messages_out += 1

    def _here(self) -> FloatArray | None:
        return None if self.position_ned is None else self.position_ned.copy()

    def _set_phase(self, phase: Phase, now: float, out: list[Action]) -> None:
        if phase is self.phase:
            return
        out.append(Log("phase", {"from": self.phase.value, "to": phase.value, "t_s": now}))
        self.phase = phase
        self.revision += 1

    def _check_allocation(self, now: float, out: list[Action]) -> None:
        alloc = (self.slot, self.fleet_size)
        if alloc != self._last_alloc:
            self._last_alloc = alloc
            self._alloc_since = now
            self.revision += 1
            out.append(Log("slot", {"slot": alloc[0], "fleet_size": alloc[1]}))
        if self.skew_hold:
            return
        if self.phase is Phase.TAKEOFF and self.climbed and self.has_target:
            self.hold_point_ned = self._here()
            self._set_phase(Phase.FOLLOWING if self.follow else Phase.FORMING, now, out)

    def _on_state(self, msg: StateMessage, sender: Hashable, now: float) -> None:
        # the finite check on the six floats first: a state arrives ~10 times a second
        # from every neighbour, and NumPy's per-call cost would be most of its handling
        values = (*msg.position_ned, *msg.velocity_ned)
        if not all(map(math.isfinite, values)):
            self.rejected += 1
            return
        pos = np.array(values[:3], dtype=np.float64)
        vel = np.array(values[3:], dtype=np.float64)
        nb = self.neighbours.get(sender)
        if nb is None:
            self.neighbours[sender] = Neighbour(
                pos,
                vel,
                msg.slot,
                msg.fleet_size,
                now,
                False,
                msg.phase,
                msg.battery_pct,
                msg.mission_epoch,
                now,
            )
        else:
            nb.position_ned, nb.velocity_ned = pos, vel
            nb.slot, nb.fleet_size, nb.heard_s = msg.slot, msg.fleet_size, now
            nb.departed = False
            nb.phase, nb.battery_pct, nb.epoch = msg.phase, msg.battery_pct, msg.mission_epoch
            nb.state_s = now
        if len(self.neighbours) > 4096:  # a flood of senders: forget the stalest
            stale = min(self.neighbours, key=lambda k: self.neighbours[k].heard_s)
            del self.neighbours[stale]

    def _adopt_pose(self, msg: PoseMessage, now: float, out: list[Action]) -> None:
        if msg.epoch <= self.epoch:
            return
        try:
            pose, ref = pose_from_message(msg)
            centre = self._centre_of(ref)
            if centre is None:
                raise ValueError("reference point too far")
        except (EncircleError, ValueError, TypeError):
            self.rejected += 1
            out.append(Log("pose_rejected", {"epoch": int(msg.epoch)}))
            return
        self.shape = self.base_shape.with_pose(pose)
        self.centre_ned = centre
        self.epoch = int(msg.epoch)
        self.operator.accept_pose(self.epoch)
        self.reassembler.advance(self.epoch)
        self.pose_message = msg
        self._loop = None  # C may have moved: restart the smoothers
        self.revision += 1
        if self.config.pose_rebroadcast_s is not None:
            self._next_pose = now + self.config.pose_rebroadcast_s
        out.append(
            Log(
                "pose",
                {
                    "epoch": self.epoch,
                    "scale": pose.scale,
                    "rotation_rad": pose.rotation_rad,
                    "reference": [ref.lat_deg, ref.lon_deg, ref.alt_m],
                },
            )
        )

    def _centre_of(self, ref: Reference) -> FloatArray | None:
        """A new reference point C in this drone's frame (m NED from the original C), None
        when it is not finite or farther than :data:`MAX_RANGE_M`."""
        c = np.asarray(
            geodetic_to_ned(ref.lat_deg, ref.lon_deg, ref.alt_m, self.reference), dtype=np.float64
        ).reshape(3)
        if not np.all(np.isfinite(c)) or float(np.linalg.norm(c)) > MAX_RANGE_M:
            return None
        return c

    def _check_mission(self, mission: Mission) -> str | None:
        """A whole-mission update must keep C within 50 km of the frame's origin."""
        if self._centre_of(mission.reference) is None:
            return "the new reference point is more than 50 km away"
        return None

    def _adopt_mission(self, mission: Mission, epoch: int, now: float, out: list[Action]) -> None:
        """Adopt a whole new mission (shape, pose and reference) at ``epoch``."""
        if epoch <= self.epoch or not self.operator.accept_mission(epoch):
            return
        centre = self._centre_of(mission.reference)
        assert centre is not None  # the reassembler's validate (_check_mission) passed
        self.centre_ned = centre
        self.base_shape = mission.shape
        self.shape = mission.shape
        self.epoch = int(epoch)
        self.reassembler.advance(self.epoch)
        self.pose_message = None  # the mission replaces the pose we rebroadcast
        self._loop = None
        self.revision += 1
        out.append(Log("mission", {"epoch": self.epoch, "source": dict(mission.source)}))

    def _enter_failsafe(
        self, why: Failsafe, now: float, out: list[Action], **fields: object
    ) -> None:
        if self.failsafe is why:
            return
        first = self.failsafe is None
        self.failsafe = why
        self.revision += 1
        out.append(Log("failsafe", {"reason": why.value, **jsonable(fields)}))
        if first and self.phase.flies_setpoints:
            self.failsafe_since = now
            self._resume_phase = self.phase
            self._set_phase(Phase.FAILSAFE, now, out)
            out.append(Hold(why.value))
            if self._next_check is None:  # the hold's landing timer (failsafe_land_s)
                self._next_check = now + 0.1

    def _leave_failsafe(self, now: float, out: list[Action]) -> None:
        why = self.failsafe
        self.failsafe = None
        self.failsafe_since = None
        self.revision += 1
        out.append(Log("failsafe_cleared", {"reason": why.value if why else None}))
        if not self._watching:  # the checks ran for the hold's landing timer only
            self._next_check = None
        if self.phase is Phase.FAILSAFE:
            self.hold_point_ned = self._here()
            self._set_phase(self._resume_phase, now, out)

    @property
    def _watching(self) -> bool:
        """The periodic checks watch the fix's age or the neighbours (else they run only
        while a failsafe holds, for its landing timer)."""
        cfg = self.config
        return cfg.position_timeout_s is not None or bool(cfg.neighbour_timeout_s)

    def _check_failsafes(self, now: float, out: list[Action]) -> None:
        cfg = self.config
        if (
            self.phase is Phase.FAILSAFE
            and self.failsafe_since is not None
            and now - self.failsafe_since > cfg.failsafe_land_s
            and self.stop_reason is None
        ):
            reason = self.failsafe.value if self.failsafe is not None else "failsafe"
            self._stop(reason, now, out)
            return
        if (
            cfg.position_timeout_s is not None
            and self.phase.flies_setpoints
            and now - self.position_s > cfg.position_timeout_s
        ):
            self._enter_failsafe(
                Failsafe.POSITION_STALE, now, out, age_s=round(now - self.position_s, 3)
            )
        if cfg.neighbour_timeout_s is None or self.phase not in (
            Phase.FORMING,
            Phase.FOLLOWING,
            Phase.HOLDING,
        ):
            return
        expected = [n for n in self.neighbours.values() if not n.departed]
        if self.heard_any and expected and not self.live_neighbours(now):
            if self.isolated_since is None:
                self.isolated_since = now
                self.hold_point_ned = self._here()
                self._set_phase(Phase.HOLDING, now, out)
                out.append(Log("isolated_hold", {"neighbours_lost": len(expected)}))
            elif now - self.isolated_since > cfg.isolation_hold_s:
                self.stop_reason = Failsafe.ISOLATED.value
                out += self.leave(now)
                exit_action: Action = Land(Failsafe.ISOLATED.value)
                if cfg.on_exit == "rtl":
                    exit_action = ReturnHome(Failsafe.ISOLATED.value)
                self._set_phase(
                    Phase.LANDING if cfg.on_exit == "land" else Phase.RETURNING, now, out
                )
                out.append(exit_action)
        elif self.isolated_since is not None:
            out.append(Log("neighbours_back", {"after_s": now - self.isolated_since}))
            self.isolated_since = None
            if self.phase is Phase.HOLDING and not self.skew_hold:
                self._set_phase(Phase.FOLLOWING if self.follow else Phase.FORMING, now, out)


_WIRE_KINDS = {
    WireCommand.HOLD: CommandKind.HOLD,
    WireCommand.LAND: CommandKind.LAND,
    WireCommand.RETURN: CommandKind.RETURN,
    WireCommand.RESUME: CommandKind.RESUME,
    WireCommand.FOLLOW_SPEED: CommandKind.FOLLOW,
}


def _operator_command(msg: CommandMessage) -> OperatorCommand:
    """The core's command for a wire command (whose epoch was accepted)."""
    return OperatorCommand(_WIRE_KINDS[msg.kind], rate_rad_s=float(msg.rate_rad_s))

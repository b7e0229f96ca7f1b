"""One drone of a real fleet: mission, protocol agent, controller, vehicle, multicast.

:func:`run_agent` is the whole life of a drone's companion-computer process (asyncio,
single-threaded):

1. read the mission (:func:`encircle.mission.load_mission`) and the fleet key, join the
   authenticated multicast group (:mod:`encircle.runtime.transport`);
2. connect to the autopilot (:class:`encircle.vehicle.mavlink.MavlinkVehicle`), wait for
   its heartbeat and a position fix, request the telemetry streams;
3. start the same sans-IO protocol agent as the simulator
   (:func:`encircle.protocol.create_agent`) and broadcast a
   :class:`~encircle.protocol.StateMessage` (position, velocity, slot) at ``state_hz``,
   which is the neighbours' avoidance input and this drone's heartbeat;
4. take off (ArduPilot GUIDED + NAV_TAKEOFF; PX4 NAV_TAKEOFF then OFFBOARD after a
   setpoint stream) and run the controller of :mod:`encircle.control` at ``control_hz``:
   target ``M(β_slot)`` of the mission's shape, repulsion from the neighbours' broadcast
   positions, velocity + yaw-toward-C setpoints to the autopilot;
5. on SIGINT/SIGTERM: broadcast the protocol's LEAVE, then LAND (or RTL) and exit.

Failure handling (documented in ``docs/runtime.md``):

* autopilot link lost (no MAVLink message for ``MavlinkConfig.link_timeout_s``): the agent
  stops commanding and waits ``link_hold_s``; the autopilot itself holds (ArduPilot stops
  after GUID_TIMEOUT; PX4 runs its offboard-loss failsafe after COM_OF_LOSS_T).  If the
  link does not come back, the agent leaves the fleet (LEAVE) and keeps requesting LAND /
  RTL until the link returns or ``exit_timeout_s`` has passed;
* all neighbours silent (at least one peer heard before, none for ``neighbour_timeout_s``,
  and none of them announced its departure): hold position (zero velocity); after
  ``isolation_hold_s`` more, leave and LAND / RTL.

Frames: positions are NED in metres relative to the mission's reference point C
(computed from the autopilot's GLOBAL_POSITION_INT with :func:`encircle.geo.geodetic_to_ned`),
velocities m/s NED, yaw rad from north.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import math
import os
import random
import signal
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from encircle._io import atomic_write_text, jsonable
from encircle.control import ControllerConfig, Obstacles
from encircle.drone import (
    Action,
    Broadcast,
    CommandKind,
    CoreConfig,
    DroneCore,
    Hold,
    Land,
    LinkHealth,
    Log,
    OperatorCommand,
    Phase,
    ReturnHome,
    Setpoint,
    Takeoff,
)
from encircle.errors import EncircleError
from encircle.limits import DEFAULT_CONTROL_HZ
from encircle.mission import Mission, load_mission
from encircle.protocol.parameters import Options
from encircle.runtime.logs import JsonLinesLog
from encircle.runtime.security import Authenticator, Opened
from encircle.runtime.transport import BATCH_MAX, MulticastConfig, MulticastTransport
from encircle.vehicle.base import Mode, VelocitySetpoint
from encircle.vehicle.mavlink import MavlinkConfig, MavlinkError, MavlinkVehicle
from encircle.vehicle.sequences import SequenceError, arm, enter_mode, take_off

FloatArray = NDArray[np.float64]


#: Vertical speed (m/s) at which a drone finishes a climb its autopilot cut short.
CLIMB_FINISH_MS = 1.0


@dataclass(frozen=True)
class AgentConfig:
    """Settings of one drone process (SI units).

    control_hz: controller and setpoint rate (>= 10 Hz for the autopilots);
    state_hz: state broadcast rate (>= 5 Hz); takeoff_m: take-off height above home;
    min_height_m: targets are never below home + this; on_exit: ``"land"`` or ``"rtl"``;
    neighbour_timeout_s: a neighbour's state older than this is forgotten;
    isolation_hold_s / link_hold_s: hold times of the two failsafes (see module doc);
    failsafe_land_s: how long (s) the position failsafe holds before the drone leaves and lands;
    startup_timeout_s: heartbeat + fix + take-off must succeed within this;
    listen_s: the group is listened to at least this long before joining, so that another
    fleet or a skewed clock is heard before take-off;
    status_path: JSON status file rewritten every ``status_period_s`` and at exit
    (``None``: none); protocol: the allocation protocol's name (default protocol);
    protocol_options: its parameters ``((name, value), ...)`` (:attr:`CoreConfig.protocol_options`);
    seed: seed of the protocol agent's random generator (None: from the OS).
    reserve_pct / swap_pct: the battery charges (%) at which the drone leaves and lands,
    and at which it hands its slot over to a relief (:attr:`CoreConfig.swap_pct`);
    relief: fly as a relief (:meth:`DroneCore.relieve`) instead of joining.
    batch_settled: while the protocol agent is settled, read the group once per control
    step (the datagrams of the last period, in arrival order) instead of on every
    arrival: the process then wakes once per period instead of once per datagram
    (N drones x ``state_hz`` a second).  A change (a CLAIM, LEAVE, FULL) is then handled up
    to one control period late, and the agent reads on arrival again until it has
    settled.  Neighbour states are read before every control step either way.
    """

    mission_path: str
    mavlink: MavlinkConfig
    group: MulticastConfig
    key: bytes
    protocol: str | None = None
    protocol_options: Options = ()
    control_hz: float = DEFAULT_CONTROL_HZ
    state_hz: float = 10.0
    takeoff_m: float = 5.0
    min_height_m: float = 2.0
    on_exit: str = "land"
    neighbour_timeout_s: float = 3.0
    isolation_hold_s: float = 10.0
    link_hold_s: float = 5.0
    failsafe_land_s: float = 30.0
    exit_timeout_s: float = 30.0
    startup_timeout_s: float = 90.0
    listen_s: float = 2.0
    status_path: str | None = None
    status_period_s: float = 1.0
    pose_rebroadcast_s: float = 2.0
    log_path: str | None = None
    seed: int | None = None
    position_timeout_s: float = 1.0
    reserve_pct: float | None = 25.0
    swap_pct: float | None = None
    relief: bool = False
    follow_at_s: float | None = None
    follow_rate_deg_s: float = 0.0
    obstacles: tuple[tuple[float, float, float, float], ...] = ()
    controller: ControllerConfig = field(default_factory=ControllerConfig)
    batch_settled: bool = True

    def __post_init__(self) -> None:
        if self.on_exit not in ("land", "rtl"):
            raise EncircleError(f"on_exit must be 'land' or 'rtl', got {self.on_exit!r}")
        if not self.control_hz >= 2.0 or not self.state_hz >= 1.0:
            raise EncircleError("control_hz must be >= 2 and state_hz >= 1")


def core_config_for(config: AgentConfig) -> CoreConfig:
    """The drone core's settings for an agent's settings."""
    obstacles = Obstacles.none()
    if config.obstacles:
        arr = np.asarray(config.obstacles, dtype=np.float64).reshape(-1, 4)
        obstacles = Obstacles(arr[:, :3].copy(), arr[:, 3].copy())
    return CoreConfig(
        protocol=config.protocol,
        protocol_options=config.protocol_options,
        takeoff_m=config.takeoff_m,
        min_height_m=config.min_height_m,
        state_period_s=1.0 / config.state_hz,
        pose_rebroadcast_s=config.pose_rebroadcast_s,
        neighbour_timeout_s=config.neighbour_timeout_s,
        isolation_hold_s=config.isolation_hold_s,
        position_timeout_s=config.position_timeout_s,
        reserve_pct=config.reserve_pct,
        swap_pct=config.swap_pct,
        link_hold_s=config.link_hold_s,
        failsafe_land_s=config.failsafe_land_s,
        on_exit=config.on_exit,
        controller=config.controller,
        obstacles=obstacles,
    )


class DroneProcess:
    """The runtime host of one drone core: multicast, MAVLink, clocks and signals.

    Every decision is the core's (:class:`encircle.drone.DroneCore`); this class only
    carries its inputs in (datagrams, vehicle telemetry, time) and executes its actions
    (broadcast, setpoint, hold, land, return, log).
    """

    def __init__(self, config: AgentConfig, mission: Mission | None = None) -> None:
        self.config = config
        self.mission = mission if mission is not None else load_mission(config.mission_path)
        self.log = JsonLinesLog(config.log_path)
        self.auth = Authenticator(config.key)
        self.transport = MulticastTransport(config.group, self.auth, self._on_datagram)
        self.vehicle = MavlinkVehicle(
            replace(config.mavlink, reference=self.mission.reference)
            if config.mavlink.reference is None
            else config.mavlink
        )
        seed = config.seed if config.seed is not None else int.from_bytes(os.urandom(8), "big")
        self.core = DroneCore(
            self.mission,
            core_config_for(config),
            rng=random.Random(seed),
            now=time.monotonic(),
        )
        self.core.wall_offset_s = time.time() - time.monotonic()  # for operator commands
        self.phase = "starting"  # the host's own start-up stages, then the core's phase
        self.stop_reason: str | None = None
        self.stop_event: asyncio.Event | None = None
        self.state_broadcasts = 0
        self.first_state_s: float | None = None
        self.last_state_s: float | None = None
        self._t0 = time.monotonic()
        self._cpu0 = time.process_time()
        self.exit_code = 0
        self._flying = False  # the autopilot flies our setpoints (after take-off)
        self._follow_due: float | None = None
        self._last_fix_s = -math.inf
        self._t_started = -math.inf  # when the group was joined (loop time)
        self._next_control: float | None = None  # the control grid (loop time)
        self.refusal: str | None = None
        self._loop: asyncio.AbstractEventLoop | None = None  # the running loop (its clock)
        self._batched = False  # the group is read once per control step (settled)

    # -- the core's actions ------------------------------------------------------------
    def _now(self) -> float:
        loop = self._loop
        return (loop if loop is not None else asyncio.get_running_loop()).time()

    def execute(self, actions: Sequence[Action]) -> None:
        """Carry out the core's actions with this process's I/O."""
        for a in actions:
            if isinstance(a, Broadcast):
                try:
                    self.transport.send(a.payload)
                except (EncircleError, ValueError, OSError) as exc:
                    self.log.event("send_error", error=str(exc))
                    continue
                if a.payload[2:3] == b"\x10":  # Kind.STATE
                    now = self._now()
                    self.state_broadcasts += 1
                    if self.first_state_s is None:
                        self.first_state_s = now
                    self.last_state_s = now
            elif isinstance(a, Setpoint):
                if self._flying:
                    self.vehicle.send_velocity(a.velocity_ned, a.yaw_rad)
            elif isinstance(a, Hold):
                if self._flying:
                    self.vehicle.hold()
            elif isinstance(a, (Land, ReturnHome)):
                self.stop_reason = self.stop_reason or a.reason or "stop"
                planned = self.core.stop_reason in (None, "battery_reserve", "battery_swap")
                if not planned and self.exit_code == 0:
                    self.exit_code = 1  # a failsafe ended the flight
                if self.stop_event is not None:
                    self.stop_event.set()
            elif isinstance(a, Log):
                self.log.event(a.event, **dict(a.fields))

    def _on_datagram(self, opened: Opened, now: float) -> None:
        self.execute(self.core.on_datagram(opened.payload, opened.nonce, now))

    def apply_pose(self, msg: Any) -> bool:
        """Adopt a pose message as the operator's command; True if its epoch was newer."""
        before = self.core.epoch
        self.execute(self.core.on_command(OperatorCommand(CommandKind.POSE, pose=msg), self._now()))
        return self.core.epoch != before

    def _feed_link_health(self, now: float) -> None:
        """The authentication layer's clock offset and foreign fleets -> the core."""
        off = self.auth.clock_offset()
        foreign = tuple(f.key_id.hex() for f in self.auth.foreign_fleets(within_s=10.0))
        health = LinkHealth(off.offset_s, off.skewed, foreign)
        self.execute(self.core.on_link_health(health, now))

    def _read_vehicle(self, now: float) -> None:
        # a new fix since the core last saw one (state() itself is also read by sequences);
        # nothing to convert when none came (the reader callback polls the link)
        fix_s = self.vehicle.telemetry.last_position_s
        fresh = fix_s > self._last_fix_s
        if not fresh and self.core.position_ned is not None:
            return
        st = self.vehicle.state()
        if not np.all(np.isfinite(st.position_ned)) and self.core.position_ned is None:
            return  # no fix yet
        self._last_fix_s = fix_s
        self.execute(self.core.on_vehicle(replace(st, fresh_fix=True), now))

    def status(self) -> dict[str, Any]:
        """Everything worth knowing about this drone now (JSON-ready)."""
        wall = time.monotonic() - self._t0
        rate = None
        if self.first_state_s is not None and self.last_state_s is not None:
            span = self.last_state_s - self.first_state_s
            if span > 0:
                rate = (self.state_broadcasts - 1) / span
        t = self.vehicle.telemetry
        core = self.core
        p = core.agent
        counters = self.transport.counters()
        now = time.monotonic()
        target = core.target_ned(now)
        pos = core.position_ned
        return {
            "pid": os.getpid(),
            "phase": core.phase.value if self.phase == "core" else self.phase,
            "failsafe": core.failsafe.value if core.failsafe is not None else None,
            "stop_reason": self.stop_reason,
            "nonce": self.auth.nonce.hex(),
            "slot": core.slot,
            "fleet_size": core.fleet_size,
            "settled": core.settled,
            "battery_pct": core.battery_pct,
            "epoch": core.epoch,
            "position_ned": None if pos is None else pos.tolist(),
            "target_ned": None if target is None else target.tolist(),
            "neighbours": len(core.live_neighbours(now)),
            "autopilot": t.autopilot.value if t.autopilot is not None else None,
            "mode": t.mode,
            "armed": t.armed,
            "receive": "batched" if self._batched else "immediate",
            "datagrams": {
                "sent": counters["sent"],
                # datagrams of others (our own multicast echoes are not counted)
                "received": counters["received"] - counters["echoes"],
                "rejected": counters["rejected"]
                + core.rejected
                + (int(p.rejected) if p is not None else 0),
                "rejected_by_reason": counters["rejected_by_reason"],
                "echoes": counters["echoes"],
                "decode_errors": core.rejected,
                "protocol_rejected": int(p.rejected) if p is not None else 0,
            },
            "protocol_messages": {"in": core.messages_in, "out": core.messages_out},
            "state_broadcasts": self.state_broadcasts,
            "state_rate_hz": rate,
            "setpoints_sent": self.vehicle.setpoints_sent,
            "last_setpoint_ned": getattr(self.vehicle, "last_setpoint_ned", None),
            "wall_s": wall,
            "cpu_s": time.process_time() - self._cpu0,
        }

    def write_status(self) -> None:
        """Rewrite the status file atomically (if configured)."""
        if self.config.status_path is None:
            return
        try:
            text = json.dumps(jsonable(self.status()))
            atomic_write_text(self.config.status_path, text, durable=False)
        except OSError as exc:
            self.log.event("status_write_error", error=str(exc))

    # -- async steps -----------------------------------------------------------------
    async def _until(self, predicate: Any, timeout_s: float, what: str) -> None:
        deadline = self._now() + timeout_s
        while not predicate():
            if self.stop_event is not None and self.stop_event.is_set():
                raise _Stopped()
            if self._now() > deadline:
                raise MavlinkError(f"timed out after {timeout_s:g} s waiting for {what}")
            await asyncio.sleep(0.05)

    async def _sleep(self, seconds: float) -> None:
        """The sequences' sleep: ends a start-up or shutdown wait when a stop arrives."""
        if self.stop_event is not None and self.stop_event.is_set():
            raise _Stopped()
        await asyncio.sleep(seconds)

    async def _startup(self) -> None:

        v = self.vehicle
        self.phase = "connecting"
        await self._until(lambda: v.telemetry.system_id is not None, 60.0, "autopilot heartbeat")
        self.log.event(
            "autopilot",
            autopilot=v.telemetry.autopilot.value if v.telemetry.autopilot else None,
            system_id=v.telemetry.system_id,
            mode=v.telemetry.mode,
        )
        self.phase = "waiting_fix"
        deadline = self._now() + self.config.startup_timeout_s
        while not v.position_fix_ok():
            v.request_streams()
            with contextlib.suppress(MavlinkError):
                await self._until(v.position_fix_ok, 3.0, "position fix")
            if self._now() > deadline:
                raise MavlinkError("no GPS/EKF position fix")
        await self._until(lambda: np.all(np.isfinite(v.state().position_ned)), 5.0, "a position")
        self._read_vehicle(self._now())
        self.log.event("fix", position_ned=self.core.position_ned)
        # listen before joining: another fleet on the group, or a clock the peers
        # disagree with, must be heard before we take a slot or take off
        listen_until = self._t_started + self.config.listen_s
        while self._now() < listen_until:
            await self._sleep(0.1)
        self._feed_link_health(self._now())
        why = self.core.start_refusal()
        if why is not None:
            group = f"{self.config.group.group}:{self.config.group.port}"
            raise TakeoffRefused(f"not taking off on group {group}: {why}")
        # join the fleet now: allocation runs while we take off
        self.phase = "core"
        t_join = self._now()
        actions = self.core.start(t_join)
        if self.config.relief:  # before the agent's first tick: it must not claim
            actions += self.core.relieve(t_join)
        # the control steps on the core's state-broadcast grid (same start, same period
        # at the default rates): one wake-up per period serves both
        self._next_control = t_join
        self.execute([a for a in actions if not isinstance(a, Takeoff)])
        # the Vehicle interface's sequences (ArduPilot: GUIDED, arm, NAV_TAKEOFF; PX4: Hold,
        # arm, NAV_TAKEOFF, then OFFBOARD after > 1 s of setpoints)
        sleep, clock = self._sleep, self._now
        await enter_mode(v, Mode.READY, sleep=sleep, clock=clock)

        def retry(why: str) -> None:
            self.log.event("arm_retry", error=why)

        await arm(v, timeout_s=30.0, on_retry=retry, sleep=sleep, clock=clock)
        await take_off(v, self.core.config.takeoff_m, sleep=sleep, clock=clock)
        self._flying = True  # the control loop streams setpoints from now on
        if v.mode_name(Mode.GUIDED) != v.mode_name(Mode.READY):
            await self._sleep(1.5)  # PX4 wants > 1 s of setpoints at > 2 Hz before OFFBOARD
            await enter_mode(v, Mode.GUIDED, sleep=sleep, clock=clock)
        self.log.event("airborne", height_m=v.telemetry.relative_alt_m)
        if self.config.follow_at_s is not None:
            self._follow_due = self._now() + self.config.follow_at_s

    # -- periodic work ---------------------------------------------------------------
    def _control_step(self, now: float, dt: float) -> None:
        """One control step: the core's formation step (N = 1) -> the autopilot."""
        if not self._flying:
            return
        if self.core.climbing:
            self._finish_climb()
            return
        actions = self.core.control(now, dt)
        if actions:
            self.execute(actions)
        elif self.core.phase is Phase.FAILSAFE or self.core.phase.flies_setpoints:
            self.vehicle.hold()  # position not trusted / no reference: hover in place

    def _finish_climb(self) -> None:
        """The autopilot's take-off returned but the core has not seen the climb done:
        climb on to the take-off height (at most ``CLIMB_FINISH_MS``), straight up.

        A velocity setpoint ends an ArduPilot GUIDED take-off where it is, and the core
        judges the climb on the filtered position the autopilot reports; hovering in place
        there could leave the drone just short of the take-off height for good.
        """
        top = self.core.takeoff_point_ned
        here = self.core.position_ned
        st = self.vehicle.state()
        yaw = float(st.attitude_rad[2])
        yaw = yaw if math.isfinite(yaw) else 0.0
        if top is None or here is None or not np.all(np.isfinite(here)):
            self.vehicle.hold()
            return
        vz = float(np.clip(top[2] - here[2], -CLIMB_FINISH_MS, CLIMB_FINISH_MS))
        self.vehicle.send(VelocitySetpoint(np.array([0.0, 0.0, vz]), yaw))

    async def _periodic(self) -> None:
        """The host's one timer: MAVLink, core deadlines, control, status.

        The autopilot link is read here (every message pending, then the latest fix to the
        core) rather than on its own wake-up per message: the control step uses the
        latest fix either way, and the process wakes once per control period instead of
        once per telemetry message.
        """
        cfg = self.config
        loop_dt = 1.0 / cfg.control_hz
        start = self._now()
        self._next_control = start
        next_status = start
        next_health = start
        last_control = start
        assert self.stop_event is not None
        while not self.stop_event.is_set():
            self.vehicle.poll()  # every pending message; our heartbeat when due
            if self._batched:  # the datagrams of the last period
                self.transport.drain(BATCH_MAX)
            now = self._now()
            self._read_vehicle(now)
            if self.phase == "core":
                self.execute(self.core.on_link(self.vehicle.link_alive(), now))
            if now >= next_health:
                self._feed_link_health(now)
                next_health = now + 1.0
            if self._follow_due is not None and now >= self._follow_due:
                self._follow_due = None
                rate = math.radians(cfg.follow_rate_deg_s)
                self.execute(
                    self.core.on_command(OperatorCommand(CommandKind.FOLLOW, rate_rad_s=rate), now)
                )
            deadline = self.core.next_deadline
            if deadline is not None and deadline <= now:
                self.execute(self.core.tick(now))
            next_control = self._next_control
            assert next_control is not None
            if now >= next_control:
                self._control_step(now, now - last_control)
                last_control = now
                self._next_control = next_control = max(next_control + loop_dt, now - loop_dt)
            if now >= next_status:
                self.write_status()
                next_status = now + cfg.status_period_s
            # what this wake-up sent (our own multicast echo on one host) and what arrived
            # meanwhile is read now, not on one more wake-up
            self.transport.drain()
            self._choose_receive_mode()
            if self.stop_event.is_set():
                break
            wake = next_control
            deadline = self.core.next_deadline
            now = self._now()
            if deadline is not None and deadline > now:  # a past one waits for a tick
                wake = min(wake, deadline)
            await asyncio.sleep(min(max(wake - now, 0.002), 0.1))

    def _choose_receive_mode(self) -> None:
        """Read the group on every arrival while the allocation is in progress, in one
        batch per control step while it is settled (see ``AgentConfig.batch_settled``)."""
        batched = self.config.batch_settled and self.phase == "core" and self.core.settled
        if batched == self._batched:
            return
        self._batched = batched
        if batched:
            self.transport.pause()
        else:
            self.transport.resume()
        self.log.event("receive", mode="batched" if batched else "immediate")

    async def _shutdown(self) -> None:
        now = self._now()
        if self.core.phase not in (Phase.LEFT, Phase.LANDING, Phase.RETURNING):
            leave = self.core.leave(now)
        else:
            leave = []
        msgs = [a for a in leave if isinstance(a, Broadcast)]
        for _ in range(3):  # LEAVE over a lossy link: repeat (the protocol dedups)
            self.execute(msgs)
            await asyncio.sleep(0.05)
        self.execute([a for a in leave if not isinstance(a, Broadcast)])
        self._flying = False
        v = self.vehicle
        if self.phase == "core" or v.telemetry.armed:
            rtl = self.core.phase is Phase.RETURNING or self.config.on_exit == "rtl"
            mode = Mode.RTL if rtl else Mode.LAND
            name = v.mode_name(mode)
            deadline = self._now() + self.config.exit_timeout_s
            while self._now() < deadline:
                try:
                    await enter_mode(v, mode, sleep=self._sleep, clock=self._now)
                    self.log.event("exit_mode", mode=name)
                    break
                except (SequenceError, _Stopped):
                    await asyncio.sleep(0.5)
            else:
                self.log.event("exit_mode_failed", mode=name)
                self.exit_code = 1
        self.phase = "stopped"

    async def run(self) -> int:
        """The whole life of the drone; returns the process exit status."""
        loop = asyncio.get_running_loop()
        self._loop = loop
        self.stop_event = asyncio.Event()
        startup_stop = asyncio.Event()

        def on_signal(signame: str) -> None:
            self.stop_reason = self.stop_reason or signame
            assert self.stop_event is not None
            self.stop_event.set()
            startup_stop.set()

        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(sig, on_signal, sig.name)
        loop.add_signal_handler(signal.SIGUSR1, self.write_status)
        await self.transport.start()
        self._t_started = self._now()
        self.vehicle.connect()
        self.log.event(
            "start",
            group=f"{self.config.group.group}:{self.config.group.port}",
            interface=self.config.group.interface,
            mavlink=self.config.mavlink.url,
            nonce=self.auth.nonce.hex(),
        )
        periodic = asyncio.create_task(self._periodic())
        try:
            try:
                await self._startup()
            except _Stopped:
                pass
            except TakeoffRefused as exc:
                self.log.event("takeoff_refused", error=str(exc))
                self.stop_reason = f"takeoff_refused: {exc}"
                self.exit_code = 1
                self.refusal = str(exc)
                self.stop_event.set()
            except (MavlinkError, SequenceError) as exc:
                self.log.event("startup_failed", error=str(exc))
                self.stop_reason = f"startup_failed: {exc}"
                self.exit_code = 1
                self.stop_event.set()
            await self.stop_event.wait()
            await periodic
            self.log.event("stopping", reason=self.stop_reason)
            self.stop_event = asyncio.Event()  # let _set_mode waits run during shutdown
            await self._shutdown()
        finally:
            periodic.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await periodic
            self.write_status()
            self.log.event("exit", code=self.exit_code, status=self.status())
            self.transport.close()
            self.vehicle.close()
            self.log.close()
        return self.exit_code


class TakeoffRefused(EncircleError):
    """The drone must not take off (another fleet on the group, or its clock is off)."""


class _Stopped(Exception):
    """Raised inside startup waits when a stop signal arrived."""


def run_agent(config: AgentConfig) -> int:
    """Run one drone until a signal or a failsafe ends it; returns the exit status."""
    if config.status_path:
        Path(config.status_path).parent.mkdir(parents=True, exist_ok=True)
    proc = DroneProcess(config)
    code = asyncio.run(proc.run())
    if proc.refusal is not None:  # one line naming the group (the log has the details)
        sys.stderr.write(f"encircle: error: {proc.refusal}\n")
    return code

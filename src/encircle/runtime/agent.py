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
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from encircle._io import atomic_write_text, jsonable
from encircle.control import (
    ControllerConfig,
    PositionLoopState,
    position_step,
    repulsion_from_neighbours,
)
from encircle.errors import EncircleError
from encircle.geo import Reference, geodetic_to_ned
from encircle.mission import Mission, load_mission
from encircle.runtime import proto
from encircle.runtime.logs import JsonLinesLog
from encircle.runtime.security import Authenticator, Opened
from encircle.runtime.transport import MulticastConfig, MulticastTransport
from encircle.shapes import Pose
from encircle.vehicle.mavlink import Autopilot, MavlinkConfig, MavlinkError, MavlinkVehicle

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class AgentConfig:
    """Settings of one drone process (SI units).

    control_hz: controller and setpoint rate (>= 10 Hz for the autopilots);
    state_hz: state broadcast rate (>= 5 Hz); takeoff_m: take-off height above home;
    min_height_m: targets are never below home + this; on_exit: ``"land"`` or ``"rtl"``;
    neighbour_timeout_s: a neighbour's state older than this is forgotten;
    isolation_hold_s / link_hold_s: hold times of the two failsafes (see module doc);
    startup_timeout_s: heartbeat + fix + take-off must succeed within this;
    status_path: JSON status file rewritten every ``status_period_s`` and at exit
    (``None``: none); protocol: the allocation protocol's name (default protocol);
    seed: seed of the protocol agent's random generator (None: from the OS).
    """

    mission_path: str
    mavlink: MavlinkConfig
    group: MulticastConfig
    key: bytes
    protocol: str | None = None
    control_hz: float = 10.0
    state_hz: float = 10.0
    takeoff_m: float = 5.0
    min_height_m: float = 2.0
    on_exit: str = "land"
    neighbour_timeout_s: float = 3.0
    isolation_hold_s: float = 10.0
    link_hold_s: float = 5.0
    exit_timeout_s: float = 30.0
    startup_timeout_s: float = 90.0
    status_path: str | None = None
    status_period_s: float = 1.0
    pose_rebroadcast_s: float = 2.0
    log_path: str | None = None
    seed: int | None = None
    controller: ControllerConfig = field(default_factory=ControllerConfig)

    def __post_init__(self) -> None:
        if self.on_exit not in ("land", "rtl"):
            raise EncircleError(f"on_exit must be 'land' or 'rtl', got {self.on_exit!r}")
        if not self.control_hz >= 2.0 or not self.state_hz >= 1.0:
            raise EncircleError("control_hz must be >= 2 and state_hz >= 1")


@dataclass
class Neighbour:
    """What this drone knows of one peer (keyed by the peer's per-boot nonce)."""

    position_ned: tuple[float, float, float]  # m, NED relative to C
    velocity_ned: tuple[float, float, float]  # m/s
    slot: int | None
    fleet_size: int | None
    heard_s: float
    departed: bool = False


class DroneAgent:
    """The host of one drone: wires transport, protocol agent, controller and vehicle."""

    def __init__(self, config: AgentConfig, mission: Mission | None = None) -> None:
        self.config = config
        self.mission = mission if mission is not None else load_mission(config.mission_path)
        self.log = JsonLinesLog(config.log_path)
        self.auth = Authenticator(config.key)
        self.transport = MulticastTransport(config.group, self.auth, self._on_datagram)
        self.vehicle = MavlinkVehicle(config.mavlink)
        seed = config.seed if config.seed is not None else int.from_bytes(os.urandom(8), "big")
        self.rng = random.Random(seed)
        self.protocol: Any = None
        self.neighbours: dict[bytes, Neighbour] = {}
        self.heard_any = False
        self.phase = "starting"
        self.stop_reason: str | None = None
        self.stop_event: asyncio.Event | None = None
        self.position_ned: FloatArray | None = None
        self.velocity_ned = np.zeros(3)
        self.target_ned: FloatArray | None = None
        self.pos_state: PositionLoopState | None = None
        self.state_broadcasts = 0
        self.first_state_s: float | None = None
        self.last_state_s: float | None = None
        self.protocol_messages_in = 0
        self.protocol_messages_out = 0
        self.decode_errors = 0
        self.home_alt_m: float | None = None
        self._targets: dict[tuple[int, int, bool], FloatArray] = {}
        self._last_pos_time = -math.inf
        self._t0 = time.monotonic()
        self._cpu0 = time.process_time()
        self.exit_code = 0
        self._fresh = True  # a new GPS fix since the last control step
        self.isolated_since: float | None = None
        self.pose_epoch = 0
        self.pose_message: Any = None
        self.link_lost_since: float | None = None

    # -- internals -------------------------------------------------------------------
    def _now(self) -> float:
        return asyncio.get_running_loop().time()

    def _broadcast(self, messages: list[Any]) -> None:
        for msg in messages:
            try:
                self.transport.send(proto.encode(msg))
                self.protocol_messages_out += 1
            except (EncircleError, ValueError) as exc:
                self.log.event("send_error", error=str(exc))

    def _on_datagram(self, opened: Opened, now: float) -> None:
        try:
            msg = proto.decode(opened.payload)
        except EncircleError:
            self.decode_errors += 1
            if self.protocol is not None:
                self.protocol.receive(opened.payload, now)  # counted by the agent
            return
        self.heard_any = True
        nb = self.neighbours.get(opened.nonce)
        if isinstance(msg, proto.StateMessage):
            pos, vel = msg.position_ned, msg.velocity_ned
            if not all(math.isfinite(x) for x in (*pos, *vel)):
                self.decode_errors += 1
                return
            if nb is None:
                self.neighbours[opened.nonce] = Neighbour(pos, vel, msg.slot, msg.fleet_size, now)
            else:
                nb.position_ned, nb.velocity_ned = pos, vel
                nb.slot, nb.fleet_size, nb.heard_s = msg.slot, msg.fleet_size, now
                nb.departed = False
            return
        if nb is not None:
            nb.heard_s = now
            if proto.is_leave(msg):
                nb.departed = True
        elif proto.is_leave(msg):
            nan = math.nan
            self.neighbours[opened.nonce] = Neighbour(
                (nan, nan, nan), (0.0, 0.0, 0.0), None, None, now, departed=True
            )
        if isinstance(msg, proto.PoseMessage):
            self.apply_pose(msg)
            return
        if self.protocol is None:
            return
        self.protocol_messages_in += 1
        self._broadcast(self.protocol.receive(msg, now))

    def apply_pose(self, msg: Any) -> bool:
        """Adopt a new mission pose/reference if its epoch is higher; returns True if so.

        The latest pose is re-broadcast every ``pose_rebroadcast_s`` so that drones that
        missed it (or joined later) learn it: the highest epoch wins fleet-wide.
        """
        if msg.epoch <= self.pose_epoch:
            return False
        try:
            pose = Pose(msg.scale, msg.rotation_rad, tuple(msg.tilt_axis), msg.tilt_angle_rad)
            ref = Reference(float(msg.lat_deg), float(msg.lon_deg), float(msg.alt_m))
            if not (abs(ref.lat_deg) <= 90 and abs(ref.lon_deg) <= 180):
                raise ValueError("reference out of range")
            if not math.isfinite(ref.alt_m):
                raise ValueError("reference altitude not finite")
        except (EncircleError, ValueError, TypeError):
            self.decode_errors += 1
            return False
        self.mission = Mission(ref, self.mission.shape.with_pose(pose), self.mission.source)
        self.pose_epoch = int(msg.epoch)
        self.pose_message = msg
        self._targets.clear()
        self.pos_state = None  # the reference may have moved: restart the smoothers
        self._last_pos_time = -math.inf  # recompute our position in the new frame
        self.log.event(
            "pose",
            epoch=self.pose_epoch,
            scale=pose.scale,
            rotation_rad=pose.rotation_rad,
            reference=[ref.lat_deg, ref.lon_deg, ref.alt_m],
        )
        return True

    def _read_position(self) -> bool:
        t = self.vehicle.telemetry
        if not math.isfinite(t.lat_deg) or t.last_position_s <= self._last_pos_time:
            return False
        self._last_pos_time = t.last_position_s
        ned = geodetic_to_ned(t.lat_deg, t.lon_deg, t.alt_m, self.mission.reference)
        self.position_ned = np.asarray(ned, dtype=np.float64).reshape(3)
        v = t.velocity_ned
        self.velocity_ned = np.where(np.isfinite(v), v, 0.0)
        if math.isfinite(t.relative_alt_m) and self.home_alt_m is None:
            self.home_alt_m = t.alt_m - t.relative_alt_m  # fixed once known (targets cached)
        return True

    def _target_for(self, slot: int | None, fleet_size: int | None) -> FloatArray | None:
        """Target (3,) m NED of a slot (cached: the shape is fixed during a flight)."""
        if slot is None or not fleet_size or not 0 <= slot < fleet_size:
            return None
        key = (slot, fleet_size, self.home_alt_m is not None)
        cached = self._targets.get(key)
        if cached is not None:
            return cached
        beta = np.array([2.0 * math.pi * slot / fleet_size])
        target: FloatArray = np.asarray(self.mission.shape.points_ned(beta), dtype=np.float64)[
            0
        ].copy()
        if self.home_alt_m is not None:
            # never below home + min_height: z is down, C is at the reference altitude
            ref_alt = self.mission.reference.alt_m
            lowest_z = -(self.home_alt_m + self.config.min_height_m - ref_alt)
            target[2] = min(target[2], lowest_z)
        if len(self._targets) > 4096:
            self._targets.clear()
        self._targets[key] = target
        return target

    def _state_message(self) -> Any:
        assert self.position_ned is not None
        slot = self.protocol.slot if self.protocol is not None else None
        size = self.protocol.fleet_size if self.protocol is not None else None
        p, v = self.position_ned, self.velocity_ned
        return proto.StateMessage(
            position_ned=(float(p[0]), float(p[1]), float(p[2])),
            velocity_ned=(float(v[0]), float(v[1]), float(v[2])),
            slot=slot,
            fleet_size=size,
        )

    def status(self) -> dict[str, Any]:
        """Everything worth knowing about this drone now (JSON-ready)."""
        wall = time.monotonic() - self._t0
        rate = None
        if self.first_state_s is not None and self.last_state_s is not None:
            span = self.last_state_s - self.first_state_s
            if span > 0:
                rate = (self.state_broadcasts - 1) / span
        t = self.vehicle.telemetry
        p = self.protocol
        counters = self.transport.counters()
        return {
            "pid": os.getpid(),
            "phase": self.phase,
            "stop_reason": self.stop_reason,
            "nonce": self.auth.nonce.hex(),
            "slot": p.slot if p is not None else None,
            "fleet_size": p.fleet_size if p is not None else None,
            "settled": bool(p.settled) if p is not None else False,
            "position_ned": None if self.position_ned is None else self.position_ned.tolist(),
            "target_ned": None if self.target_ned is None else self.target_ned.tolist(),
            "neighbours": sum(1 for n in self.neighbours.values() if not n.departed),
            "autopilot": t.autopilot.value if t.autopilot is not None else None,
            "mode": t.mode,
            "armed": t.armed,
            "datagrams": {
                "sent": counters["sent"],
                # datagrams of others (our own multicast echoes are not counted)
                "received": counters["received"] - counters["echoes"],
                "rejected": counters["rejected"]
                + self.decode_errors
                + (int(p.rejected) if p is not None else 0),
                "rejected_by_reason": counters["rejected_by_reason"],
                "echoes": counters["echoes"],
                "decode_errors": self.decode_errors,
                "protocol_rejected": int(p.rejected) if p is not None else 0,
            },
            "protocol_messages": {
                "in": self.protocol_messages_in,
                "out": self.protocol_messages_out,
            },
            "state_broadcasts": self.state_broadcasts,
            "state_rate_hz": rate,
            "setpoints_sent": self.vehicle.setpoints_sent,
            "wall_s": wall,
            "cpu_s": time.process_time() - self._cpu0,
        }

    def write_status(self) -> None:
        """Rewrite the status file atomically (if configured)."""
        if self.config.status_path is None:
            return
        try:
            atomic_write_text(self.config.status_path, json.dumps(jsonable(self.status())))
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

    async def _command(self, command: int, *params: float, what: str) -> None:
        for _ in range(3):
            self.vehicle.command_nowait(command, *params)
            try:
                await self._until(lambda: command in self.vehicle.acks, 1.0, what)
            except MavlinkError:
                continue
            result = self.vehicle.acks[command]
            if result != 0:
                raise MavlinkError(f"autopilot refused {what} (MAV_RESULT {result})")
            return
        raise MavlinkError(f"no COMMAND_ACK for {what}")

    async def _set_mode(self, name: str) -> None:
        from pymavlink.dialects.v20 import ardupilotmega as m2

        params = self.vehicle.mode_params(name)
        await self._command(m2.MAV_CMD_DO_SET_MODE, *params, what=f"mode {name}")
        await self._until(lambda: self.vehicle.telemetry.mode == name, 5.0, f"mode {name}")

    async def _startup(self) -> None:
        from pymavlink.dialects.v20 import ardupilotmega as m2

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
        await self._until(self._read_position, 5.0, "a position")
        self.log.event("fix", position_ned=self.position_ned)
        # join the fleet now: allocation runs while we take off
        name = self.config.protocol
        self.protocol = proto.create_agent(name, rng=self.rng, now=self._now())
        self.phase = "takeoff"
        px4 = v.telemetry.autopilot is Autopilot.PX4
        # ArduPilot arms and takes off in GUIDED; PX4 arms in Hold (AUTO.LOITER), which
        # needs no manual control input, then NAV_TAKEOFF switches it to AUTO.TAKEOFF
        await self._set_mode("AUTO.LOITER" if px4 else "GUIDED")
        await self._arm(deadline=self._now() + 30.0)
        t = v.telemetry
        if px4:
            home_alt = t.alt_m - (t.relative_alt_m if math.isfinite(t.relative_alt_m) else 0.0)
            params: tuple[float, ...] = (
                -1,
                0,
                0,
                math.nan,
                math.nan,
                math.nan,
                home_alt + self.config.takeoff_m,
            )
        else:
            params = (0, 0, 0, 0, 0, 0, self.config.takeoff_m)
        await self._command(m2.MAV_CMD_NAV_TAKEOFF, *params, what="takeoff")
        await self._until(
            lambda: v.telemetry.relative_alt_m >= self.config.takeoff_m - 0.6, 60.0, "takeoff"
        )
        if px4:
            self.phase = "offboard_priming"  # the control loop streams hold setpoints
            await asyncio.sleep(1.5)  # PX4 wants > 1 s of "proof of life" at > 2 Hz
            await self._set_mode("OFFBOARD")
        self.phase = "flying"
        self.log.event("airborne", height_m=v.telemetry.relative_alt_m)

    async def _arm(self, deadline: float) -> None:
        """Arm, retrying while pre-arm checks refuse (EKF still converging, ...)."""
        from pymavlink.dialects.v20 import ardupilotmega as m2

        v = self.vehicle
        while True:
            try:
                await self._command(m2.MAV_CMD_COMPONENT_ARM_DISARM, 1, what="arming")
                await self._until(lambda: v.telemetry.armed, 5.0, "armed")
                return
            except MavlinkError as exc:
                if self._now() > deadline:
                    raise MavlinkError(f"{exc}; autopilot says: {v.statustexts[-3:]}") from None
                self.log.event("arm_retry", error=str(exc))
                await asyncio.sleep(2.0)

    # -- periodic work ---------------------------------------------------------------
    def _control_step(self, now: float, dt: float) -> None:
        if self.position_ned is None:
            return
        v = self.vehicle
        ccfg = self.config.controller
        if self.phase == "offboard_priming":
            v.hold()
            return
        if self.phase not in ("flying", "holding"):
            return
        live = self._live_neighbours(now)
        target = self._target_for(
            self.protocol.slot if self.protocol is not None else None,
            self.protocol.fleet_size if self.protocol is not None else None,
        )
        self.target_ned = target
        if self.phase == "holding" or target is None:
            v.hold()
            self.pos_state = None
            return
        if self.pos_state is None:
            self.pos_state = PositionLoopState.start(self.position_ned.reshape(1, 3))
        rep = np.zeros(3)
        if live:
            nb_pos = np.array([n.position_ned for n in live])
            nb_tgt = np.array(
                [
                    t
                    if (t := self._target_for(n.slot, n.fleet_size)) is not None
                    else n.position_ned
                    for n in live
                ]
            )
            rep = repulsion_from_neighbours(
                self.position_ned,
                nb_pos,
                ccfg.avoidance,
                target_ned=target,
                neighbour_targets_ned=nb_tgt,
            )
        cmd, self.pos_state = position_step(
            self.pos_state,
            self.position_ned.reshape(1, 3),
            target.reshape(1, 3),
            dt,
            ccfg,
            repulsion_ned=rep.reshape(1, 3),
            fresh=np.array([self._fresh]),
        )
        self._fresh = False
        v.send_velocity(cmd.velocity_ned[0], float(cmd.yaw_rad[0]))

    def _live_neighbours(self, now: float) -> list[Neighbour]:
        horizon = now - self.config.neighbour_timeout_s
        return [
            n
            for n in self.neighbours.values()
            if not n.departed and n.heard_s >= horizon and math.isfinite(n.position_ned[0])
        ]

    def _check_failsafes(self, now: float) -> str | None:
        """Returns a stop reason when a failsafe decides to end the flight."""
        if self.phase not in ("flying", "holding"):
            return None
        if not self.vehicle.link_alive():
            if self.link_lost_since is None:
                self.link_lost_since = now
                self.log.event("autopilot_link_lost")
            if now - self.link_lost_since > self.config.link_hold_s:
                return "autopilot_link_lost"
        elif self.link_lost_since is not None:
            self.log.event("autopilot_link_restored", after_s=now - self.link_lost_since)
            self.link_lost_since = None
        expected = [n for n in self.neighbours.values() if not n.departed]
        live = self._live_neighbours(now)
        if self.heard_any and expected and not live:
            if self.isolated_since is None:
                self.isolated_since = now
                self.phase = "holding"
                self.log.event("isolated_hold", neighbours_lost=len(expected))
            if now - self.isolated_since > self.config.isolation_hold_s:
                return "all_neighbours_lost"
        elif self.isolated_since is not None:
            self.log.event("neighbours_back", after_s=now - self.isolated_since)
            self.isolated_since = None
            self.phase = "flying"
        return None

    async def _periodic(self) -> None:
        cfg = self.config
        loop_dt = 1.0 / cfg.control_hz
        state_dt = 1.0 / cfg.state_hz
        next_control = self._now()
        next_state = next_control
        next_status = next_control
        next_pose = next_control
        last_control = next_control
        assert self.stop_event is not None
        while not self.stop_event.is_set():
            now = self._now()
            if self._read_position():
                self._fresh = True
            if self.protocol is not None:
                deadline = self.protocol.next_deadline
                if deadline is not None and deadline <= now:
                    self._broadcast(self.protocol.tick(now))
            if now >= next_state and self.position_ned is not None:
                self.transport.send(proto.encode(self._state_message()))
                self.state_broadcasts += 1
                self.first_state_s = self.first_state_s if self.first_state_s is not None else now
                self.last_state_s = now
                next_state = max(next_state + state_dt, now - state_dt)
            if now >= next_control:
                self._control_step(now, now - last_control)
                last_control = now
                next_control = max(next_control + loop_dt, now - loop_dt)
                reason = self._check_failsafes(now)
                if reason is not None:
                    self.stop_reason = reason
                    self.stop_event.set()
                    break
            if now >= next_status:
                self.write_status()
                next_status = now + cfg.status_period_s
                if self.pose_message is not None and now >= next_pose:
                    self._broadcast([self.pose_message])
                    next_pose = now + cfg.pose_rebroadcast_s
            wake = min(next_control, next_state)
            now = self._now()
            if self.protocol is not None:
                deadline = self.protocol.next_deadline
                if deadline is not None and deadline > now:  # a past one waits for a tick
                    wake = min(wake, deadline)
            await asyncio.sleep(min(max(wake - now, 0.002), 0.1))

    async def _shutdown(self) -> None:
        now = self._now()
        if self.protocol is not None:
            msgs = self.protocol.leave(now)
            for _ in range(3):  # LEAVE over a lossy link: repeat (the protocol dedups)
                self._broadcast(msgs)
                await asyncio.sleep(0.05)
            self.log.event("leave", messages=len(msgs))
        v = self.vehicle
        if self.phase in ("takeoff", "offboard_priming", "flying", "holding") or v.telemetry.armed:
            name = v.mode_name(self.config.on_exit)
            deadline = self._now() + self.config.exit_timeout_s
            while self._now() < deadline:
                try:
                    await self._set_mode(name)
                    self.log.event("exit_mode", mode=name)
                    break
                except (MavlinkError, _Stopped):
                    await asyncio.sleep(0.5)
            else:
                self.log.event("exit_mode_failed", mode=name)
                self.exit_code = 1
        self.phase = "stopped"

    async def run(self) -> int:
        """The whole life of the drone; returns the process exit status."""
        loop = asyncio.get_running_loop()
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
        self.vehicle.connect()
        loop.add_reader(self.vehicle.fileno(), self.vehicle.poll)
        self.log.event(
            "start",
            group=f"{self.config.group.group}:{self.config.group.port}",
            interface=self.config.group.interface,
            mavlink=self.config.mavlink.url,
            nonce=self.auth.nonce.hex(),
        )
        periodic = asyncio.create_task(self._periodic())
        heartbeat = asyncio.create_task(self._vehicle_heartbeat())
        try:
            try:
                await self._startup()
            except _Stopped:
                pass
            except MavlinkError as exc:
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
            heartbeat.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await heartbeat
            periodic.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await periodic
            self.write_status()
            self.log.event("exit", code=self.exit_code, status=self.status())
            with contextlib.suppress(ValueError, OSError):
                loop.remove_reader(self.vehicle.fileno())
            self.transport.close()
            self.vehicle.close()
            self.log.close()
        return self.exit_code

    async def _vehicle_heartbeat(self) -> None:
        while True:
            self.vehicle.poll()  # also sends our own HEARTBEAT once a second
            await asyncio.sleep(0.5)


class _Stopped(Exception):
    """Raised inside startup waits when a stop signal arrived."""


def run_agent(config: AgentConfig) -> int:
    """Run one drone until a signal or a failsafe ends it; returns the exit status."""
    if config.status_path:
        Path(config.status_path).parent.mkdir(parents=True, exist_ok=True)
    return asyncio.run(DroneAgent(config).run())

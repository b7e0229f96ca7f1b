"""Fleet launcher: N simulated MAVLink copters and N drone agents, one OS process each.

Everything runs on this machine and shares nothing but the network: every copter is an
``encircle vehicle-sim`` process that sends its MAVLink telemetry to a UDP port of its
own, every drone is an ``encircle agent`` process listening there, and the agents talk to
each other only over the authenticated multicast group (interface 127.0.0.1, TTL 0).

How the launcher learns the result (nothing is taken from the agents' word alone):

* it joins the multicast group itself as a passive observer holding the fleet key, and
  records every drone's broadcast state (position, slot, fleet size) over the run: this
  gives the time the formation was first reached and the minimum separation;
* at the end it asks every process for a status file (SIGUSR1): the copters report their
  *true* position (the model's state, without GPS noise), the agents their slot, fleet
  size and datagram counters.  The formation error is the distance between each copter's
  true position and the target point of the slot its agent holds.

Every child runs in its own process group; :meth:`Fleet.stop` sends SIGTERM (agents first,
so they can broadcast LEAVE and command LAND), waits a bounded time, then SIGKILLs what is
left, so no process outlives the launcher even after Ctrl-C.
"""

from __future__ import annotations

import collections
import contextlib
import json
import math
import os
import select
import signal
import socket
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from encircle.errors import EncircleError
from encircle.geo import Reference, geodetic_to_ned, ned_to_geodetic
from encircle.limits import DEFAULT_CONTROL_HZ
from encircle.mission import Mission, load_mission
from encircle.runtime import proto
from encircle.runtime.security import Authenticator, read_key_file, write_key_file
from encircle.runtime.transport import MulticastConfig, open_multicast_socket
from encircle.shapes.targets import slot_targets

FloatArray = NDArray[np.float64]


class FleetError(EncircleError):
    """The fleet could not be started or a process failed to start."""


def _die_with_parent() -> None:  # pragma: no cover - runs in the child before exec
    """Linux: deliver SIGTERM to this child when the launcher dies (even by SIGKILL)."""
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


def catches(pid: int, sig: int) -> bool:
    """True when process ``pid`` has a handler for ``sig`` (Linux: /proc/PID/status).

    A child still starting up would be killed by a signal it does not catch yet (SIGUSR1's
    default action).  Elsewhere than Linux this cannot be known: True.
    """
    try:
        text = Path(f"/proc/{pid}/status").read_text(encoding="ascii")
    except OSError:
        return sys.platform != "linux"
    for line in text.splitlines():
        if line.startswith("SigCgt:"):
            return bool(int(line.split()[1], 16) >> (sig - 1) & 1)
    return False


def free_udp_port(host: str = "127.0.0.1") -> int:
    """A UDP port that was free a moment ago (the OS picks it)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


@dataclass(frozen=True)
class FleetConfig:
    """What to launch.

    mission_path: the mission file; drones: how many; group/port: the multicast group;
    key_path: fleet key file (None: a fresh key in the work directory); workdir: where
    logs and status files go (None: a temporary directory, removed at the end unless
    ``keep_workdir``); autopilot: ``"ardupilot"`` or ``"px4"`` flavour of the copters;
    flight_height_m: height of C (the formation altitude) above the copters' ground;
    spacing_m: distance between neighbouring take-off points (a grid centred on C);
    control_hz / state_hz: the agents' rates; seed: the copters' noise seeds start here.
    """

    mission_path: str
    drones: int
    group: str = "239.255.42.99"
    port: int = 14650
    key_path: str | None = None
    workdir: str | None = None
    keep_workdir: bool = False
    autopilot: str = "ardupilot"
    flight_height_m: float = 10.0
    spacing_m: float = 5.0
    control_hz: float = DEFAULT_CONTROL_HZ
    state_hz: float = 10.0
    seed: int = 0
    python: str = sys.executable
    extra_agent_args: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        if not 1 <= self.drones <= 64:
            raise FleetError(f"--drones must be in 1..64, got {self.drones}")
        if self.autopilot not in ("ardupilot", "px4"):
            raise FleetError(f"autopilot must be ardupilot or px4, got {self.autopilot!r}")


@dataclass
class Drone:
    """One launched drone: its copter process, its agent process and their files."""

    index: int
    home: tuple[float, float, float]
    mavlink_port: int
    sim: subprocess.Popen[bytes]
    agent: subprocess.Popen[bytes] | None
    sim_status: Path
    agent_status: Path
    agent_log: Path
    sim_log: Path
    killed: bool = False
    retired: bool = False  # the copter was stopped on purpose after its agent left


@dataclass
class Observation:
    """The observer's latest view of one broadcasting drone (keyed by its nonce)."""

    position_ned: FloatArray
    slot: int | None
    fleet_size: int | None
    time_s: float


@dataclass
class FleetResult:
    """The metrics of one run (see :meth:`Fleet.result`)."""

    summary: dict[str, Any] = field(default_factory=dict)


def _spawn_grid(n: int, spacing: float) -> FloatArray:
    """Take-off points (n, 3) NED: a square grid centred on C, on the ground (z = 0)."""
    cols = max(1, math.ceil(math.sqrt(n)))
    rows = math.ceil(n / cols)
    k = np.arange(n)
    north = (k // cols - (rows - 1) / 2.0) * spacing
    east = (k % cols - (cols - 1) / 2.0) * spacing
    return np.stack([north, east, np.zeros(n)], axis=1)


class Fleet:
    """Launch, observe and stop a fleet (use as a context manager)."""

    def __init__(self, config: FleetConfig, mission: Mission | None = None) -> None:
        self.config = config
        self.mission = mission if mission is not None else load_mission(config.mission_path)
        if config.workdir is None:
            self._tmp: tempfile.TemporaryDirectory[str] | None = tempfile.TemporaryDirectory(
                prefix="encircle-fleet-"
            )
            self.workdir = Path(self._tmp.name)
        else:
            self._tmp = None
            self.workdir = Path(config.workdir)
            self.workdir.mkdir(parents=True, exist_ok=True)
        if config.key_path is None:
            self.key_path = self.workdir / "fleet.key"
            self.key = write_key_file(self.key_path)
        else:
            self.key_path = Path(config.key_path)
            self.key = read_key_file(self.key_path)
        self.drones: list[Drone] = []
        self.observations: dict[bytes, Observation] = {}
        #: sender nonce -> when its announced departure (a LEAVE) was first heard (s)
        self.departures: dict[bytes, float] = {}
        # the latest genuine datagrams seen (material for replay injection)
        self.captured: collections.deque[bytes] = collections.deque(maxlen=200)
        self.datagrams_seen = 0  # genuine datagrams the observer received
        self.timeline: list[tuple[float, int, float, float]] = []  # t, n_ok, max_err, min_sep
        self.formation_time_s: float | None = None
        self.min_separation_m = math.inf
        self.t0 = time.monotonic()
        self._sock: socket.socket | None = None
        self.auth = Authenticator(self.key)
        ground = self.mission.reference.alt_m - config.flight_height_m
        self.ground_alt_m = ground
        self.spawn_ned = _spawn_grid(config.drones, config.spacing_m)
        self._next_spawn = 0

    # -- lifecycle -------------------------------------------------------------------
    def __enter__(self) -> Fleet:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()
        self.cleanup()

    def start(self, *, launch: bool = True) -> None:
        """Open the observer socket and launch all drones (none with ``launch=False``)."""
        mc = MulticastConfig(
            group=self.config.group, port=self.config.port, interface="127.0.0.1", ttl=0
        )
        self._sock = open_multicast_socket(mc)
        if not launch:
            return
        try:
            for _ in range(self.config.drones):
                self.add_drone()
        except BaseException:
            self.stop()
            raise

    def _child_env(self) -> dict[str, str]:
        env = dict(os.environ)
        env["PYTHONUNBUFFERED"] = "1"
        env.setdefault("MAVLINK20", "1")
        return env

    def _popen(self, args: list[str], log: Path) -> subprocess.Popen[bytes]:
        with open(log, "ab") as fh:
            return subprocess.Popen(
                [self.config.python, "-m", "encircle", *args],
                stdin=subprocess.DEVNULL,
                stdout=fh,
                stderr=subprocess.STDOUT,
                start_new_session=True,  # own process group: killpg reaches everything
                preexec_fn=_die_with_parent if sys.platform == "linux" else None,
                env=self._child_env(),
            )

    def add_drone(
        self,
        *,
        start_agent: bool = True,
        spawn_ne: tuple[float, float] | None = None,
        agent_args: tuple[str, ...] = (),
        sim_args: tuple[str, ...] = (),
    ) -> Drone:
        """Launch one more copter + agent (a late joiner when the fleet is running).

        ``spawn_ne``: the take-off point (north, east) m relative to C (default: the next
        point of the launcher's grid); ``agent_args`` / ``sim_args``: extra ``encircle
        agent`` / ``encircle vehicle-sim`` options of this drone only.
        """
        cfg = self.config
        i = len(self.drones)
        if spawn_ne is not None:
            spawn = np.array([spawn_ne[0], spawn_ne[1], 0.0])
        else:
            k = self._next_spawn
            self._next_spawn += 1
            if k < len(self.spawn_ned):
                spawn = self.spawn_ned[k].copy()
            else:  # late joiners: a row south of the initial grid
                south = float(self.spawn_ned[:, 0].min()) - cfg.spacing_m
                spawn = np.array([south, (k - len(self.spawn_ned)) * cfg.spacing_m, 0.0])
        spawn[2] = cfg.flight_height_m  # the ground is flight_height_m below C
        lat, lon, alt = ned_to_geodetic(spawn, self.mission.reference)
        home = (float(lat), float(lon), float(alt))
        port = free_udp_port()
        d = self.workdir
        sim_status = d / f"sim-{i}.json"
        agent_status = d / f"agent-{i}.json"
        sim_log = d / f"sim-{i}.log"
        agent_log = d / f"agent-{i}.jsonl"
        sim = self._popen(
            [
                "vehicle-sim",
                "--autopilot",
                cfg.autopilot,
                "--home",
                f"{home[0]!r},{home[1]!r},{home[2]!r}",
                "--target",
                f"127.0.0.1:{port}",
                "--seed",
                str(cfg.seed + i),
                "--status-file",
                str(sim_status),
                *sim_args,
            ],
            sim_log,
        )
        drone = Drone(i, home, port, sim, None, sim_status, agent_status, agent_log, sim_log)
        self.drones.append(drone)
        if start_agent:
            self.start_agent(drone, agent_args)
        return drone

    def start_agent(self, drone: Drone, agent_args: tuple[str, ...] = ()) -> None:
        """Start the agent process of ``drone`` (``agent_args``: extra options)."""
        cfg = self.config
        drone.agent = self._popen(
            [
                "agent",
                "--mission",
                cfg.mission_path,
                "--mavlink",
                f"udpin:127.0.0.1:{drone.mavlink_port}",
                "--group",
                f"{cfg.group}:{cfg.port}",
                "--interface",
                "127.0.0.1",
                "--ttl",
                "0",
                "--key-file",
                str(self.key_path),
                "--log",
                str(drone.agent_log),
                "--status-file",
                str(drone.agent_status),
                "--control-hz",
                str(cfg.control_hz),
                "--state-hz",
                str(cfg.state_hz),
                *cfg.extra_agent_args,
                *agent_args,
            ],
            drone.agent_log.with_suffix(".out"),
        )

    def kill_agent(
        self, index: int, sig: int = signal.SIGKILL, *, with_vehicle: bool = False
    ) -> None:
        """Send ``sig`` (default SIGKILL: a silent failure) to one agent's process group.

        SIGTERM is an announced departure (the agent broadcasts LEAVE and lands).  With
        ``with_vehicle`` the copter's process group gets SIGKILL too: the drone is gone
        at once, as after a crash (nothing of it stays in the air or on the network).
        """
        drone = self.drones[index]
        if drone.agent is not None:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(drone.agent.pid, sig)
            drone.killed = sig == signal.SIGKILL
            if drone.killed:
                drone.agent.wait(timeout=5)
        if with_vehicle:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(drone.sim.pid, signal.SIGKILL)
            drone.sim.wait(timeout=5)
            drone.killed = True

    def retire(self, index: int) -> None:
        """Stop the copter of a drone whose agent has left (it has landed): SIGTERM."""
        drone = self.drones[index]
        drone.retired = True
        _terminate([drone.sim], 3.0)

    def inject(self, datagrams: list[bytes]) -> int:
        """Send raw datagrams into the group (fault injection); returns how many were sent."""
        assert self._sock is not None
        sent = 0
        for data in datagrams:
            try:
                self._sock.sendto(data, (self.config.group, self.config.port))
                sent += 1
            except OSError:
                pass
        return sent

    def broadcast_pose(self, message: proto.PoseMessage) -> None:
        """Send a new mission pose (a signed PoseMessage) into the group, as an operator."""
        self.inject([self.auth.seal(proto.encode(message))])

    def alive(self) -> list[Drone]:
        """Drones whose agent is still running."""
        return [d for d in self.drones if d.agent is not None and d.agent.poll() is None]

    # -- observing -------------------------------------------------------------------
    def observe(self, duration_s: float, until_formed: bool = False) -> None:
        """Listen to the group for ``duration_s`` (bounded), sampling the metrics at 2 Hz.

        With ``until_formed`` it returns as soon as every running drone is within 1 m of
        its target with a consistent allocation (per the broadcasts).
        """
        assert self._sock is not None
        end = time.monotonic() + duration_s
        next_sample = time.monotonic()
        while True:
            now = time.monotonic()
            if now >= end:
                return
            r, _, _ = select.select([self._sock], [], [], min(0.1, end - now))
            if r:
                self._drain(now)
            if now >= next_sample:
                next_sample = now + 0.5
                formed = self._sample(now)
                if formed and until_formed:
                    return
                for dr in self.drones:
                    if dr.sim.poll() is not None and not (dr.killed or dr.retired):
                        raise FleetError(
                            f"vehicle-sim {dr.index} exited with {dr.sim.returncode}; "
                            f"see {dr.sim_log}"
                        )

    def _drain(self, now: float) -> None:
        assert self._sock is not None
        for _ in range(1000):
            try:
                data = self._sock.recv(2048)
            except (BlockingIOError, InterruptedError):
                return
            self.captured.append(data)
            opened = self.auth.open(data)
            if opened is None:
                continue
            self.datagrams_seen += 1
            try:
                msg = proto.decode(opened.payload)
            except EncircleError:
                continue
            if isinstance(msg, proto.StateMessage):
                self.observations[opened.nonce] = Observation(
                    np.asarray(msg.position_ned, dtype=np.float64), msg.slot, msg.fleet_size, now
                )
            elif proto.is_leave(msg):
                self.departures.setdefault(opened.nonce, now)

    def target_ned(self, slot: int, fleet_size: int) -> FloatArray:
        """Target point (3,) m NED of ``slot`` in a fleet of ``fleet_size`` (no floor)."""
        out: FloatArray = slot_targets(self.mission.shape, [slot], [fleet_size])[0]
        return out

    def sample_vehicles(self, timeout_s: float = 0.3) -> dict[int, dict[str, Any]]:
        """The true state of every running copter now (SIGUSR1, then its status file).

        Returns drone index -> the copter's status (``true_lat_deg``, ``true_lon_deg``,
        ``true_alt_m``, ``in_air``, ...); a copter that does not answer within
        ``timeout_s`` is missing from this sample.
        """
        asked = time.time()
        running = [
            d for d in self.drones if d.sim.poll() is None and catches(d.sim.pid, signal.SIGUSR1)
        ]
        for d in running:
            with contextlib.suppress(ProcessLookupError):
                os.kill(d.sim.pid, signal.SIGUSR1)
        out: dict[int, dict[str, Any]] = {}
        deadline = time.monotonic() + timeout_s
        pending = list(running)
        while pending:
            time.sleep(0.01)
            still = []
            for d in pending:
                data = None
                with contextlib.suppress(OSError, ValueError):
                    if d.sim_status.stat().st_mtime >= asked - 0.01:
                        data = json.loads(d.sim_status.read_text(encoding="utf-8"))
                if isinstance(data, dict):
                    out[d.index] = data
                else:
                    still.append(d)
            pending = still
            if time.monotonic() > deadline:
                break
        return out

    def _sample(self, now: float) -> bool:
        fresh = [o for o in self.observations.values() if now - o.time_s < 1.5]
        if len(fresh) >= 2:
            p = np.array([o.position_ned for o in fresh])
            diff = p[:, None, :] - p[None, :, :]
            dist = np.linalg.norm(diff, axis=2)
            dist[np.diag_indices(len(p))] = np.inf
            self.min_separation_m = min(self.min_separation_m, float(dist.min()))
        n_running = len(self.alive())
        if len(fresh) != n_running or n_running == 0:
            return False
        slots = [o.slot for o in fresh if o.slot is not None]
        sizes = {o.fleet_size for o in fresh}
        if sizes != {n_running} or sorted(slots) != list(range(n_running)):
            return False
        err = [
            float(np.linalg.norm(o.position_ned - self.target_ned(slot, n_running)))
            for o, slot in zip(fresh, slots, strict=True)
        ]
        ok = sum(e <= 1.0 for e in err)
        self.timeline.append((now - self.t0, ok, max(err), self.min_separation_m))
        if ok == n_running:
            if self.formation_time_s is None:
                self.formation_time_s = now - self.t0
            return True
        return False

    # -- results ---------------------------------------------------------------------
    def collect_status(
        self, timeout_s: float = 5.0
    ) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
        """Ask every live process for a fresh status file (SIGUSR1); read them all.

        Returns (agent statuses, copter statuses) of the drones whose agent is running,
        in launch order.
        """
        asked = time.time()
        live = self.alive()
        for d in live:
            for proc in (d.sim, d.agent):
                if proc is not None and proc.poll() is None:
                    with contextlib.suppress(ProcessLookupError):
                        os.kill(proc.pid, signal.SIGUSR1)
        deadline = time.monotonic() + timeout_s
        agents: list[dict[str, Any]] = []
        sims: list[dict[str, Any]] = []
        for d in live:
            a = self._read_fresh(d.agent_status, asked, deadline)
            s = self._read_fresh(d.sim_status, asked, deadline)
            if a is not None and s is not None:
                agents.append(a)
                sims.append(s)
        return agents, sims

    @staticmethod
    def _read_fresh(path: Path, since: float, deadline: float) -> dict[str, Any] | None:
        while True:
            with contextlib.suppress(OSError, ValueError):
                if path.stat().st_mtime >= since - 0.01:
                    data: dict[str, Any] = json.loads(path.read_text(encoding="utf-8"))
                    return data
            if time.monotonic() > deadline:
                return None
            time.sleep(0.05)

    def foreign_fleets(self) -> list[dict[str, Any]]:
        """Other fleets the launcher's observer heard on the group (key id, datagrams)."""
        return [
            {"key_id": f.key_id.hex(), "datagrams": f.datagrams} for f in self.auth.foreign_fleets()
        ]

    def result(self) -> dict[str, Any]:
        """The run's metrics, in the shape ``encircle fleet --json`` prints."""
        agents, sims = self.collect_status()
        ref: Reference = self.mission.reference
        n = len(agents)
        errors: list[float] = []
        allocation_ok = n > 0
        slots = [int(a["slot"]) for a in agents if a.get("slot") is not None]
        sizes = [a.get("fleet_size") for a in agents]
        if any(s != n for s in sizes) or sorted(slots) != list(range(n)):
            allocation_ok = False
        true_pos = []
        for a, s in zip(agents, sims, strict=True):
            p = np.asarray(
                geodetic_to_ned(s["true_lat_deg"], s["true_lon_deg"], s["true_alt_m"], ref),
                dtype=np.float64,
            ).reshape(3)
            true_pos.append(p)
            slot, size = a.get("slot"), a.get("fleet_size")
            if slot is None or not size or not 0 <= slot < size:
                errors.append(math.inf)
                continue
            tgt = np.asarray(a["target_ned"] or self.target_ned(slot, size), dtype=np.float64)
            errors.append(float(np.linalg.norm(p - tgt)))
        finite = [e for e in errors if math.isfinite(e)]
        min_sep_end = math.inf
        if len(true_pos) >= 2:
            tp = np.array(true_pos)
            dd = np.linalg.norm(tp[:, None] - tp[None, :], axis=2)
            dd[np.diag_indices(len(tp))] = np.inf
            min_sep_end = float(dd.min())
        all_status = [self._last_status(d) for d in self.drones]
        sent = sum(s.get("datagrams", {}).get("sent", 0) for s in all_status if s)
        received = sum(s.get("datagrams", {}).get("received", 0) for s in all_status if s)
        rejected = sum(s.get("datagrams", {}).get("rejected", 0) for s in all_status if s)
        rates = [float(a["state_rate_hz"]) for a in agents if a.get("state_rate_hz")]
        cpu = [float(a["cpu_s"]) / float(a["wall_s"]) for a in agents if a.get("wall_s")]
        return {
            "drones": n,
            "reached": sum(1 for e in errors if e <= 1.0),
            "formation_error_m": {
                "rms": math.sqrt(sum(e * e for e in errors) / n)
                if n and len(finite) == n
                else None,
                "max": max(errors) if n and len(finite) == n else None,
            },
            "min_separation_m": min(self.min_separation_m, min_sep_end),
            "datagrams": {"sent": sent, "received": received, "rejected": rejected},
            "foreign_fleets": self.foreign_fleets(),
            "allocation_ok": allocation_ok,
            "formation_time_s": self.formation_time_s,
            "state_rate_hz_min": min(rates) if rates else None,
            "agent_cpu_fraction_max": max(cpu) if cpu else None,
            "launched": len(self.drones),
            "killed": sum(1 for d in self.drones if d.killed),
        }

    @staticmethod
    def _last_status(d: Drone) -> dict[str, Any] | None:
        try:
            data: dict[str, Any] = json.loads(d.agent_status.read_text(encoding="utf-8"))
        except (OSError, ValueError):
            return None
        return data

    # -- stopping --------------------------------------------------------------------
    def stop(self, grace_s: float = 8.0) -> None:
        """Stop every child: agents (SIGTERM: LEAVE + land), then copters; then SIGKILL."""
        agents = [d.agent for d in self.drones if d.agent is not None]
        _terminate(agents, grace_s)
        _terminate([d.sim for d in self.drones], 3.0)
        if self._sock is not None:
            self._sock.close()
            self._sock = None

    def cleanup(self) -> None:
        """Remove the temporary work directory (unless asked to keep it)."""
        if self._tmp is not None and not self.config.keep_workdir:
            self._tmp.cleanup()
            self._tmp = None


def _terminate(procs: list[subprocess.Popen[bytes]], grace_s: float) -> None:
    """SIGTERM each process group, wait up to ``grace_s`` in total, SIGKILL the rest."""
    for p in procs:
        if p.poll() is None:
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.killpg(p.pid, signal.SIGTERM)
    deadline = time.monotonic() + grace_s
    for p in procs:
        remaining = max(0.0, deadline - time.monotonic())
        with contextlib.suppress(subprocess.TimeoutExpired):
            p.wait(timeout=remaining)
    for p in procs:
        # the group may hold grandchildren even when the leader is gone
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(p.pid, signal.SIGKILL)
        with contextlib.suppress(subprocess.TimeoutExpired):
            p.wait(timeout=2.0)


def run_fleet(config: FleetConfig, duration_s: float) -> dict[str, Any]:
    """Launch, fly for ``duration_s`` seconds (bounded), measure, stop; return the metrics."""
    with Fleet(config) as fleet:
        fleet.observe(duration_s)
        return fleet.result()

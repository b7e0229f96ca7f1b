"""Runtime commands: ``keygen``, ``agent``, ``vehicle-sim`` and ``fleet``."""

from __future__ import annotations

import json
import math
import os
import shutil
import signal
import stat
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

import click

from encircle._io import NESTED_TOO_DEEPLY, Output, check_outputs, nested_too_deeply
from encircle.cli._common import (
    COMMON_EXIT_CODES,
    CommandFailed,
    Finite,
    autopilot_option,
    bounded_int,
    check_protocol,
    control_hz_option,
    drones_option,
    echo_warning,
    exit_codes_epilog,
    group_address,
    group_option,
    json_option,
    key_file_option,
    mavlink_key_file_option,
    mission_option,
    multicast_options,
    out_dir_option,
    output_file_option,
    parse_floats,
    parse_hostport,
    parse_position,
    parse_protocol_options,
    print_json,
    print_report,
    protocol_option_option,
    seconds_bar,
    seed_option,
    status_file_option,
    stop_after_option,
    write_json,
)
from encircle.exit_status import ExitStatus
from encircle.limits import (
    MAX_FLEET_DURATION_S,
    MAX_FLIGHT_HEIGHT_M,
    MAX_STATE_HZ,
    MAX_TAKEOFF_M,
    MAX_VEHICLE_SIM_S,
    MIN_FLIGHT_HEIGHT_M,
    MIN_STATE_HZ,
    MIN_TAKEOFF_M,
)

if TYPE_CHECKING:
    from encircle.vehicle.model import QuadrotorParams

_SETTLE_S = 5.0  # --until-formed: keep flying this long after the formation is reached

#: ``--help`` text of the agent's exit statuses (the table in docs/runtime.md).
AGENT_EXIT_CODES: tuple[tuple[int, str], ...] = (
    (int(ExitStatus.OK), "clean stop (SIGINT/SIGTERM): LEAVE sent, LAND/RTL accepted"),
    (
        int(ExitStatus.FAILED),
        "start-up failed (no heartbeat, no fix, arming or take-off refused; another fleet "
        "on the group or clock skew), a failsafe ended the flight (docs/runtime.md), or "
        "LAND/RTL not confirmed",
    ),
    (int(ExitStatus.USAGE), "bad option or file (one line on stderr, nothing started)"),
)
VEHICLE_SIM_EXIT_CODES: tuple[tuple[int, str], ...] = (
    (0, "stopped by SIGINT/SIGTERM, or --duration-s elapsed"),
    (2, "bad option or file (one line on stderr, nothing started)"),
)
FLEET_EXIT_CODES: tuple[tuple[int, str], ...] = (
    (0, "the run finished and was measured"),
    (1, "a process of the fleet failed (the work directory is kept; its path is printed)"),
    *COMMON_EXIT_CODES[1:],
)

#: pymavlink connection schemes the agent accepts, and whether port 0 is allowed.
_MAVLINK_SCHEMES = {"udpin:": True, "udpout:": False, "udp:": True, "tcp:": False, "tcpin:": True}


@click.command("keygen", epilog=exit_codes_epilog(COMMON_EXIT_CODES))
@output_file_option(
    "FILE",
    "key file to write (mode 0600, written atomically; its directory must exist)",
    required=True,
)
@click.option("--force", is_flag=True, help="overwrite an existing key file")
@click.option(
    "--passphrase-stdin",
    is_flag=True,
    help="derive the key as SHA-256 of a passphrase read from stdin (MAVProxy's "
    "'signing setup' derivation, for a MAVLink 2 signing key file)",
)
@json_option("print a JSON document")
def keygen_cmd(output: str, force: bool, passphrase_stdin: bool, as_json: bool) -> None:
    """Generate a fleet key (32 random bytes) for the drones' datagram authentication.

    Copy the same file to every drone (over a secure channel); anyone holding it can
    speak for the fleet.  The same file format holds a MAVLink 2 signing key
    (--mavlink-key-file); --passphrase-stdin makes the key MAVProxy derives from its
    passphrase.
    """
    import hashlib

    from encircle.runtime.security import write_key_file

    if output not in ("", "-") and Path(output).exists() and not force:
        raise click.UsageError(f"{output} exists; pass --force to overwrite it")
    check_outputs([Output("-o/--output", output)])
    key = None
    if passphrase_stdin:
        phrase = sys.stdin.readline().rstrip("\r\n")
        if not phrase:
            raise click.UsageError("--passphrase-stdin: no passphrase on stdin")
        key = hashlib.sha256(phrase.encode("utf-8")).digest()
    write_key_file(output, key)
    if as_json:
        print_json({"key_file": output, "bits": 256, "mode": "0600"})
    else:
        click.echo(f"wrote fleet key {output} (256 bits, mode 0600)")


@click.command("agent", epilog=exit_codes_epilog(AGENT_EXIT_CODES))
@mission_option()
@click.option(
    "--mavlink",
    "mavlink_url",
    required=True,
    help="autopilot link: udpin:HOST:PORT, udpout:HOST:PORT, udp:, tcp:HOST:PORT, tcpin:, "
    "or a serial device such as /dev/ttyACM0",
)
@click.option(
    "--baud",
    type=bounded_int(1200, 4_000_000),
    default=57600,
    show_default=True,
    help="serial baud rate",
)
@click.option(
    "--mavlink-sysid",
    default=245,
    show_default=True,
    type=click.IntRange(1, 255),
    help="our MAVLink system id (component 191, onboard computer)",
)
@group_option()
@multicast_options(
    "IPv4 address of the interface for the multicast group", "multicast TTL (0: this host only)"
)
@key_file_option(True, "fleet key file (encircle keygen); there is no unauthenticated mode")
@mavlink_key_file_option()
@click.option(
    "--log",
    "log_path",
    default=None,
    metavar="FILE",
    help="JSON-lines log file (appended; a device or FIFO is fine) [default: stderr]",
)
@status_file_option("JSON status file, rewritten every second and at exit")
@click.option("--protocol", default=None, help="allocation protocol [default: the default one]")
@protocol_option_option()
@click.option(
    "--on-exit",
    type=click.Choice(["land", "rtl"]),
    default="land",
    show_default=True,
    help="what the drone does when stopped",
)
@click.option(
    "--takeoff-m",
    type=Finite(MIN_TAKEOFF_M, MAX_TAKEOFF_M),
    default=5.0,
    show_default=True,
    help="take-off height (m)",
)
@control_hz_option("setpoint rate (Hz; the autopilots need >= 10)")
@click.option(
    "--state-hz",
    type=Finite(MIN_STATE_HZ, MAX_STATE_HZ),
    default=10.0,
    show_default=True,
    help="state broadcast rate (Hz)",
)
@seed_option(None, "seed of the protocol agent [default: from the OS]")
@click.option(
    "--follow-at-s",
    type=Finite(0.0, 86400.0),
    default=None,
    help="start border following this many seconds after take-off (s)",
)
@click.option(
    "--follow-rate-deg-s",
    type=Finite(-90.0, 90.0),
    default=0.0,
    show_default=True,
    help="border-following rate (deg/s of bearing)",
)
@click.option(
    "--reserve-pct",
    type=Finite(0.0, 99.0),
    default=25.0,
    show_default=True,
    help="at or below this battery charge (%, as the autopilot reports it) leave the fleet, "
    "return to launch and land",
)
@click.option(
    "--swap-pct",
    type=Finite(0.0, 100.0),
    default=None,
    help="at or below this charge (%, above --reserve-pct) hand the slot over to a relief "
    "that holds 7 m above it (LEAVE, return to launch, land) [default: no hand-over]",
)
@click.option(
    "--relief",
    is_flag=True,
    default=False,
    help="fly as a relief: do not join; take over the slot of the member at or below "
    "--swap-pct (the lowest charge heard without it) once it hands over, or join as an "
    "ordinary joiner when there is none (gossip-rank only)",
)
@click.option(
    "--obstacle",
    "obstacles",
    multiple=True,
    metavar="N,E,D,R",
    help="a static obstacle: centre NED (m, relative to C) and radius (m); repeatable",
)
def agent_cmd(
    mission: str,
    mavlink_url: str,
    baud: int,
    mavlink_sysid: int,
    group: str,
    interface: str,
    ttl: int,
    key_file: str,
    mavlink_key_file: str | None,
    log_path: str | None,
    status_file: str | None,
    protocol: str | None,
    protocol_options: tuple[str, ...],
    on_exit: str,
    takeoff_m: float,
    control_hz: float,
    state_hz: float,
    seed: int | None,
    follow_at_s: float | None,
    follow_rate_deg_s: float,
    reserve_pct: float,
    swap_pct: float | None,
    relief: bool,
    obstacles: tuple[str, ...],
) -> None:
    """Fly one drone: join the fleet over signed multicast and drive the autopilot.

    Runs until SIGINT/SIGTERM (then broadcasts LEAVE and lands, or RTL with
    --on-exit rtl) or until a failsafe ends the flight.  Exit status 0 only on a clean
    stop (the statuses are listed below).  Every option, file and the autopilot link are
    checked before anything is started.
    """
    from encircle.mission import load_mission
    from encircle.protocol import DEFAULT_PROTOCOL
    from encircle.runtime.agent import AgentConfig, run_agent
    from encircle.runtime.security import read_key_file
    from encircle.runtime.transport import MulticastConfig
    from encircle.vehicle.mavlink import MavlinkConfig

    if protocol is not None:
        check_protocol(protocol)
    options = parse_protocol_options(protocol or DEFAULT_PROTOCOL, protocol_options)
    if swap_pct is not None and swap_pct <= reserve_pct:
        raise click.BadParameter(
            f"{swap_pct:g} % is not above --reserve-pct ({reserve_pct:g} %): the drone would "
            "leave at its reserve before handing over",
            param_hint="--swap-pct",
        )
    if relief and (protocol or DEFAULT_PROTOCOL) != "gossip-rank":
        raise click.BadParameter(
            f"a relief needs the gossip-rank protocol, not {protocol!r}", param_hint="--relief"
        )
    _check_mavlink_url(mavlink_url)
    check_outputs(
        [Output("--log", log_path, "append"), Output("--status-file", status_file)],
        [
            ("--mission", mission),
            ("--key-file", key_file),
            ("--mavlink-key-file", mavlink_key_file),
        ],
    )
    load_mission(mission)  # fail early, with the file and field named
    addr, port = group_address(group)
    key = read_key_file(key_file)
    mkey = read_key_file(mavlink_key_file) if mavlink_key_file is not None else None
    cfg = AgentConfig(
        mission_path=mission,
        mavlink=MavlinkConfig(
            url=mavlink_url, baud=baud, source_system=mavlink_sysid, signing_key=mkey
        ),
        group=MulticastConfig(group=addr, port=port, interface=interface, ttl=ttl),
        key=key,
        protocol=protocol,
        protocol_options=options,
        on_exit=on_exit,
        takeoff_m=takeoff_m,
        control_hz=control_hz,
        state_hz=state_hz,
        status_path=status_file,
        log_path=log_path,
        seed=seed,
        follow_at_s=follow_at_s,
        follow_rate_deg_s=follow_rate_deg_s,
        reserve_pct=reserve_pct,
        swap_pct=swap_pct,
        relief=relief,
        obstacles=tuple(_obstacle(o) for o in obstacles),
    )
    progress: _StartupProgress | None = None
    if log_path is not None:
        # the JSON log goes to the file: say on the terminal what the agent waits for
        click.echo(
            f"encircle agent: connecting to {mavlink_url}; up to {cfg.startup_timeout_s:g} s "
            f"for its heartbeat and GPS fix, events in {log_path}",
            err=True,
        )
        progress = _StartupProgress(Path(log_path), lambda line: click.echo(line, err=True))
        progress.start()
    try:
        code = run_agent(cfg)
    finally:
        if progress is not None:
            progress.stop()
    if code:
        raise click.exceptions.Exit(int(code))


class _StartupProgress:
    """Follow the agent's JSON-lines log file during start-up and print a progress line
    every ``every_s`` while it waits for the autopilot's heartbeat or a GPS fix.

    Only for a regular log file (``--log FILE``); the lines it prints go to stderr, which
    then carries no JSON.  :meth:`poll` is the whole logic (testable with a fake clock);
    :meth:`start` runs it once a second in a daemon thread until the fix, the end of the
    start-up or :meth:`stop`.
    """

    def __init__(
        self,
        path: Path,
        echo: Callable[[str], None],
        every_s: float = 10.0,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.path = path
        self.echo = echo
        self.every_s = every_s
        self.clock = clock
        try:
            self.offset = path.stat().st_size if path.is_file() else -1
        except OSError:
            self.offset = 0
        self.waiting = "the autopilot's heartbeat"
        self.since = clock()
        self.next_line = self.since + every_s
        self.done = self.offset < 0
        self._thread: threading.Thread | None = None
        self._stopping = False

    def _events(self) -> list[str]:
        try:
            with open(self.path, "rb") as fh:
                fh.seek(self.offset)
                data = fh.read(1 << 20)
        except OSError:
            return []
        cut = data.rfind(b"\n") + 1
        self.offset += cut
        names = []
        for line in data[:cut].splitlines():
            try:
                names.append(str(json.loads(line).get("event", "")))
            except (ValueError, AttributeError):
                continue
        return names

    def poll(self) -> None:
        """Read new events and print a line when the agent has waited ``every_s`` more."""
        if self.done:
            return
        now = self.clock()
        for name in self._events():
            if name == "autopilot":
                self.echo(f"encircle agent: autopilot found after {now - self.since:.0f} s")
                self.waiting = "a GPS fix"
                self.since = now
                self.next_line = now + self.every_s
            elif name == "fix":
                self.echo(f"encircle agent: GPS fix after {now - self.since:.0f} s")
                self.done = True
                return
            elif name in ("startup_failed", "stopping", "exit"):
                self.done = True
                return
        if now >= self.next_line:
            self.echo(f"encircle agent: waiting for {self.waiting} ({now - self.since:.0f} s)")
            self.next_line = now + self.every_s

    def start(self) -> None:
        def loop() -> None:
            while not self._stopping and not self.done:
                self.poll()
                time.sleep(1.0)

        self._thread = threading.Thread(target=loop, name="startup-progress", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stopping = True
        if self._thread is not None:
            self._thread.join(timeout=2.0)


@click.command("vehicle-sim", epilog=exit_codes_epilog(VEHICLE_SIM_EXIT_CODES))
@autopilot_option("which flight stack to imitate")
@click.option(
    "--home",
    default="47.397742,8.545594,488.0",
    show_default=True,
    help="LAT,LON,ALT of the take-off point (deg in [-90, 90], deg in [-180, 180], "
    "m AMSL in [-1000, 20000])",
)
@click.option(
    "--target",
    default="127.0.0.1:14550",
    show_default=True,
    help="HOST:PORT the telemetry is sent to (like SITL's --out)",
)
@click.option(
    "--bind",
    "bind",
    default="127.0.0.1:0",
    show_default=True,
    help="local HOST:PORT to listen on (port 0: any)",
)
@click.option(
    "--sysid", default=1, show_default=True, type=click.IntRange(1, 255), help="MAVLink system id"
)
@mavlink_key_file_option()
@seed_option(0, "seed of GPS noise, gusts, dropouts")
@stop_after_option(MAX_VEHICLE_SIM_S, "run until stopped")
@click.option(
    "--air",
    "air_file",
    default=None,
    metavar="FILE",
    help="TOML file (e.g. a scenario) whose [wind], [gps], [baro] and [battery] tables to fly in; "
    "the options below override its keys",
)
@click.option("--wind", default=None, help="mean wind N,E (m/s, the velocity of the air)")
@click.option("--gust-std-ms", type=Finite(0.0, 20.0), default=None, help="gust std per axis (m/s)")
@click.option(
    "--gust-tau-s",
    type=Finite(0.0, None, min_open=True),
    default=None,
    help="gust time constant (s)",
)
@click.option(
    "--gps-noise-m",
    type=Finite(0.0, 50.0),
    default=None,
    help="GPS white noise, horizontal (m)",
)
@click.option("--gps-bias-m", type=Finite(0.0, 50.0), default=None, help="GPS bias std (m)")
@click.option(
    "--gps-dropout-rate-hz",
    type=Finite(0.0, 10.0),
    default=None,
    help="GPS dropouts per second (mean)",
)
@click.option(
    "--gps-dropout-s",
    type=Finite(0.0, 3600.0, min_open=True),
    default=None,
    help="length of a GPS dropout (s)",
)
@click.option(
    "--battery-wh",
    type=Finite(0.0, 1e5, min_open=True),
    default=None,
    help="battery capacity (Wh)",
)
@click.option(
    "--battery-pct",
    type=Finite(0.0, 100.0),
    default=100.0,
    show_default=True,
    help="battery charge at start (%)",
)
@click.option(
    "--battery-failsafe-pct",
    type=Finite(0.0, 100.0),
    default=5.0,
    show_default=True,
    help="switch to LAND at or below this charge (%, 0: never)",
)
@click.option(
    "--position-fault",
    type=click.Choice(["none", "stop", "garbage"]),
    default="none",
    show_default=True,
    help="fault injection for failsafe tests: stop sending GLOBAL_POSITION_INT, or send "
    "it with latitude INT32_MAX",
)
@click.option(
    "--position-fault-at-s",
    type=Finite(0.0, 86400.0),
    default=None,
    help="when the position fault starts, s after boot",
)
@status_file_option("JSON file with the true state, written on SIGUSR1 and at exit")
def vehicle_sim_cmd(
    autopilot: str,
    home: str,
    target: str,
    bind: str,
    sysid: int,
    mavlink_key_file: str | None,
    seed: int,
    air_file: str | None,
    wind: str | None,
    gust_std_ms: float | None,
    gust_tau_s: float | None,
    gps_noise_m: float | None,
    gps_bias_m: float | None,
    gps_dropout_rate_hz: float | None,
    gps_dropout_s: float | None,
    battery_wh: float | None,
    battery_pct: float,
    battery_failsafe_pct: float,
    position_fault: str,
    position_fault_at_s: float | None,
    duration_s: float | None,
    status_file: str | None,
) -> None:
    """Run a simulated MAVLink 2 copter (the flight simulator's quadrotor model).

    It behaves like an ArduPilot SITL (or PX4 SITL) vehicle: sends to --target, answers
    whoever talks to it, GUIDED/OFFBOARD velocity setpoints, arm, take-off, land, RTL.
    It flies in the wind and with the GPS error of --air / the wind and GPS options,
    and reports its battery in SYS_STATUS and BATTERY_STATUS.  Stops on SIGINT/SIGTERM.
    """
    from encircle._io import atomic_write_text
    from encircle.runtime.security import read_key_file
    from encircle.vehicle.mavlink import Autopilot
    from encircle.vehicle.mavsim import SimCopter, SimCopterConfig

    lat, lon, alt = parse_position(home, "--home")
    target_addr = parse_hostport(target, "--target")
    bind_addr = parse_hostport(bind, "--bind")
    check_outputs(
        [Output("--status-file", status_file)],
        [("--mavlink-key-file", mavlink_key_file), ("--air", air_file)],
    )
    params = _vehicle_air(
        air_file,
        {
            ("wind", "mean_ms"): list(parse_floats(wind, 2, "--wind"))
            if wind is not None
            else None,
            ("wind", "gust_std_ms"): gust_std_ms,
            ("wind", "gust_tau_s"): gust_tau_s,
            ("gps", "noise_m"): gps_noise_m,
            ("gps", "bias_m"): gps_bias_m,
            ("gps", "dropout_rate_hz"): gps_dropout_rate_hz,
            ("gps", "dropout_duration_s"): gps_dropout_s,
            ("battery", "capacity_wh"): battery_wh,
        },
    )
    key = read_key_file(mavlink_key_file) if mavlink_key_file is not None else None
    cfg = SimCopterConfig(
        autopilot=Autopilot(autopilot),
        home=(lat, lon, alt),
        target=target_addr,
        bind=bind_addr,
        system_id=sysid,
        signing_key=key,
        seed=seed,
        battery_soc=battery_pct / 100.0,
        battery_failsafe_pct=battery_failsafe_pct,
        position_fault=position_fault,
        position_fault_at_s=math.inf if position_fault_at_s is None else position_fault_at_s,
    )
    copter = SimCopter(cfg, params=params)
    stopping: list[int] = []
    dump: list[int] = []

    def write_status() -> None:
        if status_file:
            atomic_write_text(status_file, json.dumps(copter.status()))

    previous = {
        sig: signal.signal(sig, handler)
        for sig, handler in (
            (signal.SIGTERM, lambda s, f: stopping.append(s)),
            (signal.SIGINT, lambda s, f: stopping.append(s)),
            (signal.SIGUSR1, lambda s, f: dump.append(s)),
        )
    }

    def stop() -> bool:
        if dump:
            dump.clear()
            write_status()
        return bool(stopping)

    try:
        copter.run(duration_s=duration_s, stop=stop)
    finally:
        write_status()
        copter.close()
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def _vehicle_air(air_file: str | None, overrides: dict[tuple[str, str], Any]) -> QuadrotorParams:
    """The QuadrotorParams of ``vehicle-sim``: the --air file's tables, then the options.

    Options map to the scenario keys (e.g. ``--gps-noise-m`` to ``[gps] noise_m``), so one
    reader validates both; an error names the option's table and key.
    """
    from encircle.vehicle.air import AIR_TABLES, parse_air

    doc: dict[str, Any] = {}
    origin = "vehicle-sim options"
    if air_file is not None:
        import tomllib

        from encircle._io import FileCheckError, read_input_bytes

        try:
            data = read_input_bytes(air_file, "file")
        except FileCheckError as exc:
            detail = str(exc).removeprefix(f"{air_file}: ")
            raise click.BadParameter(f"--air: {detail} ({air_file})") from None
        try:
            text = data.decode("utf-8")
            if nested_too_deeply(text, "toml"):
                raise click.BadParameter(f"--air: {air_file} is {NESTED_TOO_DEEPLY}")
            raw = tomllib.loads(text)
        except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
            raise click.BadParameter(f"--air: {air_file} is not valid TOML ({exc})") from None
        doc = {name: dict(raw[name]) for name in AIR_TABLES if isinstance(raw.get(name), dict)}
        origin = f"{air_file} (with the vehicle-sim options)"
    for (table, key), value in overrides.items():
        if value is not None:
            section = doc.setdefault(table, {})
            if key == "gust_std_ms":
                section.pop("turbulence_intensity", None)
            if key == "gust_tau_s":
                section.pop("scale_length_m", None)
            section[key] = value
    # a scenario's [battery] also holds the mission's keys (the drone's reserve, charges)
    from encircle.vehicle.air import MISSION_BATTERY_KEYS

    return parse_air(doc, origin, ignore={"battery": MISSION_BATTERY_KEYS}).params()


@click.command("fleet", epilog=exit_codes_epilog(FLEET_EXIT_CODES))
@mission_option("mission file (TOML); with --drones", required=False)
@drones_option(64, "fleet size")
@click.option(
    "--scenario",
    "scenario_file",
    default=None,
    metavar="FILE",
    help="a scenario file (the one `encircle simulate` runs) instead of --mission/--drones",
)
@click.option(
    "--duration-s",
    type=Finite(0.0, MAX_FLEET_DURATION_S, min_open=True),
    default=60.0,
    show_default=True,
    help="how long to fly before measuring and stopping (s)",
)
@click.option(
    "--until-formed",
    is_flag=True,
    help="stop 5 s after the formation is first reached (at most --duration-s)",
)
@group_option()
@key_file_option(False, "fleet key file [default: a freshly generated key]")
@autopilot_option("flavour of the simulated copters")
@click.option(
    "--flight-height-m",
    type=Finite(MIN_FLIGHT_HEIGHT_M, MAX_FLIGHT_HEIGHT_M),
    default=10.0,
    show_default=True,
    help="height of the reference point C above the take-off ground (m)",
)
@click.option(
    "--workdir",
    default=None,
    metavar="DIR",
    help="keep logs and status files here (created if missing, its parent must exist) "
    "[default: a temporary directory, removed after a successful run]",
)
@json_option("print a JSON document")
def fleet_cmd(
    mission: str | None,
    drones: int | None,
    scenario_file: str | None,
    duration_s: float,
    until_formed: bool,
    group: str,
    key_file: str | None,
    autopilot: str,
    flight_height_m: float,
    workdir: str | None,
    as_json: bool,
) -> None:
    """Fly N simulated copters and N agents, each its own process, on loopback.

    The drones talk only over the signed multicast group (127.0.0.1, TTL 0).  At the end
    every process is stopped (LEAVE + land, then SIGKILL for stragglers) and the
    formation is measured on the copters' true positions.

    With --scenario S.toml the fleet flies the scenario file of `encircle simulate`
    for its [run] duration_s: shape and pose, [fleet] size and take-off layout, the
    events leave, leave silent (SIGKILL of agent and copter), join, pose (signed
    PoseMessage as an operator sends it), obstacles at t_s = 0, follow, [wind], [gps]
    and [baro] (the copters' --air), and [battery] and [spares] (the copters' packs,
    the agents' reserve and swap charge; a spare takes a vacated slot or flies up as a
    relief and takes the slot over at the tired drone's LEAVE), and [protocol] (the
    protocol's parameters: every agent's --protocol-option); it prints the same
    summary keys as `encircle simulate`.  A scenario with [network] or [avoidance]
    settings, an obstacle after t_s = 0, two follow events for one drone or a static
    protocol is refused (exit 2): the processes have no such knob.  [run] dt_s and
    log_rate_hz are ignored.
    """
    from encircle.errors import EncircleError
    from encircle.runtime.security import read_key_file

    addr, port = group_address(group)
    if scenario_file is not None:
        ctx = click.get_current_context()
        given = [
            name
            for name in ("duration_s", "flight_height_m")
            if ctx.get_parameter_source(name) is click.core.ParameterSource.COMMANDLINE
        ]
        if mission is not None or drones is not None or until_formed or given:
            raise click.UsageError(
                "--scenario replaces --mission, --drones, --until-formed, --duration-s and "
                "--flight-height-m (the scenario's [fleet] and [run] give them)"
            )
        check_outputs(
            [Output("--workdir", workdir, "dir")],
            [("--scenario", scenario_file), ("--key-file", key_file)],
        )
        if key_file is not None:
            read_key_file(key_file)  # fail before any process starts
        _fleet_scenario(scenario_file, addr, port, key_file, autopilot, workdir, as_json)
        return
    if mission is None or drones is None:
        raise click.UsageError("give --mission and --drones, or --scenario")
    from encircle.mission import load_mission
    from encircle.runtime.fleet import Fleet, FleetConfig

    check_outputs(
        [Output("--workdir", workdir, "dir")], [("--mission", mission), ("--key-file", key_file)]
    )
    load_mission(mission)
    if key_file is not None:
        read_key_file(key_file)  # fail before any process starts
    # our own temporary directory, so that it can be kept (and named) when the run fails
    run_dir = workdir if workdir is not None else tempfile.mkdtemp(prefix="encircle-fleet-")
    cfg = FleetConfig(
        mission_path=mission,
        drones=drones,
        group=addr,
        port=port,
        key_path=key_file,
        workdir=run_dir,
        keep_workdir=True,
        autopilot=autopilot,
        flight_height_m=flight_height_m,
    )
    try:
        with Fleet(cfg) as fleet:
            start = time.monotonic()
            fleet.observe(duration_s, until_formed=until_formed)
            if until_formed and fleet.formation_time_s is not None:
                # formed per the (noisy) broadcasts: let it settle before measuring truth
                left = duration_s - (time.monotonic() - start)
                fleet.observe(max(0.0, min(_SETTLE_S, left)))
            result = fleet.result()
    except EncircleError as exc:
        raise CommandFailed(f"{exc} (logs kept in {run_dir})", int(ExitStatus.FAILED)) from None
    except BaseException:
        if workdir is None:
            shutil.rmtree(run_dir, ignore_errors=True)
        raise
    if workdir is None:
        shutil.rmtree(run_dir, ignore_errors=True)
    if as_json:
        print_json(result)
        return
    err = result["formation_error_m"]
    click.echo(
        f"{result['reached']}/{result['drones']} drones within 1 m of their target; "
        f"formation error rms {_fmt(err['rms'])} m, max {_fmt(err['max'])} m; "
        f"min separation {_fmt(result['min_separation_m'])} m"
    )
    d = result["datagrams"]
    click.echo(f"datagrams: sent {d['sent']}, received {d['received']}, rejected {d['rejected']}")
    if result["formation_time_s"] is not None:
        click.echo(f"formation first reached after {result['formation_time_s']:.1f} s")


def _check_mavlink_url(url: str) -> None:
    """Refuse a MAVLink connection string that cannot work, before connecting.

    Network links need a HOST:PORT with the port in 1..65535 (0 only where we listen);
    anything else is a serial device, which must exist as a character device, and needs
    pyserial.
    """
    for scheme, port_zero_ok in _MAVLINK_SCHEMES.items():
        if url.startswith(scheme):
            _host, port = parse_hostport(url[len(scheme) :], "--mavlink")
            if port == 0 and not port_zero_ok:
                raise click.BadParameter(f"--mavlink {url}: port 0 is not a port to connect to")
            return
    head = url.split("/", 1)[0]
    if ":" in head or not url:
        known = ", ".join(s.rstrip(":") for s in _MAVLINK_SCHEMES)
        raise click.BadParameter(
            f"--mavlink {url!r}: unknown connection type (use {known}, or a serial device)"
        )
    device = url.split(",", 1)[0]
    try:
        mode = os.stat(device).st_mode
    except OSError as exc:
        raise click.BadParameter(
            f"--mavlink {device}: no such serial device ({exc.strerror})"
        ) from None
    if not stat.S_ISCHR(mode):
        raise click.BadParameter(f"--mavlink {device}: not a serial (character) device")
    import importlib.util

    if importlib.util.find_spec("serial") is None:  # pragma: no cover - a dependency
        raise click.BadParameter("--mavlink: serial links need pyserial (pip install pyserial)")


def _fleet_scenario(
    path: str,
    group: str,
    port: int,
    key_file: str | None,
    autopilot: str,
    workdir: str | None,
    as_json: bool,
) -> None:
    """``fleet --scenario``: run a scenario file on real processes, print its summary."""
    from encircle.cli.flight import human_summary, summary_document
    from encircle.errors import ScenarioError
    from encircle.runtime.fleet_scenario import check_runnable, run_scenario
    from encircle.sim.scenario import load_scenario, scenario_warnings

    try:
        scenario = load_scenario(path)
        check_runnable(scenario)
    except ScenarioError as exc:
        raise click.UsageError(str(exc)) from None
    warnings = scenario_warnings(scenario)
    for text in warnings:
        echo_warning(text)
    duration = scenario.run.duration_s
    with seconds_bar(duration, Path(path).name) as bar:

        def tick(t: float) -> None:
            bar.update(round(t) - bar.n)

        run = run_scenario(
            scenario,
            workdir=workdir,
            key_path=key_file,
            group=group,
            port=port,
            autopilot=autopilot,
            progress=tick,
            air_file=path,
        )
    summary = run.summary
    if as_json:
        doc = summary_document(summary, warnings)
        foreign = summary["extra"].get("foreign_fleets", [])
        if foreign:
            doc["foreign_fleets"] = foreign
        print_json(doc)
        return
    click.echo(f"{Path(path).name}: {duration:g} s flown by real processes")
    for t, what in run.events:
        click.echo(f"  t = {t:5.1f} s  {what}")
    for line in human_summary(summary):
        click.echo("  " + line)
    if run.workdir is not None:
        click.echo(f"  logs and samples.csv in {run.workdir}")


def _fmt(value: Any) -> str:
    return "n/a" if value is None or not math.isfinite(value) else f"{value:.2f}"


@click.command("experiments")
@out_dir_option("reproduce-experiments")
@json_option("print the figures as JSON")
def reproduce_experiments_cmd(out_dir: Path, as_json: bool) -> None:
    """The paper's real-drone experiments, Figs. 22-23, flown by real processes.

    Simulated MAVLink copters and one agent per drone over signed multicast on loopback.
    Fig. 22 (about 225 s): one drone follows a pear tilted 10°, 50 m, at 2°/s for a full
    turn.  Fig. 23 (about 95 s): two drones shuttle between A and B around a pole at C.
    Writes fig22.png, fig23.png and experiments.json; prints the path deviation and the
    minimum distances beside what the paper reports.
    """
    from encircle._io import staged_output_dir
    from encircle.reproduce.experiments import report_lines, reproduce_experiments

    check_outputs([Output("--out", out_dir, "dir", ("fig22.png", "fig23.png", "experiments.json"))])
    bars: dict[str, Any] = {}

    def tick(name: str, t: float, duration: float) -> None:
        bar = bars.get(name)
        if bar is None:
            for old in bars.values():
                old.close()
            bar = bars[name] = seconds_bar(duration, name)
        bar.update(round(t) - bar.n)

    try:
        with staged_output_dir(out_dir) as stage:
            report = reproduce_experiments(stage, progress=tick)
            write_json(stage / "experiments.json", report)
    finally:
        for bar in bars.values():
            bar.close()
    print_report(report, as_json, report_lines, f"figures in {out_dir}")


def register(main: click.Group, reproduce: click.Group) -> None:
    """Add this module's commands to main and reproduce."""
    for cmd in (keygen_cmd, agent_cmd, vehicle_sim_cmd, fleet_cmd):
        main.add_command(cmd)
    reproduce.add_command(reproduce_experiments_cmd)


__all__ = ["register"]


def _obstacle(text: str) -> tuple[float, float, float, float]:
    """Parse ``N,E,D,R`` (m) into a finite obstacle with a positive radius."""
    import math

    try:
        parts = [float(x) for x in text.split(",")]
    except ValueError:
        parts = []
    if len(parts) != 4 or not all(math.isfinite(x) and abs(x) < 1e5 for x in parts):
        raise click.BadParameter(f"{text!r}: expected N,E,D,R (four finite numbers, m)")
    if parts[3] <= 0:
        raise click.BadParameter(f"{text!r}: the radius must be > 0")
    return parts[0], parts[1], parts[2], parts[3]

"""Runtime commands: ``keygen``, ``agent``, ``vehicle-sim`` and ``fleet``."""

from __future__ import annotations

import json
import math
import signal
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

import click

from encircle.cli._common import out_dir_option, parse_floats, print_json
from encircle.runtime.transport import DEFAULT_GROUP, DEFAULT_PORT

if TYPE_CHECKING:
    from encircle.vehicle.model import QuadrotorParams

_SETTLE_S = 5.0  # --until-formed: keep flying this long after the formation is reached
_GROUP_HELP = "multicast group ADDR:PORT"


def _parse_hostport(text: str, what: str) -> tuple[str, int]:
    host, sep, port = text.rpartition(":")
    if not sep or not host:
        raise click.BadParameter(f"{what} must be HOST:PORT, got {text!r}")
    try:
        value = int(port)
    except ValueError:
        raise click.BadParameter(f"{what}: port must be an integer, got {port!r}") from None
    if not 0 <= value <= 65535:
        raise click.BadParameter(f"{what}: port {value} is not in 0..65535")
    return host, value


def _group(text: str) -> tuple[str, int]:
    from encircle.runtime.transport import TransportError, parse_group

    try:
        return parse_group(text)
    except TransportError as exc:
        raise click.BadParameter(str(exc)) from None


@click.command("keygen")
@click.option(
    "-o",
    "--output",
    "output",
    required=True,
    type=click.Path(dir_okay=False),
    help="key file to write (mode 0600, written atomically)",
)
@click.option("--force", is_flag=True, help="overwrite an existing key file")
@click.option(
    "--passphrase-stdin",
    is_flag=True,
    help="derive the key as SHA-256 of a passphrase read from stdin (MAVProxy's "
    "'signing setup' derivation, for a MAVLink 2 signing key file)",
)
@click.option("--json", "as_json", is_flag=True, help="print a JSON document")
def keygen_cmd(output: str, force: bool, passphrase_stdin: bool, as_json: bool) -> None:
    """Generate a fleet key (32 random bytes) for the drones' datagram authentication.

    Copy the same file to every drone (over a secure channel); anyone holding it can
    speak for the fleet.  The same file format holds a MAVLink 2 signing key
    (--mavlink-key-file); --passphrase-stdin makes the key MAVProxy derives from its
    passphrase.
    """
    import hashlib

    from encircle.runtime.security import write_key_file

    if Path(output).exists() and not force:
        raise click.UsageError(f"{output} exists; pass --force to overwrite it")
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


@click.command("agent")
@click.option(
    "--mission",
    "mission",
    required=True,
    type=click.Path(dir_okay=False),
    help="mission file (TOML)",
)
@click.option(
    "--mavlink",
    "mavlink_url",
    required=True,
    help="pymavlink connection string, e.g. udpin:0.0.0.0:14550, tcp:127.0.0.1:5760, /dev/ttyACM0",
)
@click.option("--baud", default=57600, show_default=True, help="serial baud rate")
@click.option(
    "--mavlink-sysid",
    default=245,
    show_default=True,
    type=click.IntRange(1, 255),
    help="our MAVLink system id (component 191, onboard computer)",
)
@click.option(
    "--group",
    "group",
    default=f"{DEFAULT_GROUP}:{DEFAULT_PORT}",
    show_default=True,
    help=_GROUP_HELP,
)
@click.option(
    "--interface",
    default="0.0.0.0",
    show_default=True,
    help="IPv4 address of the interface for the multicast group",
)
@click.option(
    "--ttl",
    default=1,
    show_default=True,
    type=click.IntRange(0, 255),
    help="multicast TTL (0: this host only)",
)
@click.option(
    "--key-file",
    "key_file",
    required=True,
    envvar="ENCIRCLE_KEY_FILE",
    show_envvar=True,
    type=click.Path(dir_okay=False),
    help="fleet key file (encircle keygen); there is no unauthenticated mode",
)
@click.option(
    "--mavlink-key-file",
    type=click.Path(dir_okay=False),
    default=None,
    help="MAVLink 2 signing key file (same format); unsigned link if omitted",
)
@click.option(
    "--log",
    "log_path",
    type=click.Path(dir_okay=False),
    default=None,
    help="JSON-lines log file (appended) [default: stderr]",
)
@click.option(
    "--status-file",
    type=click.Path(dir_okay=False),
    default=None,
    help="JSON status file, rewritten every second and at exit",
)
@click.option("--protocol", default=None, help="allocation protocol [default: the default one]")
@click.option(
    "--on-exit",
    type=click.Choice(["land", "rtl"]),
    default="land",
    show_default=True,
    help="what the drone does when stopped",
)
@click.option("--takeoff-m", default=5.0, show_default=True, help="take-off height (m)")
@click.option("--control-hz", default=10.0, show_default=True, help="setpoint rate (Hz)")
@click.option("--state-hz", default=10.0, show_default=True, help="state broadcast rate (Hz)")
@click.option("--seed", type=int, default=None, help="seed of the protocol agent")
@click.option(
    "--follow-at-s",
    type=click.FloatRange(0.0, 86400.0),
    default=None,
    help="start border following this many seconds after take-off (s)",
)
@click.option(
    "--follow-rate-deg-s",
    type=click.FloatRange(-90.0, 90.0),
    default=0.0,
    show_default=True,
    help="border-following rate (deg/s of bearing)",
)
@click.option(
    "--reserve-pct",
    type=click.FloatRange(0.0, 99.0),
    default=25.0,
    show_default=True,
    help="at or below this battery charge (%, as the autopilot reports it) leave the fleet, "
    "return to launch and land",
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
    on_exit: str,
    takeoff_m: float,
    control_hz: float,
    state_hz: float,
    seed: int | None,
    follow_at_s: float | None,
    follow_rate_deg_s: float,
    reserve_pct: float,
    obstacles: tuple[str, ...],
) -> None:
    """Fly one drone: join the fleet over signed multicast and drive the autopilot.

    Runs until SIGINT/SIGTERM (then broadcasts LEAVE and lands, or RTL with
    --on-exit rtl) or until a failsafe ends the flight.  Exit status 0 on a clean stop.
    """
    from encircle.mission import load_mission
    from encircle.runtime.agent import AgentConfig, run_agent
    from encircle.runtime.security import read_key_file
    from encircle.runtime.transport import MulticastConfig
    from encircle.vehicle.mavlink import MavlinkConfig

    load_mission(mission)  # fail early, with the file and field named
    addr, port = _group(group)
    if control_hz < 10.0:
        raise click.BadParameter("--control-hz must be >= 10 (the autopilots need >= 10 Hz)")
    if state_hz < 5.0:
        raise click.BadParameter("--state-hz must be >= 5")
    key = read_key_file(key_file)
    mkey = read_key_file(mavlink_key_file) if mavlink_key_file else None
    cfg = AgentConfig(
        mission_path=mission,
        mavlink=MavlinkConfig(
            url=mavlink_url, baud=baud, source_system=mavlink_sysid, signing_key=mkey
        ),
        group=MulticastConfig(group=addr, port=port, interface=interface, ttl=ttl),
        key=key,
        protocol=protocol,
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
        obstacles=tuple(_obstacle(o) for o in obstacles),
    )
    code = run_agent(cfg)
    if code:
        raise click.exceptions.Exit(code)


@click.command("vehicle-sim")
@click.option(
    "--autopilot",
    type=click.Choice(["ardupilot", "px4"]),
    default="ardupilot",
    show_default=True,
    help="which flight stack to imitate",
)
@click.option(
    "--home",
    default="47.397742,8.545594,488.0",
    show_default=True,
    help="LAT,LON,ALT of the take-off point (deg, deg, m AMSL)",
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
@click.option(
    "--mavlink-key-file",
    type=click.Path(dir_okay=False),
    default=None,
    help="MAVLink 2 signing key file; unsigned if omitted",
)
@click.option("--seed", default=0, show_default=True, help="seed of GPS noise, gusts, dropouts")
@click.option(
    "--air",
    "air_file",
    type=click.Path(dir_okay=False),
    default=None,
    help="TOML file (e.g. a scenario) whose [wind], [gps] and [battery] tables to fly in; "
    "the options below override its keys",
)
@click.option("--wind", default=None, help="mean wind N,E (m/s, the velocity of the air)")
@click.option("--gust-std-ms", type=float, default=None, help="gust std per axis (m/s)")
@click.option("--gust-tau-s", type=float, default=None, help="gust time constant (s)")
@click.option("--gps-noise-m", type=float, default=None, help="GPS white noise, horizontal (m)")
@click.option("--gps-bias-m", type=float, default=None, help="GPS bias std (m)")
@click.option(
    "--gps-dropout-rate-hz", type=float, default=None, help="GPS dropouts per second (mean)"
)
@click.option("--gps-dropout-s", type=float, default=None, help="length of a GPS dropout (s)")
@click.option("--battery-wh", type=float, default=None, help="battery capacity (Wh)")
@click.option(
    "--battery-pct",
    type=click.FloatRange(0.0, 100.0),
    default=100.0,
    show_default=True,
    help="battery charge at start (%)",
)
@click.option(
    "--battery-failsafe-pct",
    type=click.FloatRange(0.0, 100.0),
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
    type=click.FloatRange(0.0, 86400.0),
    default=None,
    help="when the position fault starts, s after boot",
)
@click.option("--duration-s", type=float, default=None, help="stop after this many seconds")
@click.option(
    "--status-file",
    type=click.Path(dir_okay=False),
    default=None,
    help="JSON file with the true state, written on SIGUSR1 and at exit",
)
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

    lat, lon, alt = parse_floats(home, 3, "--home")
    if not (-90 <= lat <= 90 and -180 <= lon <= 180):
        raise click.BadParameter(f"--home latitude/longitude out of range: {home!r}")
    params = _vehicle_air(
        air_file,
        {
            ("wind", "mean_ms"): list(parse_floats(wind, 2, "--wind")) if wind else None,
            ("wind", "gust_std_ms"): gust_std_ms,
            ("wind", "gust_tau_s"): gust_tau_s,
            ("gps", "noise_m"): gps_noise_m,
            ("gps", "bias_m"): gps_bias_m,
            ("gps", "dropout_rate_hz"): gps_dropout_rate_hz,
            ("gps", "dropout_duration_s"): gps_dropout_s,
            ("battery", "capacity_wh"): battery_wh,
        },
    )
    key = read_key_file(mavlink_key_file) if mavlink_key_file else None
    cfg = SimCopterConfig(
        autopilot=Autopilot(autopilot),
        home=(lat, lon, alt),
        target=_parse_hostport(target, "--target"),
        bind=_parse_hostport(bind, "--bind"),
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

        try:
            raw = tomllib.loads(Path(air_file).read_bytes().decode("utf-8"))
        except OSError as exc:
            raise click.BadParameter(f"--air: cannot read {air_file} ({exc.strerror})") from None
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


@click.command("fleet")
@click.option(
    "--mission",
    "mission",
    default=None,
    type=click.Path(dir_okay=False),
    help="mission file (TOML); with --drones",
)
@click.option("--drones", type=click.IntRange(1, 64), default=None, help="fleet size")
@click.option(
    "--scenario",
    "scenario_file",
    default=None,
    type=click.Path(dir_okay=False),
    help="a scenario file (the one `encircle simulate` runs) instead of --mission/--drones",
)
@click.option(
    "--duration-s",
    type=float,
    default=60.0,
    show_default=True,
    help="how long to fly before measuring and stopping (s)",
)
@click.option(
    "--until-formed",
    is_flag=True,
    help="stop 5 s after the formation is first reached (at most --duration-s)",
)
@click.option(
    "--group",
    "group",
    default=f"{DEFAULT_GROUP}:{DEFAULT_PORT}",
    show_default=True,
    help=_GROUP_HELP,
)
@click.option(
    "--key-file",
    type=click.Path(dir_okay=False),
    default=None,
    help="fleet key file [default: a freshly generated key]",
)
@click.option(
    "--autopilot",
    type=click.Choice(["ardupilot", "px4"]),
    default="ardupilot",
    show_default=True,
    help="flavour of the simulated copters",
)
@click.option(
    "--flight-height-m",
    default=10.0,
    show_default=True,
    help="height of the reference point C above the take-off ground (m)",
)
@click.option(
    "--workdir",
    type=click.Path(file_okay=False),
    default=None,
    help="keep logs and status files here [default: a temporary directory]",
)
@click.option("--json", "as_json", is_flag=True, help="print a JSON document")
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
    PoseMessage as an operator sends it), obstacles at t_s = 0, follow, and [wind]
    and [gps] (the copters' --air); it prints the same summary keys as `encircle
    simulate`.  A scenario with [network] or [avoidance] settings, [battery] or
    [spares], an obstacle after t_s = 0, two follow events for one drone or a static
    protocol is refused (exit 2): the processes have no such knob.  [run] dt_s and
    log_rate_hz are ignored.
    """
    addr, port = _group(group)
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
        _fleet_scenario(scenario_file, addr, port, key_file, autopilot, workdir, as_json)
        return
    if mission is None or drones is None:
        raise click.UsageError("give --mission and --drones, or --scenario")
    from encircle.mission import load_mission
    from encircle.runtime.fleet import Fleet, FleetConfig

    load_mission(mission)
    if not (math.isfinite(duration_s) and 0 < duration_s <= 3600):
        raise click.BadParameter("--duration-s must be in (0, 3600]")
    cfg = FleetConfig(
        mission_path=mission,
        drones=drones,
        group=addr,
        port=port,
        key_path=key_file,
        workdir=workdir,
        keep_workdir=workdir is not None,
        autopilot=autopilot,
        flight_height_m=flight_height_m,
    )
    with Fleet(cfg) as fleet:
        start = time.monotonic()
        fleet.observe(duration_s, until_formed=until_formed)
        if until_formed and fleet.formation_time_s is not None:
            # formed per the (noisy) broadcasts: let it settle before measuring truth
            left = duration_s - (time.monotonic() - start)
            fleet.observe(max(0.0, min(_SETTLE_S, left)))
        result = fleet.result()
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
    from tqdm import tqdm

    from encircle.cli.flight import SUMMARY_KEYS, human_summary
    from encircle.errors import ScenarioError
    from encircle.runtime.fleet_scenario import check_runnable, run_scenario
    from encircle.sim.scenario import load_scenario

    try:
        scenario = load_scenario(path)
        check_runnable(scenario)
    except ScenarioError as exc:
        raise click.UsageError(str(exc)) from None
    duration = scenario.run.duration_s
    with tqdm(
        total=round(duration),
        desc=Path(path).name,
        unit="s",
        file=sys.stderr,
        disable=not sys.stderr.isatty(),
        leave=False,
    ) as bar:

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
        print_json({k: summary[k] for k in SUMMARY_KEYS})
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
@click.option("--json", "as_json", is_flag=True, help="print the figures as JSON")
def reproduce_experiments_cmd(out_dir: Path, as_json: bool) -> None:
    """The paper's real-drone experiments, Figs. 22-23, flown by real processes.

    Simulated MAVLink copters and one agent per drone over signed multicast on loopback.
    Fig. 22 (about 225 s): one drone follows a pear tilted 10°, 50 m, at 2°/s for a full
    turn.  Fig. 23 (about 95 s): two drones shuttle between A and B around a pole at C.
    Writes fig22.png, fig23.png and experiments.json; prints the path deviation and the
    minimum distances beside what the paper reports.
    """
    from encircle._io import atomic_write_text, staged_output_dir
    from encircle.reproduce.experiments import report_lines, reproduce_experiments

    bars: dict[str, Any] = {}

    def tick(name: str, t: float, duration: float) -> None:
        from tqdm import tqdm

        bar = bars.get(name)
        if bar is None:
            for old in bars.values():
                old.close()
            bar = bars[name] = tqdm(
                total=round(duration),
                desc=name,
                unit="s",
                file=sys.stderr,
                disable=not sys.stderr.isatty(),
                leave=False,
            )
        bar.update(round(t) - bar.n)

    try:
        with staged_output_dir(out_dir) as stage:
            report = reproduce_experiments(stage, progress=tick)
            atomic_write_text(stage / "experiments.json", json.dumps(report, indent=2) + "\n")
    finally:
        for bar in bars.values():
            bar.close()
    if as_json:
        print_json(report)
        return
    for line in report_lines(report):
        click.echo(line)
    click.echo(f"figures in {out_dir}")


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

"""Fuzz every command: one bad value or bad file at a time (hypothesis).

Each example starts from a valid command line in a fresh workspace of valid files,
replaces ONE option (or positional file) with a bad value, runs ``encircle`` in-process
and requires: exit status 2, exactly one line on stderr in the CLI's format, no
traceback, and every file of the workspace byte-identical afterwards (none added).

The functions that do a command's real work (simulation, protocol runs, processes,
sockets) are replaced by a sentinel that raises: a bad value that slipped through
validation fails the example at once instead of flying, simulating or connecting.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any
from unittest import mock

import pytest
from cli_edge import Workspace, assert_one_line_error, run, snapshot, workspace
from hypothesis import given, settings
from hypothesis import strategies as st

from encircle.limits import MAX_SEED


class Accepted(Exception):
    """A bad value reached the command's work."""


#: The work of each command, replaced by :class:`Accepted` during the fuzz run.
WORK = (
    "encircle.cli.flight.run_and_write",
    "encircle.cli.flight.bench_run",
    "encircle.reproduce.flight.reproduce_all",
    "encircle.reproduce.shapes.reproduce_shapes",
    "encircle.reproduce.allocation.reproduce_allocation",
    "encircle.reproduce.endurance.run_endurance",
    "encircle.reproduce.experiments.reproduce_experiments",
    "encircle.runtime.fleet_scenario.run_scenario",
    "encircle.cli.station._serve",
    "encircle.station.Station",
    "encircle.sim.allocation.run_many",
    "encircle.runtime.agent.run_agent",
    "encircle.runtime.fleet.Fleet",
    "encircle.vehicle.mavsim.SimCopter",
    "encircle.sweep.sweep",
)


@contextlib.contextmanager
def no_work() -> Iterator[None]:
    with contextlib.ExitStack() as stack:
        for target in WORK:
            stack.enter_context(mock.patch(target, side_effect=Accepted(target)))
        yield


# ------------------------------------------------------------------ value strategies

Value = str | Callable[[Workspace], str]
SAFE_TEXT = st.text(
    alphabet=st.characters(blacklist_categories=("Cs",), blacklist_characters="\x00"),
    max_size=12,
)


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


NOT_A_NUMBER = SAFE_TEXT.filter(lambda t: not _is_number(t))
NON_FINITE = st.sampled_from(["nan", "inf", "-inf", "NaN", "1e309", "-1e400", "Infinity"])


def bad_float(low: float | None, high: float | None, low_open: bool = False) -> Any:
    parts = [NON_FINITE, NOT_A_NUMBER]
    grow = st.floats(min_value=1e-3, max_value=1e300)
    if low is not None:
        parts.append(grow.map(lambda d: repr(low - d * (1.0 + abs(low)))))
        if low_open:
            parts.append(st.just(repr(low)))
    if high is not None:
        parts.append(grow.map(lambda d: repr(high + d * (1.0 + abs(high)))))
    return st.one_of(parts)


def bad_int(low: int, high: int) -> Any:
    return st.one_of(
        st.integers(max_value=low - 1, min_value=low - 10**30).map(str),
        st.integers(min_value=high + 1, max_value=high + 10**30).map(str),
        st.sampled_from(["1.5", "nan", "inf", "1e3", "0x10"]),
        NOT_A_NUMBER,
    )


def bad_choice(valid: set[str]) -> Any:
    return SAFE_TEXT.filter(lambda t: t not in valid)


BAD_POSITION = st.one_of(
    st.sampled_from(["", "1,2", "1,2,3,4", "a,b,c", "nan,0,0", "0,inf,0", "91,0,0", "0,181,0"]),
    st.floats(min_value=20_001, max_value=1e300).map(lambda a: f"0,0,{a!r}"),
    st.floats(min_value=-1e300, max_value=-1_001).map(lambda a: f"0,0,{a!r}"),
)
BAD_HOSTPORT = st.one_of(
    st.sampled_from(["", "127.0.0.1", ":14550", "127.0.0.1:", "127.0.0.1:x", "h:-1"]),
    st.integers(min_value=65_536, max_value=10**12).map(lambda p: f"127.0.0.1:{p}"),
)
BAD_GROUP = st.one_of(
    BAD_HOSTPORT,
    st.sampled_from(["10.0.0.1:14650", "example:14650", "239.255.42.99:0", "300.1.1.1:5"]),
)
BAD_URL = st.one_of(
    BAD_HOSTPORT.map(lambda h: f"udpin:{h}"),
    BAD_HOSTPORT.map(lambda h: f"tcp:{h}"),
    st.sampled_from(["", "/dev/ttyX", "/dev/ttyNOPE,57600", "serial:/dev/x", "/etc", "tcp:h:0"]),
)


# --------------------------------------------------------------------- bad files


def _garbage(data: bytes) -> Callable[[Workspace], str]:
    def make(ws: Workspace) -> str:
        p = ws.root / f"garbage-{len(data)}.bin"
        p.write_bytes(data)
        return str(p)

    return make


def _open_key(ws: Workspace) -> str:
    p = ws.root / "open.key"
    p.write_bytes(ws.key.read_bytes())
    p.chmod(0o644)
    return str(p)


def _nested(ws: Workspace) -> str:
    p = ws.root / "nested.txt"
    p.write_text("[" * 50_000)
    return str(p)


BAD_FILE: Any = st.one_of(
    st.sampled_from(
        [
            "/dev/zero",
            "",
            lambda ws: str(ws.root / "missing.file"),
            lambda ws: str(ws.subdir),
            lambda ws: str(ws.mission / "below-a-file"),
            _nested,
        ]
    ),
    st.binary(max_size=300).map(_garbage),
    SAFE_TEXT.map(lambda t: t.encode("utf-8")).map(_garbage),
)
BAD_KEY_FILE = st.one_of(BAD_FILE, st.just(_open_key), st.just(lambda ws: str(ws.csv)))
BAD_MISSION = st.one_of(BAD_FILE, st.just(lambda ws: str(ws.csv)))
BAD_SAMPLES = st.one_of(BAD_FILE, st.just(lambda ws: str(ws.mission)))


# ------------------------------------------------------------------- bad outputs

BAD_FILE_OUTPUT: Any = st.sampled_from(
    [
        "",
        "-",
        "/proc/encircle-fuzz/out",
        "/proc/out.txt",
        lambda ws: str(ws.subdir),
        lambda ws: str(ws.root),
        lambda ws: str(ws.mission / "x"),
    ]
)
BAD_DIR_OUTPUT: Any = st.sampled_from(
    [
        "",
        "-",
        "/proc/encircle-fuzz",
        lambda ws: str(ws.mission),
        lambda ws: str(ws.mission / "x"),
    ]
)


# --------------------------------------------------------------- scenario fields

_BAD_FIELDS: list[tuple[str, str, list[str]]] = [
    ("fleet", "drones", ["0", "-1", "100001", "1.5", '"x"', "true"]),
    ("fleet", "spacing_m", ["0.0", "-1.0", "nan", "inf"]),
    ("run", "dt_s", ["0.0", "-1.0", "1e-9", "nan", "1.0"]),
    ("run", "duration_s", ["0.0", "-1.0", "inf", "nan", "1e9"]),
    ("run", "log_rate_hz", ["-1.0", "nan", "1e6"]),
    ("run", "seed", ["-1", "1.5", '"s"']),
    ("shape", "scale_m", ["0.0", "-1.0", "1e300", "nan", "inf"]),
    ("shape", "rotation_deg", ["1e20", "nan", "-inf"]),
    ("shape", "kind", ['"nosuch"', "1", '""']),
    ("shape", "harmonics", ["0", "-3", "1.5"]),
    ("reference", "lat", ["91.0", "-91.0", "nan"]),
    ("reference", "lon", ["181.0", "inf"]),
    ("reference", "alt_m", ["1e20", "-1e9", "nan"]),
    ("network", "loss", ["1.5", "-0.1", "nan", "0.99"]),
    ("gps", "rate_hz", ["0.0", "1e9", "nan"]),
    ("avoidance", "threshold_m", ["0.0", "-1.0", "inf"]),
    ("wind", "gust_std_ms", ["-1.0", "1e9", "nan"]),
    ("nosuch", "x", ["1"]),
]


def _scenario_with(table: str, key: str, value: str) -> Callable[[Workspace], str]:
    def make(ws: Workspace) -> str:
        from cli_edge import SCENARIO

        header = f"[{table}]\n"
        # the keys of SCENARIO are unique across its tables: drop the one being replaced
        lines = [ln for ln in SCENARIO.split("\n") if not ln.startswith(f"{key} =")]
        text = "\n".join(lines)
        if header in text:
            text = text.replace(header, f"{header}{key} = {value}\n", 1)
        else:
            text += f"\n{header}{key} = {value}\n"
        p = ws.root / "bad-scenario.toml"
        p.write_text(text)
        return str(p)

    return make


def _not_toml(data: bytes) -> bool:
    """True unless ``data`` parses as TOML (an empty TOML document is a valid scenario:
    every table has defaults)."""
    import tomllib

    try:
        tomllib.loads(data.decode("utf-8"))
    except (UnicodeDecodeError, tomllib.TOMLDecodeError):
        return True
    return False


BAD_SCENARIO: Any = st.one_of(
    st.sampled_from(
        ["/dev/zero", "", lambda ws: str(ws.root / "missing.toml"), lambda ws: str(ws.subdir)]
    ),
    st.just(_nested),
    st.binary(max_size=300).filter(_not_toml).map(_garbage),
    st.sampled_from(_BAD_FIELDS).flatmap(
        lambda f: st.sampled_from(f[2]).map(lambda v: _scenario_with(f[0], f[1], v))
    ),
)


BAD_AIR: Any = st.one_of(
    st.sampled_from(
        ["/dev/zero", "", lambda ws: str(ws.root / "missing.toml"), lambda ws: str(ws.subdir)]
    ),
    st.just(_nested),
    st.binary(max_size=300).filter(_not_toml).map(_garbage),
    st.sampled_from(["-1.0", "1e9", "nan", "inf", '"x"']).map(
        lambda v: _scenario_with("wind", "gust_std_ms", v)
    ),
)


# ------------------------------------------------------------------- the commands


@dataclass(frozen=True)
class Command:
    """A valid command line and, per option (or ``#i`` for positional i), bad values."""

    base: Callable[[Workspace], list[str]]
    bad: dict[str, Any]


def _agent_base(ws: Workspace) -> list[str]:
    return [
        "agent",
        "--mission",
        str(ws.mission),
        "--mavlink",
        "udpin:127.0.0.1:14550",
        "--key-file",
        str(ws.key),
    ]


def _sweep_spec(ws: Workspace) -> str:
    """A valid sweep spec over the workspace's scenario (written once per workspace)."""
    p = ws.root / "spec.toml"
    if not p.exists():
        p.write_text(
            f'kind = "flight"\nbase = "{ws.scenario.name}"\nseeds = 1\n'
            'metrics = ["collisions"]\n[vary]\n"fleet.drones" = [2]\n'
        )
    return str(p)


COMMANDS: dict[str, Command] = {
    "design": Command(
        lambda ws: ["design", "--shape", "circle", "--harmonics", "4"],
        {
            "--samples-count": bad_int(3, 1_000_000),
            "--harmonics": bad_int(1, 500_000),
            "--threshold": bad_float(0.0, None),
            "--max-error": bad_float(0.0, 1000.0, low_open=True),
            "--scale": bad_float(0.0, 50_000.0, low_open=True),
            "--rotation-deg": bad_float(-36_000.0, 36_000.0),
            "--tilt-angle-deg": bad_float(-36_000.0, 36_000.0),
            "--reference": BAD_POSITION,
            "--tilt-axis": st.sampled_from(["0,0,0", "1,0", "nan,0,1", "1e300,0,0", "x,y,z"]),
            "--param": st.sampled_from(["radius", "=1", "radius=x", "radius=nan", "nosuch=1"]),
            "--method": bad_choice({"exact", "paper"}),
            "--smoothing": bad_choice({"auto", "none", "lanczos"}),
            "-o": BAD_FILE_OUTPUT,
            "--plot": BAD_FILE_OUTPUT,
            "--kind": bad_choice({"polar", "elliptic"}),
            "--smoothing-criterion": bad_choice({"mean", "max"}),
            "--drones": bad_int(1, 10_000),
            "--spacing": bad_choice({"bearing", "arc"}),
            "--safety-distance-m": bad_float(0.0, 1000.0, low_open=True),
        },
    ),
    "design-samples": Command(
        lambda ws: ["design", "--samples", str(ws.csv), "-o", str(ws.root / "out.toml")],
        {"--samples": BAD_SAMPLES, "-o": BAD_FILE_OUTPUT},
    ),
    "design-polygon": Command(
        lambda ws: ["design", "--polygon", str(ws.polygon), "--plot", str(ws.root / "p.png")],
        {"--polygon": BAD_SAMPLES, "--plot": BAD_FILE_OUTPUT},
    ),
    "targets": Command(
        lambda ws: ["targets", str(ws.mission), "--drones", "3"],
        {
            "#1": BAD_MISSION,
            "--drones": bad_int(1, 10_000),
            "--spacing": bad_choice({"bearing", "arc"}),
            "--safety-distance-m": bad_float(0.0, 1000.0, low_open=True),
        },
    ),
    "allocate": Command(
        lambda ws: ["allocate", "--drones", "3"],
        {
            "--drones": bad_int(1, 1000),
            "--runs": bad_int(1, 10_000),
            "--loss": bad_float(0.0, 1.0) | st.just("1.0"),
            "--dup": bad_float(0.0, 1.0),
            "--joins": bad_int(0, 100),
            "--leaves": bad_int(0, 100),
            "--crashes": bad_int(0, 100),
            "--partition-s": bad_float(0.0, 600.0),
            "--seed": bad_int(0, MAX_SEED),
            "--protocol": bad_choice({"gossip-rank", "paper-static", "paper-dynamic"}),
        },
    ),
    "simulate": Command(
        lambda ws: ["simulate", str(ws.scenario), "--out", str(ws.root / "sim-out")],
        {"#1": BAD_SCENARIO, "--out": BAD_DIR_OUTPUT | st.just(lambda ws: str(ws.root))},
    ),
    "demo": Command(
        lambda ws: ["demo", "--out", str(ws.root / "demo-out")], {"--out": BAD_DIR_OUTPUT}
    ),
    "sweep": Command(
        lambda ws: ["sweep", _sweep_spec(ws), "--out", str(ws.root / "sweep-out"), "--local"],
        {
            "#1": BAD_SCENARIO,
            "--out": BAD_DIR_OUTPUT,  # beside the spec is fine: no name collides
            "--workers": bad_int(1, 4096),
            "--scheduler": st.sampled_from(["127.0.0.1:8786", "http://x", "", "tcp"]),
        },
    ),
    "bench": Command(
        lambda ws: ["bench", "sim", "--drones", "10", "--duration-s", "1"],
        {
            "--drones": bad_int(1, 10_000),
            "--duration-s": bad_float(0.1, 3600.0),
            "--allocation": bad_choice({"auto", "protocol", "direct"}),
        },
    ),
    "reproduce": Command(
        lambda ws: ["reproduce", "shapes", "--out", str(ws.root / "shapes-out")],
        {"--out": BAD_DIR_OUTPUT},
    ),
    "reproduce-flight": Command(
        lambda ws: ["reproduce", "flight", "--out", str(ws.root / "flight-out")],
        {"--out": BAD_DIR_OUTPUT},
    ),
    "reproduce-allocation": Command(
        lambda ws: ["reproduce", "allocation", "--out", str(ws.root / "alloc-out")],
        {"--out": BAD_DIR_OUTPUT, "--runs": bad_int(1, 10_000)},
    ),
    "reproduce-endurance": Command(
        lambda ws: ["reproduce", "endurance", "--out", str(ws.root / "endurance-out")],
        {
            "--out": BAD_DIR_OUTPUT,
            "--duration-s": bad_float(60.0, 4 * 3600.0),
            "--slots": bad_int(2, 200),
            "--spares": bad_int(0, 200),
            "--seed": bad_int(0, MAX_SEED),
        },
    ),
    "reproduce-experiments": Command(
        lambda ws: ["reproduce", "experiments", "--out", str(ws.root / "exp-out")],
        {"--out": BAD_DIR_OUTPUT},
    ),
    "fleet-scenario": Command(
        lambda ws: ["fleet", "--scenario", str(ws.scenario)],
        {
            "--scenario": BAD_SCENARIO,
            "--workdir": BAD_DIR_OUTPUT,
            "--key-file": BAD_KEY_FILE,
            "--group": BAD_GROUP,
        },
    ),
    "station": Command(
        lambda ws: [
            "station",
            "--mission",
            str(ws.mission),
            "--key-file",
            str(ws.key),
            "--http",
            "127.0.0.1:0",
        ],
        {
            "--mission": BAD_MISSION,
            "--key-file": BAD_KEY_FILE,
            "--group": BAD_GROUP,
            "--ttl": bad_int(0, 255),
            "--http": BAD_HOSTPORT,
            "--tile-url": st.sampled_from(["ftp://x/{z}", "tiles", "file:///x"]),
            "--ground-alt-m": bad_float(-1000.0, 20_000.0),
            "--record": BAD_DIR_OUTPUT,
            "--duration-s": bad_float(0.0, 86_400.0, low_open=True),
        },
    ),
    "keygen": Command(
        lambda ws: ["keygen", "-o", str(ws.root / "new.key")],
        {"-o": BAD_FILE_OUTPUT | st.just(lambda ws: str(ws.key))},
    ),
    "agent": Command(
        _agent_base,
        {
            "--mission": BAD_MISSION,
            "--mavlink": BAD_URL,
            "--baud": bad_int(1200, 4_000_000),
            "--mavlink-sysid": bad_int(1, 255),
            "--group": BAD_GROUP,
            "--ttl": bad_int(0, 255),
            "--key-file": BAD_KEY_FILE,
            "--mavlink-key-file": BAD_KEY_FILE,
            "--log": BAD_FILE_OUTPUT | st.just(lambda ws: str(ws.mission)),
            "--status-file": BAD_FILE_OUTPUT | st.just(lambda ws: str(ws.key)),
            "--protocol": bad_choice({"gossip-rank", "paper-static", "paper-dynamic"}),
            "--on-exit": bad_choice({"land", "rtl"}),
            "--takeoff-m": bad_float(1.0, 120.0),
            "--control-hz": bad_float(10.0, 50.0),
            "--state-hz": bad_float(5.0, 50.0),
            "--seed": bad_int(0, MAX_SEED),
            "--follow-at-s": bad_float(0.0, 86_400.0),
            "--follow-rate-deg-s": bad_float(-90.0, 90.0),
            "--obstacle": st.sampled_from(["", "1,2,3", "1,2,3,nan", "a,b,c,d", "0,0,0,-1"]),
            "--reserve-pct": bad_float(0.0, 99.0),
            # (at or below the default 25 % reserve: it would never hand over)
            "--swap-pct": bad_float(0.0, 100.0) | st.sampled_from(["10", "25"]),
        },
    ),
    "vehicle-sim": Command(
        lambda ws: ["vehicle-sim", "--duration-s", "1"],
        {
            "--autopilot": bad_choice({"ardupilot", "px4"}),
            "--home": BAD_POSITION,
            "--target": BAD_HOSTPORT,
            "--bind": BAD_HOSTPORT,
            "--sysid": bad_int(1, 255),
            "--mavlink-key-file": BAD_KEY_FILE,
            "--seed": bad_int(0, MAX_SEED),
            "--duration-s": bad_float(0.0, 86_400.0, low_open=True),
            "--status-file": BAD_FILE_OUTPUT,
            "--air": BAD_AIR,
            "--wind": st.sampled_from(["", "1", "1,2,3", "nan,0", "x,y"]),
            "--gust-std-ms": bad_float(0.0, 20.0),
            "--gust-tau-s": bad_float(0.0, None, low_open=True),
            "--gps-noise-m": bad_float(0.0, 50.0),
            "--gps-bias-m": bad_float(0.0, 50.0),
            "--gps-dropout-rate-hz": bad_float(0.0, 10.0),
            "--gps-dropout-s": bad_float(0.0, 3600.0, low_open=True),
            "--battery-wh": bad_float(0.0, 100_000.0, low_open=True),
            "--battery-pct": bad_float(0.0, 100.0),
            "--battery-failsafe-pct": bad_float(0.0, 100.0),
            "--position-fault": bad_choice({"none", "stop", "garbage"}),
            "--position-fault-at-s": bad_float(0.0, 86_400.0),
        },
    ),
    "fleet": Command(
        lambda ws: ["fleet", "--mission", str(ws.mission), "--drones", "2"],
        {
            "--mission": BAD_MISSION,
            "--drones": bad_int(1, 64),
            "--duration-s": bad_float(0.0, 3600.0, low_open=True),
            "--group": BAD_GROUP,
            "--key-file": BAD_KEY_FILE,
            "--autopilot": bad_choice({"ardupilot", "px4"}),
            "--flight-height-m": bad_float(2.0, 500.0),
            "--workdir": BAD_DIR_OUTPUT,
        },
    ),
}


def _apply(ws: Workspace, base: list[str], option: str, value: Value) -> list[str]:
    text = value(ws) if callable(value) else value
    argv = list(base)
    if option.startswith("#"):
        argv[int(option[1:])] = text
        return argv
    if option in argv:
        i = argv.index(option)
        del argv[i : i + 2]
    if option.startswith("--"):
        return [*argv, f"{option}={text}"]
    return [*argv, option, text]


def _mutation(name: str) -> Any:
    cmd = COMMANDS[name]
    return st.sampled_from(sorted(cmd.bad)).flatmap(
        lambda opt: cmd.bad[opt].map(lambda v: (opt, v))
    )


@pytest.mark.parametrize("name", sorted(COMMANDS))
@settings(max_examples=30, deadline=None)
@given(data=st.data())
def test_fuzz_one_bad_value(name: str, data: st.DataObject) -> None:
    option, value = data.draw(_mutation(name), label="option, value")
    with workspace() as ws:
        argv = _apply(ws, COMMANDS[name].base(ws), option, value)
        before = snapshot(ws.root)
        with no_work():
            try:
                r = run(*argv)
            except Accepted as exc:
                pytest.fail(f"accepted {argv}: reached {exc}")
        assert_one_line_error(r)
        assert r.out == "", r.out
        assert snapshot(ws.root) == before, argv


def test_every_command_is_fuzzed() -> None:
    """A new command must be added to COMMANDS."""
    from encircle.cli import cli, reproduce

    fuzzed = {
        n.split("-")[0] if n.startswith(("design", "reproduce", "fleet")) else n for n in COMMANDS
    }
    assert set(cli.commands) == fuzzed
    subs = {n.removeprefix("reproduce-") for n in COMMANDS if n.startswith("reproduce-")}
    assert set(reproduce.commands) == subs | {"shapes"}

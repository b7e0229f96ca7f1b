"""Inputs at the edge (issue items 5, 9-13): bounds, size caps, links, exit statuses.

Every refusal: exit 2, one line on stderr, no traceback, no file changed.
"""

from __future__ import annotations

import subprocess
import sys
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from cli_edge import Workspace, assert_one_line_error, run, snapshot

from encircle.exit_status import ExitStatus

MAV = "udpin:127.0.0.1:14550"


def agent_args(ws: Workspace, *extra: str) -> list[str]:
    base = ["agent", "--mission", str(ws.mission), "--mavlink", MAV, "--key-file", str(ws.key)]
    return [*base, *extra]


def refused(ws: Workspace, args: list[str], match: str = "") -> str:
    before = snapshot(ws.root)
    r = run(*args)
    assert_one_line_error(r)
    assert match in r.err, r.err
    assert snapshot(ws.root) == before
    return r.err


def write(ws: Workspace, name: str, text: str) -> str:
    p = ws.root / name
    p.write_text(text)
    return str(p)


# ------------------------------------------------------------------- item 9: tracebacks


@pytest.mark.parametrize(
    ("args", "match"),
    [
        (["allocate", "--drones", "3", "--seed", "-1"], "--seed"),
        (["vehicle-sim", "--seed", "-1"], "--seed"),
        (["vehicle-sim", "--home", "0,0,-1e9"], "altitude"),
        (["vehicle-sim", "--home", "91,0,0"], "latitude"),
        (["vehicle-sim", "--target", "127.0.0.1:99999"], "port"),
    ],
)
def test_bad_values_one_line(ws: Workspace, args: list[str], match: str) -> None:
    refused(ws, args, match)


@pytest.mark.parametrize(
    ("url", "match"),
    [
        ("udpin:127.0.0.1:99999", "port 99999"),
        ("tcp:127.0.0.1:0", "port 0"),
        ("udpout:nohost", "HOST:PORT"),
        ("nosuch:1.2.3.4:5", "unknown connection type"),
        ("/dev/ttyX", "no such serial device"),
        ("/dev/ttyX,57600", "no such serial device"),
        ("/etc/hostname", "not a serial"),
    ],
)
def test_agent_link_refused_before_connecting(ws: Workspace, url: str, match: str) -> None:
    args = agent_args(ws)
    args[args.index(MAV)] = url
    refused(ws, args, match)


def test_pyserial_is_installed() -> None:
    import importlib.util

    assert importlib.util.find_spec("serial") is not None


def test_agent_unknown_protocol_refused(ws: Workspace) -> None:
    refused(ws, agent_args(ws, "--protocol", "nosuch"), "unknown protocol 'nosuch'")


def test_deeply_nested_geojson(ws: Workspace) -> None:
    deep = write(ws, "deep.geojson", "[" * 100_000)
    refused(ws, ["design", "--polygon", deep], "nested too deeply")


@pytest.mark.parametrize("what", ["scenario", "mission", "sweep"])
def test_deeply_nested_toml_is_refused_before_parsing(ws: Workspace, what: str) -> None:
    """A TOML file nested 10⁵ deep is refused by its nesting, not at Python's recursion
    limit (where the interpreter's clean-up could print more lines beside the error)."""
    deep = write(ws, f"deep-{what}.toml", "a = " + "[" * 100_000)
    args = {
        "scenario": ["simulate", deep, "--json"],
        "mission": [*agent_args(ws)[:1], "--mission", deep, *agent_args(ws)[3:]],
        "sweep": ["sweep", deep, "--out", str(ws.root / "sweep-out")],
    }[what]
    refused(ws, args, "nested too deeply (more than 64 levels")


# ---------------------------------------------------------------- item 10: size caps


@pytest.mark.parametrize(
    "args",
    [
        ["targets", "/dev/zero", "--drones", "3"],
        ["simulate", "/dev/zero"],
        ["design", "--samples", "/dev/zero"],
        ["design", "--polygon", "/dev/urandom"],
        ["agent", "--mission", "@M", "--mavlink", MAV, "--key-file", "/dev/zero"],
        ["agent", "--mission", "/dev/zero", "--mavlink", MAV, "--key-file", "@K"],
        ["vehicle-sim", "--mavlink-key-file", "/dev/zero"],
    ],
)
def test_inputs_are_read_with_a_size_cap(ws: Workspace, args: list[str]) -> None:
    subst = {"@M": str(ws.mission), "@K": str(ws.key)}
    refused(ws, [subst.get(a, a) for a in args], "too large")


# ------------------------------------------------------------------- item 11: bounds


@pytest.mark.parametrize(
    ("args", "match"),
    [
        (["allocate", "--drones", "100000"], "--drones"),
        (["allocate", "--drones", "3", "--runs", "1000000000"], "--runs"),
        (["allocate", "--drones", "3", "--partition-s", "1e9"], "--partition-s"),
        (["allocate", "--drones", "3", "--joins", "1000000"], "--joins"),
        (["design", "--shape", "circle", "--samples-count", "1000000000"], "--samples-count"),
        (["targets", "@M", "--drones", "100000000"], "--drones"),
        (["bench", "sim", "--drones", "100000"], "--drones"),
        (["bench", "sim", "--control-hz", "5"], "--control-hz"),
    ],
)
def test_sizes_bounded(ws: Workspace, args: list[str], match: str) -> None:
    refused(ws, [str(ws.mission) if a == "@M" else a for a in args], match)


@pytest.mark.parametrize(
    ("extra", "match"),
    [
        ("[fleet]\ndrones = 100000\n", "drones"),
        ("[run]\ndt_s = 1e-9\n", "dt_s"),
        ("[run]\nduration_s = 86400.0\ndt_s = 0.001\n", "steps"),
        ("[fleet]\ndrones = 5000\n[run]\nduration_s = 3600.0\n", "trajectory rows"),
        ("[shape]\nscale_m = 1e300\n", "scale_m"),
        ("[shape]\nrotation_deg = 1e20\n", "rotation_deg"),
        ("[reference]\nalt_m = 1e20\n", "alt_m"),
    ],
)
def test_scenario_fields_bounded(ws: Workspace, extra: str, match: str) -> None:
    path = write(ws, "bad.toml", extra)
    refused(ws, ["simulate", path, "--out", str(ws.root / "o")], match)


# ------------------------------------------------------------ item 12: refused values


@pytest.mark.parametrize(
    ("args", "match"),
    [
        (["design", "--shape", "circle", "--scale", "1e308"], "--scale"),
        (["design", "--shape", "circle", "--scale", "nan"], "finite"),
        (["design", "--shape", "circle", "--rotation-deg", "inf"], "finite"),
        (["design", "--shape", "circle", "--reference", "0,0,1e20"], "altitude"),
        (["design", "--shape", "circle", "--param", "radius=nan"], "finite"),
        (["design", "--shape", "circle", "--tilt-axis", "1e300,0,0"], "--tilt-axis"),
        (["design", "--shape", "circle", "-o", ""], "empty"),
        (["vehicle-sim", "--duration-s", "nan"], "finite"),
        (["vehicle-sim", "--duration-s", "-1"], "--duration-s"),
        (["allocate", "--drones", "3", "--partition-s", "inf"], "finite"),
        (["fleet", "--mission", "@M", "--drones", "2", "--duration-s", "inf"], "finite"),
        (["fleet", "--mission", "@M", "--drones", "2", "--flight-height-m", "1e9"], "height"),
    ],
)
def test_values_refused(ws: Workspace, args: list[str], match: str) -> None:
    refused(ws, [str(ws.mission) if a == "@M" else a for a in args], match)


@pytest.mark.parametrize(
    ("option", "value"),
    [
        ("--control-hz", "inf"),
        ("--control-hz", "5"),
        ("--state-hz", "1e9"),
        ("--takeoff-m", "nan"),
        ("--takeoff-m", "-3"),
        ("--baud", "0"),
        ("--seed", "-1"),
    ],
)
def test_agent_values_refused(ws: Workspace, option: str, value: str) -> None:
    refused(ws, agent_args(ws, option, value), option)


def test_mission_with_a_huge_scale_refused(ws: Workspace) -> None:
    text = ws.mission.read_text().replace("scale = 10.0", "scale = 1e300")
    assert "1e300" in text
    refused(ws, ["targets", write(ws, "huge.toml", text), "--drones", "3"], "pose.scale")


def test_mission_with_an_absurd_altitude_refused(ws: Workspace) -> None:
    text = ws.mission.read_text().replace("alt_m = 0.0", "alt_m = 1e20")
    assert "1e20" in text
    refused(ws, ["targets", write(ws, "alt.toml", text), "--drones", "3"], "alt_m")


def test_csv_row_with_three_columns_refused(ws: Workspace) -> None:
    bad = write(ws, "three.csv", "beta_deg,distance_m\n0,1,3\n90,1\n180,1\n270,1\n")
    refused(ws, ["design", "--samples", bad], "column")


def test_csv_absurd_bearing_refused(ws: Workspace) -> None:
    bad = write(ws, "far.csv", "beta_deg,distance_m\n1e20,1\n90,1\n180,1\n270,1\n")
    refused(ws, ["design", "--samples", bad], "beta_deg")


def test_help_states_ranges_and_exit_statuses() -> None:
    for cmd, needles in (
        (["agent"], ["10.0<=x<=50.0", "Exit status:", "1   start-up failed", "a failsafe"]),
        (["fleet"], ["1<=x<=64", "Exit status:"]),
        (["allocate"], ["1<=x<=1000", "0.0<=x<=600.0"]),
        (["vehicle-sim"], ["0<x<=86400", "Exit status:"]),
        (["design"], ["0<x<=50000", "3<=x<=1000000"]),
    ):
        r = run(*cmd, "--help")
        assert r.code == 0
        flat = " ".join(r.out.split())
        for needle in needles:
            assert " ".join(needle.split()) in flat, (cmd, needle)


# ------------------------------------------------------------ item 5: exit statuses


@pytest.mark.parametrize("status", [0, 1, 3])
def test_agent_exit_status_is_returned(
    ws: Workspace, monkeypatch: pytest.MonkeyPatch, status: int
) -> None:
    seen: list[Any] = []

    def fake_run_agent(cfg: Any) -> int:
        seen.append(cfg)
        return status

    monkeypatch.setattr("encircle.runtime.agent.run_agent", fake_run_agent)
    r = run(*agent_args(ws, "--log", str(ws.root / "agent.jsonl")))
    assert r.code == status and len(seen) == 1
    assert "connecting to udpin:127.0.0.1:14550" in r.err  # the start-up progress line


def test_exit_status_values() -> None:
    assert [int(s) for s in ExitStatus] == [0, 1, 2, 130]


def test_fleet_failure_keeps_and_names_its_logs(
    ws: Workspace, monkeypatch: pytest.MonkeyPatch
) -> None:
    from encircle.runtime.fleet import FleetError

    dirs: list[Path] = []

    class FailingFleet:
        def __init__(self, cfg: Any) -> None:
            dirs.append(Path(cfg.workdir))

        def __enter__(self) -> FailingFleet:
            return self

        def __exit__(self, *exc: object) -> None:
            return None

        def observe(self, *a: object, **k: object) -> None:
            raise FleetError("vehicle-sim 0 exited with 1; see sim-0.log")

    monkeypatch.setattr("encircle.runtime.fleet.Fleet", FailingFleet)
    r = run("fleet", "--mission", str(ws.mission), "--drones", "2")
    assert r.code == 1 and r.err.count("\n") == 1
    assert f"logs kept in {dirs[0]}" in r.err and dirs[0].is_dir()
    dirs[0].rmdir()


def test_numpy_warnings_never_reach_stderr() -> None:
    from encircle.cli import _quiet_numpy

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with _quiet_numpy():
            assert np.isinf(np.float64(1.0) / np.float64(0.0))
            assert np.isnan(np.log(np.array([-1.0])))[0]


# ------------------------------------------------------------ real processes


@pytest.mark.parametrize(
    "args",
    [
        ["design", "--shape", "circle", "-o", "/dev/full"],
        ["agent", "--mission", "@M", "--mavlink", "/dev/ttyX", "--key-file", "@K"],
        ["allocate", "--drones", "3", "--seed", "-1"],
    ],
)
def test_subprocess_one_line_exit_2(ws: Workspace, args: list[str]) -> None:
    if "/dev/full" in args and not Path("/dev/full").exists():
        pytest.skip("no /dev/full")
    subst = {"@M": str(ws.mission), "@K": str(ws.key)}
    proc = subprocess.run(
        [sys.executable, "-m", "encircle", *[subst.get(a, a) for a in args]],
        capture_output=True,
        text=True,
        check=False,
        timeout=60,
    )
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.count("\n") == 1 and proc.stderr.startswith("encircle: error: ")


def test_startup_progress_lines(tmp_path: Path) -> None:
    """The 90 s GPS-fix wait is not silent: a line every 10 s, then the fix."""
    from encircle.cli.runtime import _StartupProgress

    log = tmp_path / "agent.jsonl"
    log.write_text('{"event": "old"}\n')
    now = [0.0]
    lines: list[str] = []
    p = _StartupProgress(log, lines.append, every_s=10.0, clock=lambda: now[0])
    with log.open("a") as fh:
        fh.write('{"t": 1, "event": "start"}\n')
        fh.flush()
        now[0] = 2.0
        p.poll()
        assert lines == []
        fh.write('{"t": 2, "event": "autopilot"}\n{"t": 3, "ev')  # a line being written
        fh.flush()
        p.poll()
        assert lines == ["encircle agent: autopilot found after 2 s"]
        for t in (5.0, 12.5, 13.0, 22.5):
            now[0] = t
            p.poll()
        assert lines[1:] == [
            "encircle agent: waiting for a GPS fix (10 s)",
            "encircle agent: waiting for a GPS fix (20 s)",
        ]
        fh.write('ent": "fix"}\n')
        fh.flush()
        now[0] = 30.0
        p.poll()
        assert lines[-1] == "encircle agent: GPS fix after 28 s" and p.done
        now[0] = 60.0
        p.poll()
        assert len(lines) == 4

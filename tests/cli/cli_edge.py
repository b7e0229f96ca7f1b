"""Shared pieces of the CLI edge tests: a workspace of valid input files, a runner that
captures stdout/stderr without pytest fixtures (so hypothesis can call it), snapshots."""

from __future__ import annotations

import contextlib
import io
import os
import stat
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

from encircle.cli import main

SCENARIO = """
[shape]
kind = "circle"
harmonics = 8
scale_m = 10.0
[fleet]
drones = 3
spacing_m = 3.0
ground_below_m = 5.0
[run]
duration_s = 2.0
seed = 3
"""

CSV = "beta_deg,distance_m\n0,1\n90,1.2\n180,1\n270,1.2\n"
POLYGON = '{"north_m": [-5, -5, 5, 5], "east_m": [-5, 5, 5, -5]}'


@dataclass
class Result:
    code: int
    out: str
    err: str


def run(*args: str) -> Result:
    """``encircle ARGS`` in-process; returns the exit status and the captured streams."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main(list(args))
    return Result(code, out.getvalue(), err.getvalue())


def assert_one_line_error(r: Result) -> None:
    """Exit 2, exactly one line on stderr in the CLI's format, no traceback."""
    assert r.code == 2, (r.code, r.err)
    assert r.err.count("\n") == 1 and r.err.startswith("encircle: error: "), r.err
    assert "Traceback" not in r.err


def snapshot(root: Path) -> dict[str, bytes | str]:
    """Every entry under ``root``: file bytes, or a marker for directories and others."""
    snap: dict[str, bytes | str] = {}
    for dirpath, dirnames, filenames in os.walk(root):
        for name in dirnames + filenames:
            p = Path(dirpath) / name
            mode = p.lstat().st_mode
            key = str(p.relative_to(root))
            if stat.S_ISREG(mode):
                snap[key] = p.read_bytes()
            else:
                snap[key] = f"<{stat.S_IFMT(mode):o}>"
    return snap


@dataclass
class Workspace:
    """A directory holding one valid file of every kind the commands read."""

    root: Path
    mission: Path
    key: Path
    scenario: Path
    csv: Path
    polygon: Path
    subdir: Path


_MISSION_CACHE: list[bytes] = []


def mission_bytes() -> bytes:
    """A valid mission (designed once per session)."""
    if not _MISSION_CACHE:
        import tempfile

        with tempfile.TemporaryDirectory() as d:
            path = Path(d) / "m.toml"
            r = run(
                "design", "--shape", "circle", "--scale", "10", "--harmonics", "4", "-o", str(path)
            )
            assert r.code == 0, r.err
            _MISSION_CACHE.append(path.read_bytes())
    return _MISSION_CACHE[0]


def make_workspace(root: Path) -> Workspace:
    """Fill ``root`` with valid inputs (the key file with mode 0600)."""
    mission = root / "mission.toml"
    mission.write_bytes(mission_bytes())
    key = root / "fleet.key"
    key.write_text("# test key\n" + "ab" * 32 + "\n")
    key.chmod(0o600)
    scenario = root / "scenario.toml"
    scenario.write_text(SCENARIO)
    csv = root / "samples.csv"
    csv.write_text(CSV)
    polygon = root / "square.json"
    polygon.write_text(POLYGON)
    subdir = root / "existing-dir"
    subdir.mkdir()
    (subdir / "keep.txt").write_text("keep me\n")
    return Workspace(root, mission, key, scenario, csv, polygon, subdir)


@contextlib.contextmanager
def workspace() -> Iterator[Workspace]:
    """A fresh workspace in a temporary directory (for hypothesis examples)."""
    import tempfile

    with tempfile.TemporaryDirectory(prefix="encircle-fuzz-") as d:
        yield make_workspace(Path(d))

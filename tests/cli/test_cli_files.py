"""Files at the edge (issue items 6-8, 13): devices, inputs as outputs, unwritable outputs.

Each case: exit 2, one line, no traceback, every pre-existing file byte-identical.
"""

from __future__ import annotations

import os
import stat
import threading
from pathlib import Path

import pytest
from cli_edge import Workspace, assert_one_line_error, run, snapshot

from encircle._io import (
    FileCheckError,
    Output,
    atomic_output_path,
    atomic_write_bytes,
    check_outputs,
    read_input_bytes,
    staged_output_dir,
)

ROOT = os.geteuid() == 0


def refused(ws: Workspace, *args: str, match: str = "") -> str:
    before = snapshot(ws.root)
    r = run(*args)
    assert_one_line_error(r)
    assert match in r.err, r.err
    assert snapshot(ws.root) == before
    return r.err


# ------------------------------------------------------------------ devices (item 6)


def test_design_to_dev_null_streams_and_keeps_the_device(ws: Workspace) -> None:
    r = run("design", "--shape", "circle", "--harmonics", "4", "-o", "/dev/null")
    assert r.code == 0, r.err
    assert stat.S_ISCHR(os.stat("/dev/null").st_mode)


def test_design_to_dev_full_is_one_line_and_keeps_the_device(ws: Workspace) -> None:
    if not Path("/dev/full").exists():
        pytest.skip("no /dev/full")
    err = refused(ws, "design", "--shape", "circle", "-o", "/dev/full", match="/dev/full")
    assert "No space left" in err
    assert stat.S_ISCHR(os.stat("/dev/full").st_mode)


def test_fifo_output_is_written_as_a_stream(tmp_path: Path) -> None:
    fifo = tmp_path / "pipe"
    os.mkfifo(fifo)
    got: list[bytes] = []

    def reader() -> None:
        with open(fifo, "rb") as fh:
            got.append(fh.read())

    t = threading.Thread(target=reader)
    t.start()
    atomic_write_bytes(fifo, b"hello")
    t.join(timeout=10)
    assert got == [b"hello"] and stat.S_ISFIFO(fifo.lstat().st_mode)


def test_atomic_output_path_streams_into_a_device() -> None:
    with atomic_output_path("/dev/null") as tmp:
        tmp.write_bytes(b"png")
    assert stat.S_ISCHR(os.stat("/dev/null").st_mode) and not tmp.exists()


def test_writers_refuse_to_replace_a_directory(tmp_path: Path) -> None:
    (tmp_path / "d").mkdir()
    with pytest.raises(FileCheckError, match="directory"):
        atomic_write_bytes(tmp_path / "d", b"x")
    (tmp_path / "out").mkdir()
    (tmp_path / "out" / "a.txt").mkdir()
    with (
        pytest.raises(FileCheckError, match=r"not a directory|device"),
        staged_output_dir(tmp_path / "f") as stage,
    ):
        (tmp_path / "f").write_text("file")
        (stage / "a.txt").write_text("x")
    assert (tmp_path / "f").read_text() == "file"


# ------------------------------------------------------------ inputs as outputs (item 7)


def test_design_output_is_the_samples_input(ws: Workspace) -> None:
    refused(ws, "design", "--samples", str(ws.csv), "-o", str(ws.csv), match="overwrite the input")


def test_design_plot_is_the_samples_input(ws: Workspace) -> None:
    refused(ws, "design", "--samples", str(ws.csv), "--plot", str(ws.csv), match="input")


def test_design_input_through_a_symlink(ws: Workspace) -> None:
    link = ws.root / "link.csv"
    link.symlink_to(ws.csv)
    refused(ws, "design", "--samples", str(ws.csv), "-o", str(link), match="input")


def test_design_input_through_a_hard_link(ws: Workspace) -> None:
    hard = ws.root / "hard.csv"
    os.link(ws.csv, hard)
    refused(ws, "design", "--samples", str(hard), "-o", str(ws.csv), match="input")


def test_design_two_outputs_the_same_file(ws: Workspace) -> None:
    same = str(ws.root / "same.png")
    refused(ws, "design", "--shape", "circle", "-o", same, "--plot", same, match="same file")


def test_simulate_never_rewrites_its_scenario(ws: Workspace) -> None:
    refused(ws, "simulate", str(ws.scenario), "--out", str(ws.root), match="scenario.toml")


def test_agent_status_file_is_the_mission(ws: Workspace) -> None:
    refused(
        ws,
        "agent",
        "--mission",
        str(ws.mission),
        "--mavlink",
        "udpin:127.0.0.1:14550",
        "--key-file",
        str(ws.key),
        "--status-file",
        str(ws.mission),
        match="input",
    )


def test_agent_log_is_the_key_file(ws: Workspace) -> None:
    refused(
        ws,
        "agent",
        "--mission",
        str(ws.mission),
        "--mavlink",
        "udpin:127.0.0.1:14550",
        "--key-file",
        str(ws.key),
        "--log",
        str(ws.key),
        match="input",
    )


# ------------------------------------------------------------- unwritable outputs (item 8)


@pytest.mark.parametrize(
    "args",
    [
        ["design", "--shape", "circle", "-o", "@DIR"],
        ["design", "--shape", "circle", "-o", "/proc/encircle-test.toml"],
        ["design", "--shape", "circle", "--plot", "/proc/p.png"],
        ["design", "--shape", "circle", "-o", ""],
        ["design", "--shape", "circle", "-o", "-"],
        ["keygen", "-o", "@DIR"],
        ["keygen", "-o", "/proc/k.key"],
        ["simulate", "@SCENARIO", "--out", "/proc/sim"],
        ["simulate", "@SCENARIO", "--out", "@MISSION"],
        ["demo", "--out", "@MISSION"],
        ["demo", "--out", "/proc/demo"],
        ["reproduce", "shapes", "--out", "@MISSION"],
        ["reproduce", "shapes", "--out", "/proc/shapes"],
        ["reproduce", "flight", "--out", "@MISSION"],
        ["reproduce", "allocation", "--out", "/proc/alloc"],
        ["fleet", "--mission", "@MISSION", "--drones", "2", "--workdir", "@MISSION"],
        ["fleet", "--mission", "@MISSION", "--drones", "2", "--workdir", "/proc/fleet"],
        ["vehicle-sim", "--status-file", "@DIR"],
        ["vehicle-sim", "--status-file", "/proc/s.json"],
    ],
)
def test_unwritable_output_refused_before_any_work(ws: Workspace, args: list[str]) -> None:
    subst = {"@DIR": str(ws.subdir), "@SCENARIO": str(ws.scenario), "@MISSION": str(ws.mission)}
    refused(ws, *[subst.get(a, a) for a in args])


@pytest.mark.parametrize("option", ["--log", "--status-file"])
def test_agent_unwritable_outputs(ws: Workspace, option: str) -> None:
    base = ["agent", "--mission", str(ws.mission), "--mavlink", "udpin:127.0.0.1:14550"]
    base += ["--key-file", str(ws.key)]
    refused(ws, *base, option, str(ws.subdir), match=option)
    refused(ws, *base, option, "/proc/agent.out", match=option)


@pytest.mark.skipif(ROOT, reason="root writes into read-only directories")
def test_read_only_directory_refused(ws: Workspace) -> None:
    ro = ws.root / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    try:
        refused(ws, "design", "--shape", "circle", "-o", str(ro / "m.toml"), match="cannot write")
        refused(ws, "keygen", "-o", str(ro / "k.key"), match="cannot write")
        refused(ws, "simulate", str(ws.scenario), "--out", str(ro / "o"), match="cannot write")
    finally:
        ro.chmod(0o755)


def test_missing_parent_directories_are_created_and_reported(ws: Workspace) -> None:
    target = ws.root / "new" / "deeper" / "m.toml"
    r = run("design", "--shape", "circle", "--harmonics", "4", "-o", str(target))
    assert r.code == 0 and target.is_file()
    assert f"encircle: created directory {ws.root / 'new'}" in r.err
    assert f"encircle: created directory {ws.root / 'new' / 'deeper'}" in r.err


def test_missing_parents_not_created_when_the_command_fails(ws: Workspace) -> None:
    target = ws.root / "new" / "m.toml"
    r = run("design", "--shape", "nosuch", "-o", str(target))
    assert_one_line_error(r)
    assert not (ws.root / "new").exists()


def test_parent_that_is_a_file_refused(ws: Workspace) -> None:
    refused(
        ws, "design", "--shape", "circle", "-o", str(ws.mission / "m.toml"), match="Not a directory"
    )


# ---------------------------------------------------------------- library-level checks


def test_check_outputs_rules(tmp_path: Path) -> None:
    (tmp_path / "in.csv").write_text("x")
    check_outputs([Output("-o", tmp_path / "a.toml"), Output("--plot", None)])
    check_outputs([Output("-o", "/dev/null"), Output("--plot", "/dev/null")])  # streams
    with pytest.raises(FileCheckError, match="same file"):
        check_outputs([Output("-o", tmp_path / "a"), Output("--plot", tmp_path / "." / "a")])
    with pytest.raises(FileCheckError, match="overwrite the input"):
        check_outputs(
            [Output("--out", tmp_path, "dir", ("in.csv",))], [("--samples", tmp_path / "in.csv")]
        )


def test_read_input_caps_size(tmp_path: Path) -> None:
    big = tmp_path / "big"
    big.write_bytes(b"x" * 101)
    with pytest.raises(FileCheckError, match="too large"):
        read_input_bytes(big, "thing", limit=100)
    with pytest.raises(FileCheckError, match="too large"):
        read_input_bytes("/dev/zero", "thing", limit=100)
    with pytest.raises(FileCheckError, match="directory"):
        read_input_bytes(tmp_path, "thing")
    assert read_input_bytes(big, "thing", limit=101) == b"x" * 101

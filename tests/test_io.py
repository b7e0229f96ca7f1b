"""Atomic output helpers leave nothing half-written."""

from __future__ import annotations

import json
import os
import tomllib
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from encircle._io import (
    atomic_output_path,
    atomic_write_text,
    nested_too_deeply,
    staged_output_dir,
)
from encircle.limits import MAX_NESTING


def test_atomic_write_text_replaces(tmp_path: Path) -> None:
    p = tmp_path / "a" / "b.txt"
    atomic_write_text(p, "one")
    atomic_write_text(p, "two", mode=0o600)
    assert p.read_text() == "two"
    assert (p.stat().st_mode & 0o777) == 0o600
    assert sorted(x.name for x in p.parent.iterdir()) == ["b.txt"]


def test_outputs_get_ordinary_permissions(tmp_path: Path) -> None:
    umask = os.umask(0o022)
    try:
        atomic_write_text(tmp_path / "a.txt", "x")
        with atomic_output_path(tmp_path / "b.png") as tmp:
            tmp.write_bytes(b"png")
    finally:
        os.umask(umask)
    for name in ("a.txt", "b.png"):
        assert ((tmp_path / name).stat().st_mode & 0o777) == 0o644


def test_atomic_output_path_failure_leaves_nothing(tmp_path: Path) -> None:
    p = tmp_path / "plot.png"
    with pytest.raises(RuntimeError), atomic_output_path(p) as tmp:
        tmp.write_bytes(b"partial")
        raise RuntimeError("boom")
    assert list(tmp_path.iterdir()) == []


def test_staged_output_dir_commits_on_success_only(tmp_path: Path) -> None:
    out = tmp_path / "out"
    with pytest.raises(RuntimeError), staged_output_dir(out) as stage:
        (stage / "x.json").write_text("{}")
        raise RuntimeError("boom")
    assert not out.exists()
    assert list(tmp_path.iterdir()) == []
    with staged_output_dir(out) as stage:
        (stage / "sub").mkdir()
        (stage / "sub" / "y.txt").write_text("y")
        (stage / "x.json").write_text("{}")
    assert (out / "x.json").read_text() == "{}"
    assert (out / "sub" / "y.txt").read_text() == "y"
    assert [p.name for p in tmp_path.iterdir()] == ["out"]


@settings(max_examples=60, deadline=None)
@given(
    depth=st.integers(0, 2 * MAX_NESTING),
    noise=st.text(alphabet='[]{}"\\#x ', max_size=40),
)
def test_nesting_is_counted_outside_strings(depth: int, noise: str) -> None:
    """JSON and TOML nested ``depth`` deep, with brackets, quotes and a comment sign in a
    string: refused exactly when deeper than the limit, whatever the string holds."""
    value = json.dumps(noise)  # a JSON string; also a TOML basic string
    doc = "[" * depth + value + "]" * depth
    assert nested_too_deeply(doc, "json") == (depth > MAX_NESTING)
    assert json.loads(doc) is not None  # (parsable at these depths)
    toml = f"a = {doc}\n# {'[' * 200}\nb = '''{'{' * 100}'''\n"
    assert nested_too_deeply(toml, "toml") == (depth > MAX_NESTING)
    if depth:  # a TOML array holds values: its parse agrees
        tomllib.loads(toml)


def test_nesting_check_is_quick_on_large_flat_files() -> None:
    ring = [[1e-5 * i, 45.0 + 1e-5 * i] for i in range(20_000)]
    geojson = json.dumps({"type": "Polygon", "coordinates": [ring], "name": "[" * 100})
    assert not nested_too_deeply(geojson, "json")
    assert nested_too_deeply("[" * 1_000_000, "json")


DEEP = "[" * (MAX_NESTING + 6)


@pytest.mark.parametrize(
    ("toml", "deep"),
    [
        # multi-line strings: an escaped triple quote inside, closings of 4 and 5 quotes
        ('a = """x \\""" ' + DEEP + ' y"""\nb = 1\n', False),
        ('s = """"q" ' + DEEP + '""""  # "z\n', False),
        ("s = '''' " + DEEP + "'''' # 'z " + DEEP + "\n", False),
        ('s = """""x' + DEEP + '"""""\n', False),
        ("s = '''''x" + DEEP + "'''''\n", False),
        ('s = """x\\\\"""\nb = "' + DEEP + '"\n', False),
        # a string that would end early must not hide real nesting after it
        ('a = """x\\""" y"""\nb = ' + "[" * 10_000 + "]" * 10_000 + '\nc = """ z """\n', True),
    ],
)
def test_toml_strings_of_every_kind_hide_their_brackets(toml: str, deep: bool) -> None:
    if not deep:
        tomllib.loads(toml)  # valid TOML, as written
    assert nested_too_deeply(toml, "toml") == deep

"""Atomic output helpers leave nothing half-written."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from encircle._io import atomic_output_path, atomic_write_text, staged_output_dir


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

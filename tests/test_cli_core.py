"""The CLI's error policy: exit codes and one-line errors."""

from __future__ import annotations

import subprocess
import sys

import pytest

from encircle.cli import main


def test_help_exits_zero(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["--help"]) == 0
    assert "encircle" in capsys.readouterr().out


def test_unknown_command_is_one_line_exit_2(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["no-such-command"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1
    assert err.startswith("encircle: error:")


def test_console_script_runs_as_module() -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "encircle", "--version"], capture_output=True, text=True, check=False
    )
    assert proc.returncode == 0
    assert "encircle" in proc.stdout

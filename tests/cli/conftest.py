"""Fixtures of the CLI edge tests (helpers in cli_edge.py)."""

from __future__ import annotations

from pathlib import Path

import pytest
from cli_edge import Workspace, make_workspace


@pytest.fixture
def ws(tmp_path: Path) -> Workspace:
    """A directory of valid input files."""
    return make_workspace(tmp_path)

"""The paper's published numbers (transcribed from Sensors 2023, 23, 9553)."""

from __future__ import annotations

import json
from functools import cache
from importlib import resources
from typing import Any


@cache
def paper_results() -> dict[str, Any]:
    """Return the published tables and reported figures as a dict (read-only use)."""
    text = resources.files("encircle.data").joinpath("paper_results.json").read_text("utf-8")
    data: dict[str, Any] = json.loads(text)
    return data

"""Shared test configuration: headless plotting and a bounded hypothesis profile."""

from __future__ import annotations

import os

os.environ.setdefault("MPLBACKEND", "Agg")

from hypothesis import HealthCheck, settings

settings.register_profile(
    "default", max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow]
)
settings.register_profile("ci", max_examples=60, deadline=None, derandomize=True)
settings.load_profile("ci" if os.environ.get("CI") else "default")


def pytest_collection_modifyitems(config: object, items: list[object]) -> None:
    """The ``slow`` tests first (in their order, the rest after in theirs): with two
    workers the long end-to-end runs then overlap the many short tests instead of
    leaving one worker alone with them at the end."""
    items.sort(key=lambda item: item.get_closest_marker("slow") is None)  # type: ignore[attr-defined]

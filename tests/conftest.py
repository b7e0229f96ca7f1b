"""Shared test configuration: headless plotting and a bounded hypothesis profile."""

from __future__ import annotations

import os

os.environ.setdefault("MPLBACKEND", "Agg")

import pytest
from hypothesis import HealthCheck, settings

settings.register_profile(
    "default", max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow]
)
settings.register_profile("ci", max_examples=60, deadline=None, derandomize=True)
settings.load_profile("ci" if os.environ.get("CI") else "default")


def pytest_configure(config: pytest.Config) -> None:
    """With pytest-xdist (``-n``), hand the tests out one at a time (``--maxschedchunk
    1``) unless the command line says otherwise.

    xdist's ``load`` scheduler otherwise sends each worker a first chunk of a quarter of
    its share of consecutive tests (about 100 of 800 with two workers): the first worker
    got every ``slow`` test of the order below, ran them one after the other (about
    10 min) and the second worker, done with the rest after about 4 min, waited.  One at
    a time, each worker takes the next test when it is free, so the slow tests are
    shared out between the workers.
    """
    if hasattr(config.option, "maxschedchunk") and config.option.maxschedchunk is None:
        config.option.maxschedchunk = 1


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """The ``slow`` tests first (in their order, the rest after in theirs): with two
    workers taking one test at a time (see :func:`pytest_configure`), the long
    end-to-end runs then overlap the many short tests instead of leaving one worker alone
    with them at the end."""
    items.sort(key=lambda item: item.get_closest_marker("slow") is None)

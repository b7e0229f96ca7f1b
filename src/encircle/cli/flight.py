"""Commands of this area (registered on the top-level group by ``register``)."""

from __future__ import annotations

import click


def register(main: click.Group, reproduce: click.Group) -> None:
    """Add this module's commands to main and reproduce."""

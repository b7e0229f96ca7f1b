"""Helpers shared by the command modules: JSON output, progress bars, option parsing."""

from __future__ import annotations

import json
import math
import sys
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path
from typing import Any, TypeVar

import click
from tqdm import tqdm

from encircle._io import jsonable

T = TypeVar("T")
F = TypeVar("F", bound=Callable[..., Any])


def print_json(obj: Any) -> None:
    """Print ``obj`` as indented JSON on stdout (numpy values converted)."""
    click.echo(json.dumps(jsonable(obj), indent=2, allow_nan=False))


def progress(iterable: Iterable[T], *, total: int | None = None, desc: str = "") -> Iterator[T]:
    """A tqdm progress bar on stderr, shown only when stderr is a terminal."""
    yield from tqdm(
        iterable,
        total=total,
        desc=desc,
        file=sys.stderr,
        disable=not sys.stderr.isatty(),
        leave=False,
        dynamic_ncols=True,
    )


def out_dir_option(default: str) -> Callable[[F], F]:
    """The ``--out DIR`` option of commands that write a directory of outputs (as a
    ``Path`` named ``out_dir``, default ``default``)."""
    return click.option(
        "--out",
        "out_dir",
        type=click.Path(file_okay=False, path_type=Path),
        default=Path(default),
        show_default=True,
        help="Output directory.",
    )


def parse_floats(text: str, count: int, what: str) -> tuple[float, ...]:
    """Parse ``"a,b,c"`` into ``count`` finite floats or raise ``click.BadParameter``."""
    parts = [p.strip() for p in text.split(",")]
    if len(parts) != count:
        raise click.BadParameter(f"{what} needs {count} comma-separated numbers, got {text!r}")
    try:
        values = tuple(float(p) for p in parts)
    except ValueError:
        raise click.BadParameter(f"{what} must be numbers, got {text!r}") from None
    if not all(math.isfinite(v) for v in values):
        raise click.BadParameter(f"{what} must be finite, got {text!r}")
    return values

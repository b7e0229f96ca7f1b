"""The ``encircle`` command line: a thin layer that parses, calls the library, prints.

Each area of the package registers its commands from its own module (see
``_COMMAND_MODULES``); this module owns the top-level group, the ``reproduce`` group and
the error policy: success exits 0; bad input exits 2 with exactly one line on stderr
(``encircle: error: ...``) and no traceback; an interrupted run exits 130; a command
that ends otherwise returns its own status (``agent``: 1 for a start-up failure or a
failsafe end; see docs/runtime.md and :class:`encircle.exit_status.ExitStatus`).
"""

from __future__ import annotations

import contextlib
import importlib
import sys
import warnings
from collections.abc import Iterator, Sequence

import click

from encircle import __version__
from encircle.cli._common import CommandFailed
from encircle.errors import EncircleError

#: Modules that add commands; each defines ``register(main, reproduce)``.
_COMMAND_MODULES: tuple[str, ...] = (
    "encircle.cli.design",
    "encircle.cli.allocate",
    "encircle.cli.flight",
    "encircle.cli.runtime",
    "encircle.cli.station",
    "encircle.cli.sweep",
)

CONTEXT_SETTINGS = {"help_option_names": ["-h", "--help"], "max_content_width": 100}


@click.group(context_settings=CONTEXT_SETTINGS)
@click.version_option(__version__, prog_name="encircle")
def cli() -> None:
    """Decentralized drone fleets that surround any planar shape.

    Design a shape (Fourier descriptors of a polar signature around a reference point),
    let anonymous drones agree on evenly spaced bearing slots, simulate the flight, or fly
    it for real over MAVLink.  Every command takes --help; most take --json.
    """


@cli.group()
def reproduce() -> None:
    """Regenerate the paper's tables and figures beside its published numbers."""


for _name in _COMMAND_MODULES:
    importlib.import_module(_name).register(cli, reproduce)


def _fail(message: str, code: int = 2) -> int:
    line = " ".join(str(message).split())  # exactly one line
    click.echo(f"encircle: error: {line}", err=True)
    return code


@contextlib.contextmanager
def _quiet_numpy() -> Iterator[None]:
    """Keep numpy's floating-point warnings off the terminal while a command runs (the
    results are checked where it matters; a warning would be a multi-line message)."""
    import numpy as np

    with np.errstate(all="ignore"), warnings.catch_warnings():
        warnings.filterwarnings("ignore", category=RuntimeWarning, module=r"numpy(\..*)?")
        yield


def main(argv: Sequence[str] | None = None) -> int:
    """Run the CLI and return its exit status (the console-script entry point).

    The status is the command's own (``agent`` returns non-zero on a failsafe end or a
    start-up failure; see docs/runtime.md), 2 for bad input with one line on stderr,
    130 when interrupted, 0 only for a clean end.
    """
    from encircle._io import created_directories, reset_created

    args = list(sys.argv[1:] if argv is None else argv)
    reset_created()
    try:
        with _quiet_numpy():
            status = cli.main(args=args, prog_name="encircle", standalone_mode=False)
    except click.exceptions.Exit as exc:
        return int(exc.exit_code)
    except click.exceptions.Abort:
        return _fail("interrupted", 130)
    except CommandFailed as exc:
        return _fail(exc.format_message(), exc.status)
    except click.ClickException as exc:
        return _fail(exc.format_message(), 2 if exc.exit_code in (1, 2) else exc.exit_code)
    except EncircleError as exc:
        return _fail(str(exc))
    except KeyboardInterrupt:
        return _fail("interrupted", 130)
    except BrokenPipeError:
        return 0
    except RecursionError:
        return _fail("input nested too deeply to parse")
    except MemoryError:
        return _fail("out of memory: the input asks for more than this machine has")
    except OSError as exc:
        where = f"{exc.filename}: " if exc.filename else ""
        return _fail(f"{where}{exc.strerror or exc}")
    for directory in created_directories():
        click.echo(f"encircle: created directory {directory}", err=True)
    # click returns the command's return value, or the code of a ctx.exit(code)
    return status if isinstance(status, int) and not isinstance(status, bool) else 0

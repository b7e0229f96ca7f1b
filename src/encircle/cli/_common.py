"""Helpers shared by the command modules: option types and decorators, JSON, progress.

Every numeric option uses one of the bounded types here (:class:`Finite`,
:func:`bounded_int`), so that NaN, infinities and out-of-range values are refused by
click with one line and exit status 2, and ``--help`` states each range.  The limits
themselves live in :mod:`encircle.limits`.
"""

from __future__ import annotations

import json
import math
import sys
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeVar

import click
from tqdm import tqdm

from encircle._io import jsonable
from encircle.limits import DEFAULT_CONTROL_HZ, MAX_CONTROL_HZ, MAX_SEED, MIN_CONTROL_HZ

if TYPE_CHECKING:
    from encircle.protocol.parameters import Options, OptionValue

T = TypeVar("T")
F = TypeVar("F", bound=Callable[..., Any])


class Finite(click.FloatRange):
    """A finite float in ``[min, max]`` (either bound open with ``min_open``/``max_open``).

    Unlike :class:`click.FloatRange`, NaN and infinities are refused even without bounds,
    and the message names the option and its range: ``--scale must be in (0, 50000],
    got 1e+308``.
    """

    name = "float"

    def _interval(self) -> str:
        low = "-inf" if self.min is None else f"{self.min:g}"
        high = "inf" if self.max is None else f"{self.max:g}"
        left = "(" if self.min is None or self.min_open else "["
        right = ")" if self.max is None or self.max_open else "]"
        return f"{left}{low}, {high}{right}"

    def convert(self, value: Any, param: click.Parameter | None, ctx: click.Context | None) -> Any:
        name = param.opts[0] if param is not None and param.opts else "value"
        try:
            number = float(value)
        except (TypeError, ValueError):
            self.fail(f"{name} must be a number, got {value!r}", None, ctx)
        if not math.isfinite(number):
            self.fail(f"{name} must be a finite number, got {value!r}", None, ctx)
        lo_bad = self.min is not None and (
            number < self.min or (self.min_open and number == self.min)
        )
        hi_bad = self.max is not None and (
            number > self.max or (self.max_open and number == self.max)
        )
        if lo_bad or hi_bad:
            self.fail(f"{name} must be in {self._interval()}, got {value!r}", None, ctx)
        return number


class CommandFailed(click.ClickException):
    """The command ran and failed (not bad input): one line, and its own exit status."""

    def __init__(self, message: str, exit_code: int) -> None:
        super().__init__(message)
        self.status = exit_code


class OutPath(click.Path):
    """An output path (file or directory) as a :class:`~pathlib.Path`; an empty path and
    ``-`` are refused here, since ``Path("")`` would silently mean the current
    directory.  Everything else is checked by :func:`encircle._io.check_outputs`."""

    def __init__(self) -> None:
        super().__init__(path_type=Path)

    def convert(self, value: Any, param: click.Parameter | None, ctx: click.Context | None) -> Any:
        text = value if isinstance(value, str) else None
        if text == "":
            self.fail("the path is empty", param, ctx)
        if text == "-":
            self.fail("'-' (stdout) is not supported; give a path", param, ctx)
        return super().convert(value, param, ctx)


def bounded_int(low: int, high: int) -> click.IntRange:
    """An integer in ``[low, high]`` (both inclusive; shown in ``--help``)."""
    return click.IntRange(low, high)


#: A seed of numpy's generators.
SEED = bounded_int(0, MAX_SEED)


def print_json(obj: Any) -> None:
    """Print ``obj`` as indented JSON on stdout (numpy values converted)."""
    click.echo(json.dumps(jsonable(obj), indent=2, allow_nan=False))


def echo_warning(text: str) -> None:
    """Print ``encircle: warning: TEXT`` on stderr (the run goes on)."""
    click.echo(f"encircle: warning: {text}", err=True)


def write_json(path: Path, obj: Any) -> None:
    """Write ``obj`` as indented JSON and a newline to ``path`` (atomically)."""
    from encircle._io import atomic_write_text

    atomic_write_text(path, json.dumps(obj, indent=2) + "\n")


def print_report(
    report: Any, as_json: bool, lines: Callable[[Any], Iterable[str]], footer: str
) -> None:
    """Print a command's report: as JSON, or its ``lines(report)`` and then ``footer``."""
    if as_json:
        print_json(report)
        return
    for line in lines(report):
        click.echo(line)
    click.echo(footer)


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


def seconds_bar(duration_s: float, desc: str) -> tqdm[Any]:
    """A tqdm bar on stderr counting ``duration_s`` whole seconds of a run (shown only
    when stderr is a terminal); advance it with ``bar.update(round(t) - bar.n)``."""
    return tqdm(
        total=round(duration_s),
        desc=desc,
        unit="s",
        file=sys.stderr,
        disable=not sys.stderr.isatty(),
        leave=False,
    )


# --------------------------------------------------------------------------- options


def json_option(help_text: str = "Print one JSON document.") -> Callable[[F], F]:
    """The ``--json`` flag (as ``as_json``)."""
    return click.option("--json", "as_json", is_flag=True, help=help_text)


def control_hz_option(help_text: str) -> Callable[[F], F]:
    """``--control-hz HZ``: the drones' control rate (as ``control_hz``), one default for
    the runtime and the simulator (:data:`encircle.limits.DEFAULT_CONTROL_HZ`)."""
    return click.option(
        "--control-hz",
        type=Finite(MIN_CONTROL_HZ, MAX_CONTROL_HZ),
        default=DEFAULT_CONTROL_HZ,
        show_default=True,
        help=help_text,
    )


def seed_option(
    default: int | None = 0, help_text: str = "Seed of the random generator."
) -> Callable[[F], F]:
    """``--seed N``: a non-negative integer (as ``seed``)."""
    return click.option(
        "--seed",
        type=SEED,
        default=default,
        show_default=default is not None,
        help=help_text,
    )


def out_dir_option(
    default: str | None, help_text: str = "Output directory.", metavar: str | None = "DIR"
) -> Callable[[F], F]:
    """The ``--out DIR`` option of commands that write a directory of outputs (as a
    ``Path`` named ``out_dir``, default ``default``; ``metavar=None`` shows click's
    ``PATH``)."""
    return click.option(
        "--out",
        "out_dir",
        type=OutPath(),
        default=Path(default) if default is not None else None,
        show_default=default is not None,
        metavar=metavar,
        help=help_text,
    )


def output_file_option(metavar: str, help_text: str, required: bool = False) -> Callable[[F], F]:
    """``-o/--output FILE`` (as ``output``; ``None`` when not given)."""
    return click.option(
        "-o", "--output", "output", metavar=metavar, help=help_text, **_optional(required)
    )


def _optional(required: bool, default: Any = None) -> dict[str, Any]:
    """``required=True``, or ``default=default`` for an optional option.

    A required option must have no default at all: with click 8.5 an explicit
    ``default=None`` counts as a value, and the option is then never reported missing
    (the command ran on with ``None``).
    """
    return {"required": True} if required else {"default": default}


def _input_file_type(checked: bool) -> click.Path | None:
    """``click.Path(dir_okay=False)`` (a directory refused by click) or ``None`` (text)."""
    return click.Path(dir_okay=False) if checked else None


def key_file_option(required: bool, help_text: str, *, checked: bool = False) -> Callable[[F], F]:
    """``--key-file FILE``, also from ``$ENCIRCLE_KEY_FILE`` (as ``key_file``); with
    ``checked``, a directory is refused by click itself."""
    return click.option(
        "--key-file",
        "key_file",
        **_optional(required),
        envvar="ENCIRCLE_KEY_FILE",
        show_envvar=True,
        type=_input_file_type(checked),
        metavar="FILE",
        help=help_text,
    )


def mavlink_key_file_option() -> Callable[[F], F]:
    """``--mavlink-key-file FILE``: the MAVLink 2 signing key."""
    return click.option(
        "--mavlink-key-file",
        default=None,
        metavar="FILE",
        help="MAVLink 2 signing key file (encircle keygen format); unsigned link if omitted",
    )


def group_address(text: str) -> tuple[str, int]:
    """The ``--group ADDR:PORT`` value as (address, port); a bad one is click's usage
    error naming ``--group`` (exit 2)."""
    from encircle.runtime.transport import TransportError, parse_group

    try:
        return parse_group(text)
    except TransportError as exc:
        raise click.BadParameter(str(exc), param_hint="'--group'") from None


def group_option(
    help_text: str = "multicast group of the fleet", metavar: str | None = "ADDR:PORT"
) -> Callable[[F], F]:
    """``--group ADDR:PORT``: the fleet's multicast group (as ``group``)."""
    from encircle.runtime.transport import DEFAULT_GROUP, DEFAULT_PORT

    return click.option(
        "--group",
        "group",
        default=f"{DEFAULT_GROUP}:{DEFAULT_PORT}",
        show_default=True,
        metavar=metavar,
        help=help_text,
    )


def multicast_options(interface_help: str, ttl_help: str) -> Callable[[F], F]:
    """``--interface ADDR`` (IPv4 address of the interface for the group, default
    ``0.0.0.0``) and ``--ttl N`` (multicast TTL in 0..255, default 1): the socket of a
    process on the fleet's multicast group."""
    interface = click.option(
        "--interface", default="0.0.0.0", show_default=True, help=interface_help
    )
    ttl = click.option(
        "--ttl", default=1, show_default=True, type=click.IntRange(0, 255), help=ttl_help
    )

    def decorate(f: F) -> F:
        return interface(ttl(f))

    return decorate


def mission_option(
    help_text: str = "mission file (TOML)",
    *,
    required: bool = True,
    name: str = "mission",
    checked: bool = False,
) -> Callable[[F], F]:
    """``--mission FILE`` (as ``name``; ``None`` when optional and not given); with
    ``checked``, a directory is refused by click itself."""
    return click.option(
        "--mission",
        name,
        type=_input_file_type(checked),
        metavar="FILE",
        help=help_text,
        **_optional(required),
    )


def status_file_option(help_text: str) -> Callable[[F], F]:
    """``--status-file FILE``: a JSON status file the command writes (as
    ``status_file``; ``None`` when not given)."""
    return click.option("--status-file", default=None, metavar="FILE", help=help_text)


def autopilot_option(help_text: str) -> Callable[[F], F]:
    """``--autopilot ardupilot|px4``: the flight stack (as ``autopilot``)."""
    return click.option(
        "--autopilot",
        type=click.Choice(["ardupilot", "px4"]),
        default="ardupilot",
        show_default=True,
        help=help_text,
    )


def drones_option(
    high: int, help_text: str, *, default: int | None = None, required: bool = False
) -> Callable[[F], F]:
    """``--drones N``: the fleet size, an integer in ``[1, high]`` (as ``drones``)."""
    return click.option(
        "--drones",
        type=bounded_int(1, high),
        show_default=default is not None,
        help=help_text,
        **_optional(required, default),
    )


def stop_after_option(max_s: float, until: str) -> Callable[[F], F]:
    """``--duration-s S``: stop after ``S`` seconds, in ``(0, max_s]`` (as
    ``duration_s``; ``None``, the default, runs ``until`` as said in ``--help``)."""
    return click.option(
        "--duration-s",
        type=Finite(0.0, max_s, min_open=True),
        default=None,
        help=f"stop after this many seconds [default: {until}]",
    )


def scheduler_option() -> Callable[[F], F]:
    """``--scheduler tcp://HOST:PORT``: an existing Dask cluster (as ``scheduler``)."""
    return click.option(
        "--scheduler",
        default=None,
        metavar="tcp://HOST:PORT",
        help="Run on an existing Dask cluster [default: a LocalCluster, one process per core].",
    )


def exit_codes_epilog(rows: Iterable[tuple[int, str]]) -> str:
    """An ``Exit status`` paragraph for a command's ``--help`` (kept verbatim)."""
    lines = ["\b", "Exit status:"]
    lines += [f"  {code:<4d}{text}" for code, text in rows]
    return "\n".join(lines)


#: Exit statuses every command shares.
COMMON_EXIT_CODES: tuple[tuple[int, str], ...] = (
    (0, "success"),
    (2, "bad input or unusable file (one line on stderr)"),
    (130, "interrupted (Ctrl-C)"),
)


def check_protocol(name: str) -> None:
    """Refuse (``click.BadParameter`` on ``--protocol``) a protocol name that is not
    one of :data:`encircle.protocol.PROTOCOLS`."""
    from encircle.protocol import PROTOCOLS

    if name not in PROTOCOLS:
        raise click.BadParameter(
            f"unknown protocol {name!r} (known: {', '.join(sorted(PROTOCOLS))})",
            param_hint="--protocol",
        )


def protocol_option_option() -> Callable[[F], F]:
    """``--protocol-option KEY=VALUE`` (repeatable): a parameter of the protocol."""
    return click.option(
        "--protocol-option",
        "protocol_options",
        multiple=True,
        metavar="KEY=VALUE",
        help="a parameter of the protocol, e.g. relay_hops=4 or beat_s=1.0 (the protocol's "
        "table in docs/protocol.md: names, defaults, bounds); repeatable",
    )


def parse_protocol_options(protocol: str, texts: Iterable[str]) -> Options:
    """The ``--protocol-option KEY=VALUE`` options of ``protocol``, checked against its
    parameter table (:func:`encircle.protocol.parse_option`); ``click.BadParameter`` on
    ``--protocol-option`` for a malformed one, a key the protocol does not have, a value
    of the wrong type or out of bounds, or a key given twice."""
    from encircle.protocol import OptionError, parse_option

    options: dict[str, OptionValue] = {}
    for text in texts:
        try:
            key, value = parse_option(protocol, text)
        except OptionError as exc:
            raise click.BadParameter(str(exc), param_hint="--protocol-option") from None
        if key in options:
            raise click.BadParameter(f"{key}: given twice", param_hint="--protocol-option")
        options[key] = value
    return tuple(sorted(options.items()))


def parse_hostport(text: str, what: str) -> tuple[str, int]:
    """Parse ``"HOST:PORT"`` (port in 0..65535) or raise ``click.BadParameter`` naming
    ``what``; the host is returned as written (an IPv6 one keeps its brackets)."""
    host, sep, port = text.rpartition(":")
    if not sep or not host:
        raise click.BadParameter(f"{what} must be HOST:PORT, got {text!r}")
    try:
        value = int(port)
    except ValueError:
        raise click.BadParameter(f"{what}: port must be an integer, got {port!r}") from None
    if not 0 <= value <= 65535:
        raise click.BadParameter(f"{what}: port {value} is not in 0..65535")
    return host, value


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


def parse_position(text: str, what: str) -> tuple[float, float, float]:
    """Parse ``"LAT,LON,ALT"`` (deg, deg, m) with the ranges of :mod:`encircle.limits`."""
    from encircle.limits import MAX_ALT_M, MIN_ALT_M

    lat, lon, alt = parse_floats(text, 3, what)
    if not -90.0 <= lat <= 90.0:
        raise click.BadParameter(f"{what}: latitude must be in [-90, 90], got {lat:g}")
    if not -180.0 <= lon <= 180.0:
        raise click.BadParameter(f"{what}: longitude must be in [-180, 180], got {lon:g}")
    if not MIN_ALT_M <= alt <= MAX_ALT_M:
        raise click.BadParameter(
            f"{what}: altitude must be in [{MIN_ALT_M:g}, {MAX_ALT_M:g}] m, got {alt:g}"
        )
    return lat, lon, alt

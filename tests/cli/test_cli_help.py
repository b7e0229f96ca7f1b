"""The whole command tree: every command answers --help, every option is documented,
every required option is reported missing, and options that mean the same in several
commands (defined once in ``encircle.cli._common``) agree there."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import click
import pytest
from cli_edge import assert_one_line_error, run

from encircle.cli import cli
from encircle.geo import Reference
from encircle.mission import Mission, save_mission
from encircle.shapes import builtin


def _commands(
    cmd: click.Command = cli, path: tuple[str, ...] = ()
) -> Iterator[tuple[tuple[str, ...], click.Command]]:
    yield path, cmd
    if isinstance(cmd, click.Group):
        for name in sorted(cmd.commands):
            yield from _commands(cmd.commands[name], (*path, name))


COMMANDS = list(_commands())
LEAVES = [(path, cmd) for path, cmd in COMMANDS if not isinstance(cmd, click.Group)]


def _ids(rows: list[tuple[tuple[str, ...], click.Command]]) -> list[str]:
    return [" ".join(path) or "encircle" for path, _ in rows]


def _options(cmd: click.Command) -> list[click.Option]:
    return [p for p in cmd.params if isinstance(p, click.Option)]


def test_the_tree_is_walked() -> None:
    names = set(_ids(COMMANDS))
    assert {"agent", "design", "station", "bench sim", "reproduce shapes"} <= names
    assert len(LEAVES) >= 15


@pytest.mark.parametrize(("path", "cmd"), COMMANDS, ids=_ids(COMMANDS))
def test_every_command_answers_help(path: tuple[str, ...], cmd: click.Command) -> None:
    r = run(*path, "--help")
    assert r.code == 0, r.err
    assert r.err == ""
    assert r.out.startswith(f"Usage: {' '.join(('encircle', *path))} ")
    for option in _options(cmd):
        if not option.hidden:
            assert option.opts[-1] in r.out, option.opts


@pytest.mark.parametrize(("path", "cmd"), COMMANDS, ids=_ids(COMMANDS))
def test_every_option_has_help_and_states_its_default(
    path: tuple[str, ...], cmd: click.Command
) -> None:
    for option in _options(cmd):
        assert option.help and option.help.strip(), (path, option.opts)
        default = option.to_info_dict()["default"]  # click's "no default" shown as None
        given = default is not None and default is not False
        if given and not option.is_flag and not option.multiple and not option.required:
            stated = option.show_default or "[default:" in option.help
            assert stated, (path, option.opts, option.default)


def _dummy(param: click.Parameter) -> str:
    """A value that passes ``param``'s type (a required option's stand-in)."""
    kind = param.type
    if isinstance(kind, click.Choice):
        return str(kind.choices[0])
    if isinstance(kind, click.IntRange | click.FloatRange):
        return str(kind.min if kind.min is not None and not kind.min_open else 1)
    return "x"


_REQUIRED = [
    (path, cmd, option)
    for path, cmd in LEAVES
    for option in _options(cmd)
    if option.required and option.opts
]


def test_some_options_are_required() -> None:
    names = {(" ".join(path), option.opts[-1]) for path, _, option in _REQUIRED}
    assert {("agent", "--mission"), ("agent", "--key-file"), ("keygen", "--output")} <= names
    assert ("targets", "--drones") in names


@pytest.mark.parametrize(
    ("path", "cmd", "missing"),
    _REQUIRED,
    ids=[f"{' '.join(p)} {o.opts[-1]}" for p, _, o in _REQUIRED],
)
def test_a_required_option_left_out_is_one_line_exit_2(
    monkeypatch: pytest.MonkeyPatch,
    path: tuple[str, ...],
    cmd: click.Command,
    missing: click.Option,
) -> None:
    for param in cmd.params:
        if param.envvar:
            for name in [param.envvar] if isinstance(param.envvar, str) else param.envvar:
                monkeypatch.delenv(name, raising=False)
    args: list[str] = []
    for param in cmd.params:
        if param is missing or not param.required:
            continue
        args += [param.opts[-1], _dummy(param)] if isinstance(param, click.Option) else ["x"]
    r = run(*path, *args)
    assert_one_line_error(r)
    assert "Missing option" in r.err and missing.opts[-1] in r.err, r.err


#: Options that mean the same wherever they appear: their type (range, choices),
#: default, envvar and whether they are required agree across the commands.
SAME_EVERYWHERE = (
    "--group",
    "--interface",
    "--ttl",
    "--autopilot",
    "--scheduler",
    "--mavlink-key-file",
    "--seed",
    "--spacing",
    "--safety-distance-m",
)


def _by_name() -> dict[str, list[tuple[str, click.Option]]]:
    found: dict[str, list[tuple[str, click.Option]]] = {}
    for path, cmd in LEAVES:
        for option in _options(cmd):
            found.setdefault(option.opts[-1], []).append((" ".join(path), option))
    return found


@pytest.mark.parametrize("name", SAME_EVERYWHERE)
def test_shared_options_agree(name: str) -> None:
    rows = _by_name()[name]
    assert len(rows) >= 2, (name, rows)
    first = rows[0][1].to_info_dict()
    keys = ("type", "envvar", "multiple", "is_flag") + (() if name == "--seed" else ("default",))
    for where, option in rows[1:]:
        info = option.to_info_dict()
        assert {k: info[k] for k in keys} == {k: first[k] for k in keys}, (name, where)


def test_an_option_name_has_one_envvar_and_one_destination() -> None:
    for name, rows in _by_name().items():
        assert len({str(option.envvar) for _, option in rows}) == 1, name
        if name not in ("--mission", "--out", "-o"):
            assert len({option.name for _, option in rows}) == 1, name


def test_a_bad_group_names_the_option(tmp_path: Path) -> None:
    """``--group`` is parsed by one function for the agent, the fleet and the station: a
    bad address is click's usage error naming the option, before anything starts."""
    mission = tmp_path / "m.toml"
    save_mission(Mission(Reference(47.0, 8.0, 500.0), builtin("circle"), {}), mission)
    key = tmp_path / "fleet.key"
    assert run("keygen", "-o", str(key)).code == 0
    common = ("--group", "239.1:99", "--mission", str(mission), "--key-file", str(key))
    for args in (
        ("station", *common),
        ("agent", *common, "--mavlink", "udpin:127.0.0.1:14550"),
    ):
        r = run(*args)
        assert_one_line_error(r)
        assert "Invalid value for '--group'" in r.err, r.err


@pytest.mark.parametrize(
    ("option", "value"),
    [
        ("--gust-std-ms", "21"),
        ("--gust-tau-s", "0"),
        ("--gps-noise-m", "-0.1"),
        ("--gps-bias-m", "nan"),
        ("--gps-dropout-rate-hz", "11"),
        ("--gps-dropout-s", "0"),
        ("--battery-wh", "0"),
    ],
)
def test_vehicle_sim_air_options_are_ranged(option: str, value: str) -> None:
    """The air options of ``vehicle-sim`` state their range in --help and refuse values
    outside it at once (the same bounds as the [wind]/[gps]/[battery] tables)."""
    help_text = " ".join(run("vehicle-sim", "--help").out.split())
    line = help_text.split(f"{option} FLOAT", 1)[1].split(" --", 1)[0]
    assert "x" in line and ("<" in line or ">" in line), line  # e.g. [0.0<=x<=20.0]
    r = run("vehicle-sim", option, value)
    assert_one_line_error(r)
    assert option in r.err

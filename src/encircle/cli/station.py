"""The ``station`` command: live web map, JSON API and signed commands (or a replay)."""

from __future__ import annotations

import asyncio
import contextlib
import json
import math
import signal
import sys
from pathlib import Path

import click

from encircle._io import Output, check_outputs
from encircle.cli._common import (
    Finite,
    OutPath,
    group_address,
    group_option,
    json_option,
    key_file_option,
    mission_option,
    multicast_options,
    parse_hostport,
    stop_after_option,
)
from encircle.limits import MAX_ALT_M, MAX_DURATION_S, MIN_ALT_M


@click.command("station")
@mission_option(
    "mission file the fleet flies (TOML); required unless --replay",
    required=False,
    name="mission_path",
    checked=True,
)
@key_file_option(False, "fleet key file (encircle keygen); required unless --replay", checked=True)
@group_option("multicast group ADDR:PORT", metavar=None)
@multicast_options(
    "IPv4 address of the interface for the group (127.0.0.1 for a fleet on this host)",
    "multicast TTL of the commands (0: this host only)",
)
@click.option(
    "--http",
    "http",
    default="127.0.0.1:8080",
    show_default=True,
    help="HOST:PORT of the web server (port 0: any free port)",
)
@click.option("--tile-url", default=None, help="background map tiles, e.g. .../{z}/{x}/{y}.png")
@click.option(
    "--ground-alt-m",
    type=Finite(MIN_ALT_M, MAX_ALT_M),
    default=None,
    help="WGS84 altitude of the ground at C (m) [default: C's altitude - 10 m]",
)
@click.option(
    "--replay",
    "replay_dir",
    type=click.Path(file_okay=False, path_type=Path),
    default=None,
    help="show a recorded run (simulate output or --record directory) instead",
)
@click.option(
    "--record",
    "record_dir",
    type=OutPath(),
    default=None,
    help="record the live session into this directory (replayable with --replay)",
)
@stop_after_option(MAX_DURATION_S, "until Ctrl-C")
@json_option("print one JSON line with url and token")
def station_cmd(
    mission_path: str | None,
    key_file: str | None,
    group: str,
    interface: str,
    ttl: int,
    http: str,
    tile_url: str | None,
    ground_alt_m: float | None,
    replay_dir: Path | None,
    record_dir: Path | None,
    duration_s: float | None,
    as_json: bool,
) -> None:
    """Operator station: a live map of the fleet, its alarms, and commands to it.

    Joins the fleet's signed multicast group as an observer (it never claims a slot;
    every command is a signed, epoch-numbered datagram) and serves a web page and a JSON
    API on --http (127.0.0.1 by default).  It prints the page's URL with a fresh random
    access token; every API call needs "Authorization: Bearer TOKEN".
    """
    from encircle.mission import load_mission
    from encircle.runtime.security import read_key_file
    from encircle.runtime.transport import MulticastConfig, TransportError
    from encircle.station import Station, StationConfig, load_replay

    host, port = parse_hostport(http, "--http")
    host = host.strip("[]")
    check_outputs(
        [Output("--record", record_dir, "dir")],
        [("--mission", mission_path), ("--key-file", key_file)],
    )
    if duration_s is not None and not (math.isfinite(duration_s) and duration_s > 0):
        raise click.BadParameter("--duration-s must be > 0")
    if ground_alt_m is not None and not math.isfinite(ground_alt_m):
        raise click.BadParameter("--ground-alt-m must be finite")
    if tile_url is not None and not tile_url.startswith(("http://", "https://", "/")):
        raise click.BadParameter("--tile-url must be an http(s) URL template")
    if replay_dir is not None:
        if record_dir is not None:
            raise click.UsageError("--record cannot be used with --replay")
        replay = load_replay(replay_dir)
        mission = replay.mission_at(0.0) if mission_path is None else load_mission(mission_path)
        config = StationConfig(
            mission=mission, host=host, port=port, tile_url=tile_url, replay=replay
        )
    else:
        if mission_path is None or key_file is None:
            raise click.UsageError("a live station needs --mission and --key-file")
        mission = load_mission(mission_path)
        key = read_key_file(key_file)
        addr, gport = group_address(group)
        try:
            mc = MulticastConfig(group=addr, port=gport, interface=interface, ttl=ttl)
        except TransportError as exc:
            raise click.BadParameter(str(exc)) from None
        config = StationConfig(
            mission=mission,
            key=key,
            group=mc,
            host=host,
            port=port,
            ground_alt_m=ground_alt_m,
            tile_url=tile_url,
            record_dir=record_dir,
        )
    asyncio.run(_serve(Station(config), duration_s, as_json))


async def _serve(station: object, duration_s: float | None, as_json: bool) -> None:
    from encircle.station import Station

    assert isinstance(station, Station)
    await station.start()
    try:
        if as_json:
            click.echo(json.dumps({"url": station.url, "token": station.config.token}))
        else:
            click.echo(f"encircle station: open {station.url}")
            click.echo("(the token in the URL is the only key to the page and the API)")
        sys.stdout.flush()
        stop = asyncio.Event()
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            with contextlib.suppress(NotImplementedError, RuntimeError):
                loop.add_signal_handler(sig, stop.set)
        if duration_s is not None:
            loop.call_later(duration_s, stop.set)
        await stop.wait()
    finally:
        await station.stop()


def register(main: click.Group, reproduce: click.Group) -> None:
    """Add the station command to main."""
    main.add_command(station_cmd)


__all__ = ["register"]

"""The station process: multicast observer + aiohttp web server, one asyncio loop.

Fleet side: a :class:`~encircle.runtime.transport.MulticastTransport` joined to the
fleet's signed group; it never claims a slot and never sends a state, and every datagram
it sends (poses, commands, mission chunks) is sealed with the fleet key.  Operator side:
the page (``/``), its static assets (``/static/...``), ``GET /api/state``,
``GET /api/stream`` (server-sent events, one state document every ``stream_period_s``),
``POST /api/command`` and ``GET /api/config``.

Security (docs/station.md): the server binds to 127.0.0.1 by default; a random token
(``secrets.token_urlsafe(24)``) is required as ``Authorization: Bearer TOKEN`` on every
``/api/`` call including the stream (the page alone may take it once from ``?token=``);
no token: 401, a wrong one: 403.  ``POST /api/command`` also needs ``Content-Type:
application/json`` (a cross-site form cannot send it without a CORS preflight, which
this server never grants) and, when the browser sends an ``Origin``, the server's own
origin; commands are rate-limited by a token bucket (429 with ``Retry-After``).
"""

from __future__ import annotations

import asyncio
import contextlib
import hmac
import json
import math
import secrets
import time
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

from aiohttp import web

from encircle._io import NESTED_TOO_DEEPLY, atomic_write_text, nested_too_deeply
from encircle.errors import EncircleError
from encircle.geo import geodetic_to_ned
from encircle.mission import Mission, dumps_mission, mission_to_dict
from encircle.protocol.messages import encode
from encircle.runtime.security import Authenticator, Opened
from encircle.runtime.transport import MulticastConfig, MulticastTransport, TransportError
from encircle.shapes import BUILTIN_NAMES
from encircle.station.control import CommandError, Plan, plan_command
from encircle.station.replay import Replay
from encircle.station.view import FleetView

#: Default height (m) of C above the ground when no --ground-alt-m is given (the default
#: of ``encircle fleet --flight-height-m``).
DEFAULT_HEIGHT_M = 10.0
#: When a command's messages are sent (s after the command): three copies against loss.
RESEND_S = (0.0, 0.4, 1.2)
MAX_STREAMS = 8


class StationError(EncircleError):
    """The station cannot start (bad address, port in use...)."""


@dataclass
class TokenBucket:
    """``rate`` tokens per second, at most ``burst`` saved; ``take`` spends one."""

    rate: float = 2.0
    burst: float = 6.0
    tokens: float = 6.0
    stamp: float = field(default_factory=time.monotonic)

    def take(self, now: float) -> float:
        """0.0 when a token was spent, else the seconds until one is available."""
        self.tokens = min(self.burst, self.tokens + (now - self.stamp) * self.rate)
        self.stamp = now
        if self.tokens >= 1.0:
            self.tokens -= 1.0
            return 0.0
        return (1.0 - self.tokens) / self.rate


@dataclass
class StationConfig:
    """Settings of one station.

    mission: the mission the fleet flies (epoch 0); key: the fleet key (None in replay);
    group: the multicast group (None in replay); host/port: where the web server listens
    (port 0: any free port); token: the access token (random by default);
    ground_alt_m: WGS84 altitude (m) of the ground under C, for the "not into the ground"
    check (None: C's altitude minus DEFAULT_HEIGHT_M); tile_url: optional background map
    tile URL template; replay: a loaded recording to show instead of a live fleet;
    record_dir: write a replayable recording of the live session there.
    """

    mission: Mission
    key: bytes | None = None
    group: MulticastConfig | None = None
    host: str = "127.0.0.1"
    port: int = 8080
    token: str = field(default_factory=lambda: secrets.token_urlsafe(24))
    ground_alt_m: float | None = None
    tile_url: str | None = None
    replay: Replay | None = None
    record_dir: Path | None = None
    stream_period_s: float = 0.5
    command_rate_per_s: float = 2.0
    command_burst: int = 6
    resend_s: tuple[float, ...] = RESEND_S


class Station:
    """Observer + web server.  ``await start()``, then ``url``; ``await stop()``."""

    def __init__(self, config: StationConfig) -> None:
        if config.replay is None and (config.key is None or config.group is None):
            raise StationError("a live station needs the fleet key and group")
        self.config = config
        self.view = FleetView(config.mission)
        self.transport: MulticastTransport | None = None
        if config.replay is None:
            assert config.key is not None and config.group is not None
            self.auth = Authenticator(config.key)
            self.transport = MulticastTransport(config.group, self.auth, self._on_datagram)
        self.bucket = TokenBucket(
            config.command_rate_per_s, float(config.command_burst), float(config.command_burst)
        )
        self.ground_alt_m = (
            config.ground_alt_m
            if config.ground_alt_m is not None
            else config.mission.reference.alt_m - DEFAULT_HEIGHT_M
        )
        self.streams = 0
        self.commands_sent = 0
        self.runner: web.AppRunner | None = None
        self.url = ""
        self.port = config.port
        self._tasks: list[asyncio.Task[None]] = []
        self._t0 = time.monotonic()
        self._record_rows: list[str] = []
        self._record_ids: dict[bytes, int] = {}
        self._record_missions: list[tuple[float, Mission]] = [(0.0, config.mission)]
        self._loop: asyncio.AbstractEventLoop | None = None

    # ------------------------------------------------------------------ fleet side
    def _on_datagram(self, opened: Opened, now: float) -> None:
        self.view.receive(opened.nonce, opened.payload, now, opened.timestamp_s)

    def _now(self) -> float:
        return asyncio.get_running_loop().time()

    def _transport_counters(self) -> dict[str, Any]:
        if self.transport is None:
            return {}
        counters = dict(self.transport.counters())
        counters["foreign_fleets"] = [
            {"key_id": f.key_id.hex(), "datagrams": f.datagrams}
            for f in self.auth.foreign_fleets(within_s=30.0)
        ]
        return counters

    def state(self, t: float | None = None) -> dict[str, Any]:
        """The state document (live, or of the replay at ``t`` seconds)."""
        if self.config.replay is not None:
            return self.config.replay.snapshot(0.0 if t is None else t)
        now = self._now()
        counters = self._transport_counters()
        doc = self.view.snapshot(now, time.time(), counters)
        doc["ground_alt_m"] = self.ground_alt_m
        doc["commands_sent"] = self.commands_sent
        return doc

    def _send(self, payloads: tuple[bytes, ...]) -> None:
        assert self.transport is not None
        for payload in payloads:
            self.transport.send(payload)  # sealed with the fleet key
            self.commands_sent += 1

    def execute(self, doc: Any) -> Plan:
        """Validate and send one command document (raises CommandError)."""
        if self.config.replay is not None or self.transport is None:
            raise CommandError("this station replays a recording: there is no fleet", 409)
        epoch = self.view.max_epoch_seen() + 1
        plan = plan_command(
            doc,
            epoch=epoch,
            current=self.view.mission,
            ground_alt_m=self.ground_alt_m,
            wall=time.time(),
        )
        try:  # encode everything first: a command is sent whole or not at all
            payloads = tuple(encode(m) for m in plan.messages)
        except EncircleError as exc:
            raise CommandError(f"cannot encode the command: {exc}", 422) from None
        loop = asyncio.get_running_loop()
        for delay in self.config.resend_s:
            if delay <= 0:
                self._send(payloads)
            else:
                loop.call_later(delay, self._send_later, payloads)
        now = self._now()
        if plan.mission is not None:
            self.view.adopt(plan.epoch, plan.mission, now)
            self._record_missions.append((now - self._t0, plan.mission))
        else:
            self.view.command_epoch = plan.epoch
        self.view.last_command = plan.kind
        return plan

    def _send_later(self, payloads: tuple[bytes, ...]) -> None:
        with contextlib.suppress(TransportError):  # the station stopped meanwhile
            self._send(payloads)

    # ------------------------------------------------------------------ recording
    async def _record_loop(self) -> None:
        last_write = self._now()
        while True:
            await asyncio.sleep(0.5)
            self._record_sample()
            if self._now() - last_write > 10.0:
                self.write_recording()
                last_write = self._now()

    def _record_sample(self) -> None:
        now = self._now()
        t = time.monotonic() - self._t0  # seconds since the station started
        ref = self.view.mission.reference
        for d in self.view.live(now):
            if d.position_ned is None:
                continue
            idx = self._record_ids.setdefault(d.nonce, len(self._record_ids))
            lat, lon, alt = self.view.geodetic(d)
            n, e, dn = (float(v) for v in geodetic_to_ned(lat, lon, alt, ref).reshape(3))
            vn, ve, vd = d.velocity_ned
            yaw = math.degrees(math.atan2(ve, vn)) % 360.0
            self._record_rows.append(
                f"{t:.2f},{idx},{-1 if d.slot is None else d.slot},"
                f"{-1 if d.fleet_size is None else d.fleet_size},{n:.3f},{e:.3f},{dn:.3f},"
                f"{vn:.3f},{ve:.3f},{vd:.3f},{yaw:.2f},{lat:.8f},{lon:.8f},{alt:.3f}"
            )

    def write_recording(self) -> None:
        """Write the recording so far (trajectory.csv, mission.toml, missions.json)."""
        d = self.config.record_dir
        if d is None:
            return
        from encircle.sim.outputs import CSV_COLUMNS

        d.mkdir(parents=True, exist_ok=True)
        atomic_write_text(
            d / "trajectory.csv",
            ",".join(CSV_COLUMNS) + "\n" + "".join(r + "\n" for r in self._record_rows),
        )
        atomic_write_text(d / "mission.toml", dumps_mission(self.config.mission))
        timeline = [{"t_s": t, "mission": mission_to_dict(m)} for t, m in self._record_missions]
        atomic_write_text(d / "missions.json", json.dumps(timeline, allow_nan=False) + "\n")

    # ------------------------------------------------------------------ web side
    def _check_token(self, request: web.Request, *, allow_query: bool) -> None:
        header = request.headers.get("Authorization")
        given: str | None = None
        if header is not None:
            scheme, _, value = header.partition(" ")
            if scheme.lower() != "bearer" or not value.strip():
                raise _json_error(401, "use Authorization: Bearer TOKEN")
            given = value.strip()
        elif allow_query and "token" in request.query:
            given = request.query["token"]
        if given is None:
            raise _json_error(401, "missing token: send Authorization: Bearer TOKEN")
        if not hmac.compare_digest(given.encode(), self.config.token.encode()):
            raise _json_error(403, "wrong token")

    async def _index(self, request: web.Request) -> web.StreamResponse:
        self._check_token(request, allow_query=True)
        html = _static_text("index.html")
        return web.Response(
            text=html,
            content_type="text/html",
            headers={
                "Cache-Control": "no-store",
                "Referrer-Policy": "no-referrer",  # the token in the URL goes nowhere
                "Content-Security-Policy": _CSP,
                "X-Frame-Options": "DENY",
            },
        )

    async def _api_config(self, request: web.Request) -> web.StreamResponse:
        self._check_token(request, allow_query=False)
        replay = self.config.replay
        return _json(
            {
                "mode": "replay" if replay is not None else "live",
                "tile_url": self.config.tile_url,
                "duration_s": replay.duration_s if replay is not None else None,
                "builtin_shapes": list(BUILTIN_NAMES),
                "stream_period_s": self.config.stream_period_s,
            }
        )

    async def _api_state(self, request: web.Request) -> web.StreamResponse:
        self._check_token(request, allow_query=False)
        t = None
        if "t" in request.query:
            try:
                t = float(request.query["t"])
            except ValueError:
                raise _json_error(400, "t must be a number of seconds") from None
            if not math.isfinite(t):
                raise _json_error(400, "t must be finite")
        return _json(self.state(t))

    async def _api_stream(self, request: web.Request) -> web.StreamResponse:
        self._check_token(request, allow_query=False)
        if self.streams >= MAX_STREAMS:
            raise _json_error(503, f"at most {MAX_STREAMS} live streams at a time")
        resp = web.StreamResponse(
            headers={"Content-Type": "text/event-stream", "Cache-Control": "no-store"}
        )
        self.streams += 1
        try:
            await resp.prepare(request)
            while True:
                doc = json.dumps(_finite(self.state()), allow_nan=False)
                await resp.write(f"event: state\ndata: {doc}\n\n".encode())
                await asyncio.sleep(self.config.stream_period_s)
        except ConnectionResetError:
            pass  # the page went away
        finally:
            self.streams -= 1
        return resp

    async def _api_command(self, request: web.Request) -> web.StreamResponse:
        self._check_token(request, allow_query=False)
        origin = request.headers.get("Origin")
        if origin is not None and origin != f"{request.scheme}://{request.host}":
            raise _json_error(403, f"cross-origin command refused (Origin {origin})")
        if request.content_type != "application/json":
            raise _json_error(415, "send the command as Content-Type: application/json")
        wait = self.bucket.take(time.monotonic())
        if wait > 0:
            raise _json_error(
                429,
                f"too many commands: at most {self.config.command_rate_per_s:g} per second",
                {"Retry-After": str(max(1, math.ceil(wait)))},
            )
        try:
            text = await request.text()
        except web.HTTPRequestEntityTooLarge:
            raise _json_error(413, "the command is larger than 1 MiB") from None
        if nested_too_deeply(text, "json"):
            raise _json_error(400, f"the body is {NESTED_TOO_DEEPLY}")
        try:
            doc = json.loads(text, parse_constant=_reject_constant)
        except (ValueError, UnicodeDecodeError, RecursionError) as exc:
            raise _json_error(400, f"the body is not valid JSON ({exc})") from None
        try:
            plan = self.execute(doc)
        except CommandError as exc:
            raise _json_error(exc.status, str(exc)) from None
        return _json({"epoch": plan.epoch, "kind": plan.kind, "datagrams": len(plan.messages)})

    def app(self) -> web.Application:
        """The aiohttp application (routes and size limits)."""
        app = web.Application(client_max_size=1024 * 1024)
        static_dir = Path(str(resources.files("encircle.station") / "static"))
        app.router.add_get("/", self._index)
        app.router.add_get("/api/config", self._api_config)
        app.router.add_get("/api/state", self._api_state)
        app.router.add_get("/api/stream", self._api_stream)
        app.router.add_post("/api/command", self._api_command)
        app.router.add_static("/static/", static_dir, show_index=False, follow_symlinks=False)
        return app

    async def start(self) -> None:
        """Join the group (live), start the web server; sets ``url``."""
        self._loop = asyncio.get_running_loop()
        self.view.changed_s = self._loop.time()  # the formation alarm counts from here
        if self.transport is not None:
            await self.transport.start()
        self.runner = web.AppRunner(self.app(), access_log=None, handle_signals=False)
        await self.runner.setup()
        site = web.TCPSite(self.runner, self.config.host, self.config.port)
        try:
            await site.start()
        except OSError as exc:
            await self.runner.cleanup()
            if self.transport is not None:
                self.transport.close()
            raise StationError(
                f"cannot listen on {self.config.host}:{self.config.port}: {exc.strerror or exc}"
            ) from None
        server = site._server
        sockets = getattr(server, "sockets", None) or []
        if sockets:
            self.port = int(sockets[0].getsockname()[1])
        host = self.config.host if ":" not in self.config.host else f"[{self.config.host}]"
        self.url = f"http://{host}:{self.port}/?token={self.config.token}"
        if self.config.record_dir is not None and self.transport is not None:
            self._tasks.append(asyncio.create_task(self._record_loop()))

    async def stop(self) -> None:
        """Stop the server and leave the group (idempotent); writes the recording."""
        for task in self._tasks:
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await task
        self._tasks.clear()
        if self.config.record_dir is not None and self.transport is not None:
            self.write_recording()
        if self.runner is not None:
            await self.runner.cleanup()
            self.runner = None
        if self.transport is not None:
            self.transport.close()


_CSP = (
    "default-src 'self'; img-src 'self' data: https: http:; style-src 'self' 'unsafe-inline'; "
    "script-src 'self'; connect-src 'self'; frame-ancestors 'none'"
)


def _reject_constant(name: str) -> float:
    raise ValueError(f"{name} is not a number JSON allows")


def _finite(obj: Any) -> Any:
    """Replace non-finite floats by None, recursively (JSON has no NaN)."""
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_finite(v) for v in obj]
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def _json(doc: Any, status: int = 200) -> web.Response:
    return web.Response(
        text=json.dumps(_finite(doc), allow_nan=False),
        status=status,
        content_type="application/json",
        headers={"Cache-Control": "no-store"},
    )


def _json_error(
    status: int, message: str, headers: dict[str, str] | None = None
) -> web.HTTPException:
    cls = {
        400: web.HTTPBadRequest,
        401: web.HTTPUnauthorized,
        403: web.HTTPForbidden,
        409: web.HTTPConflict,
        413: web.HTTPRequestEntityTooLarge,
        415: web.HTTPUnsupportedMediaType,
        422: web.HTTPUnprocessableEntity,
        429: web.HTTPTooManyRequests,
        503: web.HTTPServiceUnavailable,
    }[status]
    h = dict(headers or {})
    if status == 401:
        h["WWW-Authenticate"] = 'Bearer realm="encircle station"'
    body = json.dumps({"error": message, "status": status})
    if cls is web.HTTPRequestEntityTooLarge:
        return web.HTTPRequestEntityTooLarge(
            max_size=0, actual_size=0, text=body, content_type="application/json", headers=h
        )
    exc: web.HTTPException = cls(text=body, content_type="application/json", headers=h)
    return exc


def _static_text(name: str) -> str:
    return (resources.files("encircle.station") / "static" / name).read_text(encoding="utf-8")

"""The station's HTTP API against a real multicast group on loopback.

A fake drone (a signed transport of its own) broadcasts states, and a listener
(another signed transport) records every datagram the station sends: a refused command
must send nothing and change nothing, an accepted one must reach the group signed.
"""

from __future__ import annotations

import asyncio
import io
import json
import math
from collections.abc import Awaitable, Callable
from dataclasses import dataclass, field
from typing import Any

import aiohttp
import pytest

from encircle.geo import Reference
from encircle.mission import Mission, dumps_mission
from encircle.protocol.commands import MissionAdopted, MissionReassembler
from encircle.protocol.messages import (
    CommandKind,
    CommandMessage,
    FlightPhase,
    MissionChunkMessage,
    PoseMessage,
    StateMessage,
    decode,
    encode,
)
from encircle.runtime.fleet import free_udp_port
from encircle.runtime.security import Authenticator, Opened, generate_key
from encircle.runtime.transport import MulticastConfig, MulticastTransport
from encircle.shapes import Pose, builtin
from encircle.station import Station, StationConfig

pytestmark = pytest.mark.network

REF = Reference(47.3977, 8.5456, 500.0)


def _mission() -> Mission:
    return Mission(REF, builtin("circle", harmonics=8, pose=Pose(scale=8.0)), {"kind": "builtin"})


@dataclass
class Rig:
    station: Station
    base: str
    token: str
    session: aiohttp.ClientSession
    drone: MulticastTransport
    heard: list[Any] = field(default_factory=list)

    def auth(self, token: str | None = None) -> dict[str, str]:
        return {"Authorization": f"Bearer {token or self.token}"}

    async def post(
        self, doc: Any, headers: dict[str, str] | None = None, raw: str | None = None
    ) -> tuple[int, dict[str, Any]]:
        h = {"Content-Type": "application/json", **self.auth(), **(headers or {})}
        body = (raw if raw is not None else json.dumps(doc)).encode()
        data = io.BytesIO(body) if len(body) > 512 * 1024 else body  # aiohttp's advice
        async with self.session.post(self.base + "/api/command", data=data, headers=h) as r:
            return r.status, json.loads(await r.text())

    async def state(self) -> dict[str, Any]:
        async with self.session.get(self.base + "/api/state", headers=self.auth()) as r:
            assert r.status == 200
            doc: dict[str, Any] = await r.json()
            return doc


def run(test: Callable[[Rig], Awaitable[None]], **config: Any) -> None:
    """Start a station, a fake drone and a listener on a fresh group; run ``test``."""

    async def main() -> None:
        key = generate_key()
        group = MulticastConfig.loopback(port=free_udp_port())
        station = Station(
            StationConfig(
                mission=_mission(), key=key, group=group, port=0, resend_s=(0.0,), **config
            )
        )
        heard: list[Any] = []

        def on_listen(opened: Opened, now: float) -> None:
            msg = decode(opened.payload)
            if opened.nonce == station.auth.nonce:
                heard.append(msg)

        listener = MulticastTransport(group, Authenticator(key), on_listen)
        drone = MulticastTransport(group, Authenticator(key))
        await listener.start()
        await drone.start()
        await station.start()
        try:
            async with aiohttp.ClientSession() as session:
                base = station.url.split("/?")[0]
                rig = Rig(station, base, station.config.token, session, drone, heard)
                await asyncio.wait_for(test(rig), timeout=30)
        finally:
            await station.stop()
            listener.close()
            drone.close()

    asyncio.run(main())


async def _drone_states(rig: Rig, count: int = 3, epoch: int = 0) -> None:
    for _ in range(count):
        rig.drone.send(
            encode(StateMessage((8.0, 0.0, 0.0), (0.0, 1.0, 0.0), 0, 1, epoch, FlightPhase.FORMING))
        )
        await asyncio.sleep(0.05)


async def _wait(pred: Callable[[], bool], timeout_s: float = 5.0) -> None:
    for _ in range(int(timeout_s / 0.02)):
        if pred():
            return
        await asyncio.sleep(0.02)
    raise AssertionError("condition not reached")


def test_token_required_everywhere() -> None:
    async def test(rig: Rig) -> None:
        s = rig.session
        for path in ("/api/state", "/api/stream", "/api/config", "/"):
            async with s.get(rig.base + path) as r:
                assert r.status == 401, path
                assert "Bearer" in r.headers.get("WWW-Authenticate", "")
            async with s.get(rig.base + path, headers=rig.auth("wrong")) as r:
                assert r.status == 403, path
            async with s.get(rig.base + path, headers={"Authorization": "Basic eDp5"}) as r:
                assert r.status == 401, path
        # ?token= opens the page only, never the API (nor the live stream)
        async with s.get(rig.base + "/?token=" + rig.token) as r:
            assert r.status == 200 and "encircle station" in await r.text()
            assert r.headers["Referrer-Policy"] == "no-referrer"
        async with s.get(rig.base + "/?token=nope") as r:
            assert r.status == 403
        for path in ("/api/state", "/api/stream"):
            async with s.get(rig.base + path + "?token=" + rig.token) as r:
                assert r.status == 401, path
        # commands without or with a wrong token: refused, nothing sent, nothing changed
        for headers in ({}, rig.auth("wrong")):
            async with s.post(
                rig.base + "/api/command",
                data=json.dumps({"kind": "land"}),
                headers={"Content-Type": "application/json", **headers},
            ) as r:
                assert r.status in (401, 403)
        await asyncio.sleep(0.3)
        assert rig.heard == []
        assert (await rig.state())["command_epoch"] == 0
        # with the token the stream delivers state events
        async with s.get(rig.base + "/api/stream", headers=rig.auth()) as r:
            assert r.status == 200 and r.content_type == "text/event-stream"
            line = await r.content.readline()
            assert line == b"event: state\n"
            data = await r.content.readline()
            assert json.loads(data[len(b"data: ") :])["mode"] == "live"

    run(test)


BAD_COMMANDS = [
    ({"kind": "explode"}, 400, "unknown command kind"),
    ({"kind": "pose", "scale_m": 0}, 400, "scale_m"),
    ({"kind": "pose", "scale_m": -3.0}, 400, "scale_m"),
    ({"kind": "pose", "rotation_deg": "ninety"}, 400, "must be a number"),
    ({"kind": "pose", "reference": {"lat": 123.0}}, 400, "reference.lat"),
    ({"kind": "pose", "tilt": {"axis": [0, 0, 0], "angle_deg": 10}}, 400, "tilt.axis"),
    # 80 degrees about north puts the 8 m circle 7.9 m below C: the ground is 10 m below,
    # so 90 degrees with a 12 m scale reaches 12 m below C - into the ground
    (
        {"kind": "pose", "scale_m": 12.0, "tilt": {"axis": [1, 0, 0], "angle_deg": 90}},
        422,
        "ground",
    ),
    ({"kind": "pose", "reference": {"lat": 48.0}}, 422, "move"),
    ({"kind": "pose", "reference": {"alt_m": 1e308}}, 422, "move"),
    ({"kind": "pose", "rotation_deg": 1e308}, 400, "rotation_deg"),
    ({"kind": "pose", "tilt": {"angle_deg": 720}}, 400, "tilt.angle_deg"),
    ({"kind": "pose"}, 400, "at least one"),
    ({"kind": "pose", "speed": 3}, 400, "unknown key"),
    ({"kind": "land", "now": True}, 400, "unknown key"),
    ({"kind": "follow", "rate_deg_s": 500}, 422, "rate_deg_s"),
    ({"kind": "mission", "csv": "this,is\nnot,a,shape\n"}, 422, "cannot build the shape"),
    ({"kind": "mission", "geojson": "{nope"}, 422, "cannot build the shape"),
    ({"kind": "mission", "builtin": "dodecahedron"}, 422, "cannot build the shape"),
    ({"kind": "mission", "builtin": "pear", "csv": "x"}, 400, "exactly one"),
    ({"kind": "mission", "builtin": "pear", "harmonics": 0}, 400, "harmonics"),
    ([1, 2, 3], 400, "JSON object"),
]


def test_bad_inputs_get_4xx_and_change_nothing() -> None:
    async def test(rig: Rig) -> None:
        await _drone_states(rig)
        before = await rig.state()
        for doc, status, words in BAD_COMMANDS:
            code, body = await rig.post(doc)
            assert code == status, (doc, body)
            assert words in body["error"], (doc, body)
        # NaN is not JSON; neither is garbage
        code, body = await rig.post(None, raw='{"kind": "pose", "scale_m": NaN}')
        assert code == 400 and "NaN" in body["error"]
        code, body = await rig.post(None, raw="{kind: pose")
        assert code == 400 and "not valid JSON" in body["error"]
        code, body = await rig.post(None, raw="[" * 100_000 + "]" * 100_000)
        assert code == 400 and "nested too deeply (more than 64 levels" in body["error"]
        # too large: the body (1 MiB) and an upload (512 KiB)
        code, body = await rig.post({"kind": "mission", "csv": "x" * (1 << 20)})
        assert code == 413 and "1 MiB" in body["error"]
        code, body = await rig.post({"kind": "mission", "csv": "x" * (600 * 1024)})
        assert code == 413 and "upload" in body["error"]
        # CSRF: a form post (wrong content type) or a foreign origin is refused
        code, body = await rig.post({"kind": "hold"}, {"Content-Type": "text/plain"})
        assert code == 415
        code, body = await rig.post({"kind": "hold"}, {"Origin": "http://evil.example"})
        assert code == 403 and "cross-origin" in body["error"]
        await asyncio.sleep(0.3)
        assert rig.heard == [], "a refused command sent something"
        after = await rig.state()
        for key in ("epoch", "command_epoch", "reference", "pose"):
            assert after[key] == before[key], key

    run(test, command_rate_per_s=100.0, command_burst=100)


def test_rate_limit() -> None:
    async def test(rig: Rig) -> None:
        codes = [(await rig.post({"kind": "hold"}))[0] for _ in range(5)]
        assert codes[:3] == [200, 200, 200] and 429 in codes[3:]
        async with rig.session.post(
            rig.base + "/api/command",
            data=json.dumps({"kind": "hold"}),
            headers={"Content-Type": "application/json", **rig.auth()},
        ) as r:
            assert r.status == 429 and int(r.headers["Retry-After"]) >= 1

    run(test, command_rate_per_s=0.1, command_burst=3)


def test_pose_and_commands_reach_the_group_signed() -> None:
    async def test(rig: Rig) -> None:
        await _drone_states(rig)
        code, body = await rig.post(
            {
                "kind": "pose",
                "reference": {"lat": REF.lat_deg + 30 / 111_200, "lon": REF.lon_deg},
                "rotation_deg": 45,
                "scale_m": 9.6,
            }
        )
        assert code == 200 and body["epoch"] == 1
        await _wait(lambda: len(rig.heard) >= 1)
        pose = rig.heard[0]
        assert isinstance(pose, PoseMessage) and pose.epoch == 1
        assert math.isclose(pose.rotation_rad, math.pi / 4) and pose.scale == 9.6
        state = await rig.state()
        assert state["epoch"] == 1 and state["fleet"]["adopted"] == 0
        # the drone re-broadcasts the pose it adopted: the station sees epoch 1 adopted
        rig.drone.send(encode(pose))
        await _drone_states(rig, epoch=0)
        state = await rig.state()
        assert state["drones"][0]["epoch"] == 1 and state["fleet"]["adopted"] == 1

        code, body = await rig.post({"kind": "land"})
        assert code == 200 and body["epoch"] == 2
        code, body = await rig.post({"kind": "follow", "rate_deg_s": 2.0})
        assert code == 200 and body["epoch"] == 3
        await _wait(lambda: len(rig.heard) >= 3)
        land, follow = rig.heard[1], rig.heard[2]
        assert isinstance(land, CommandMessage) and land.kind is CommandKind.LAND
        assert isinstance(follow, CommandMessage) and follow.kind is CommandKind.FOLLOW_SPEED
        assert math.isclose(follow.rate_rad_s, math.radians(2.0))
        assert (await rig.state())["command_epoch"] == 3

    run(test)


def test_mission_upload_is_chunked_and_reassembles() -> None:
    csv_text = "beta_deg,distance_m\n" + "".join(
        f"{b},{10 + 2 * math.cos(math.radians(3 * b)):.4f}\n" for b in range(0, 360, 5)
    )

    async def test(rig: Rig) -> None:
        code, body = await rig.post({"kind": "mission", "csv": csv_text, "harmonics": 10})
        assert code == 200, body
        code, body2 = await rig.post({"kind": "mission", "builtin": "pear", "harmonics": 200})
        assert code == 200 and body2["epoch"] == body["epoch"] + 1 and body2["datagrams"] > 1
        await _wait(lambda: len(rig.heard) >= body["datagrams"] + body2["datagrams"])
        r = MissionReassembler()
        adopted = [
            out
            for m in rig.heard
            if isinstance(m, MissionChunkMessage) and (out := r.feed(m, 0.0)) is not None
        ]
        assert [type(a) for a in adopted] == [MissionAdopted, MissionAdopted]
        assert isinstance(adopted[1], MissionAdopted)
        assert dumps_mission(adopted[1].mission) == dumps_mission(rig.station.view.mission)
        assert adopted[1].mission.source["name"] == "pear"
        state = await rig.state()
        assert state["epoch"] == body2["epoch"]

    run(test)


def test_replay_station_refuses_commands(tmp_path: Any) -> None:
    from encircle.station.replay import load_replay

    async def main() -> None:
        d = tmp_path / "rec"
        d.mkdir()
        from encircle.sim.outputs import CSV_COLUMNS

        rows = [
            f"{t:.2f},{i},{i},2,{n:.3f},0,-1,0,0,0,0,{REF.lat_deg + n / 111_200:.8f},"
            f"{REF.lon_deg:.8f},{REF.alt_m:.3f}"
            for t in (0.0, 0.5, 1.0)
            for i, n in ((0, 8.0 * t), (1, -8.0 * t))
        ]
        (d / "trajectory.csv").write_text(",".join(CSV_COLUMNS) + "\n" + "\n".join(rows) + "\n")
        (d / "mission.toml").write_text(dumps_mission(_mission()))
        station = Station(StationConfig(mission=_mission(), port=0, replay=load_replay(d)))
        await station.start()
        try:
            async with aiohttp.ClientSession() as s:
                base = station.url.split("/?")[0]
                h = {"Authorization": f"Bearer {station.config.token}"}
                async with s.get(base + "/api/state?t=1.0", headers=h) as r:
                    doc = await r.json()
                assert doc["mode"] == "replay" and len(doc["drones"]) == 2
                assert doc["fleet"]["formation_rms_m"] < 0.05  # at t = 1 they sit on the circle
                assert doc["replay"]["duration_s"] == 1.0 and len(doc["drones"][0]["trail"]) >= 1
                async with s.get(base + "/api/state?t=nan", headers=h) as r:
                    assert r.status == 400
                async with s.post(
                    base + "/api/command",
                    data=json.dumps({"kind": "hold"}),
                    headers={**h, "Content-Type": "application/json"},
                ) as r:
                    assert r.status == 409
                async with s.get(base + "/api/state?t=1.0") as r:
                    assert r.status == 401
        finally:
            await station.stop()

    asyncio.run(main())

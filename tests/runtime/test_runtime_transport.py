"""Authenticated multicast on loopback: delivery, echoes, hostile datagrams."""

from __future__ import annotations

import asyncio
import random

import pytest

from encircle.runtime.security import Authenticator, Opened
from encircle.runtime.transport import (
    MulticastConfig,
    MulticastTransport,
    TransportError,
    parse_group,
)

pytestmark = pytest.mark.network

KEY = bytes(range(32))


def _config(port: int) -> MulticastConfig:
    return MulticastConfig.loopback(port=port)


def _free_port() -> int:
    from encircle.runtime.fleet import free_udp_port

    return free_udp_port()


async def _exchange(
    port: int,
) -> tuple[list[bytes], list[bytes], MulticastTransport, MulticastTransport]:
    got_a: list[bytes] = []
    got_b: list[bytes] = []
    a = MulticastTransport(_config(port), Authenticator(KEY), lambda o, t: got_a.append(o.payload))
    b = MulticastTransport(_config(port), Authenticator(KEY), lambda o, t: got_b.append(o.payload))
    await a.start()
    await b.start()
    try:
        for i in range(5):
            a.send(b"from-a-%d" % i)
        b.send(b"from-b")
        # hostile traffic from a third socket: forged, garbage, replay of a genuine one
        evil = MulticastTransport(_config(port), Authenticator(bytes(32)), None)
        await evil.start()
        evil.send(b"forged")
        evil.send_raw(b"\x00" * 50)
        evil.send_raw(b"\x01\x02")  # too short
        genuine = Authenticator(KEY).seal(b"once")
        evil.send_raw(genuine)
        evil.send_raw(genuine)
        for _ in range(100):  # bounded wait (<= 2 s)
            if len(got_b) >= 6 and len(got_a) >= 2:
                break
            await asyncio.sleep(0.02)
        await asyncio.sleep(0.1)
        evil.close()
    finally:
        a.close()
        b.close()
    return got_a, got_b, a, b


def test_loopback_delivery_echo_and_rejection() -> None:
    got_a, got_b, a, b = asyncio.run(_exchange(_free_port()))
    assert got_b == [b"from-a-%d" % i for i in range(5)] + [b"once"]
    assert got_a == [b"from-b", b"once"]
    # own datagrams come back over the loop but are recognised by the nonce
    assert a.auth.echoes == 5 and b.auth.echoes == 1
    for t in (a, b):
        c = t.counters()
        assert c["rejected_by_reason"] == {
            "oversize": 0,
            "truncated": 1,
            "malformed": 1,
            "foreign_fleet": 1,  # sealed under another key: another fleet's key id
            "bad_tag": 0,
            "stale": 0,
            "replay": 1,
        }
        assert c["rejected"] == 4


def test_handler_exception_is_contained() -> None:
    async def run(port: int) -> MulticastTransport:
        def boom(o: Opened, t: float) -> None:
            raise RuntimeError("bad handler")

        rx = MulticastTransport(_config(port), Authenticator(KEY), boom)
        tx = MulticastTransport(_config(port), Authenticator(KEY), None)
        await rx.start()
        await tx.start()
        tx.send(b"x")
        for _ in range(100):
            if rx.handler_errors:
                break
            await asyncio.sleep(0.02)
        rx.close()
        tx.close()
        return rx

    assert asyncio.run(run(_free_port())).handler_errors == 1


def test_config_validation() -> None:
    with pytest.raises(TransportError, match="not an IPv4 multicast"):
        MulticastConfig(group="10.0.0.1")
    with pytest.raises(TransportError, match="port"):
        MulticastConfig(port=0)
    with pytest.raises(TransportError, match="bad address"):
        MulticastConfig(interface="nowhere")
    assert parse_group("239.1.2.3:5000") == ("239.1.2.3", 5000)
    assert parse_group("239.1.2.3") == ("239.1.2.3", 14650)
    with pytest.raises(TransportError):
        parse_group("239.1.2.3:x")


def test_send_before_start_raises() -> None:
    t = MulticastTransport(_config(_free_port()), Authenticator(KEY, nonce=random.randbytes(8)))
    with pytest.raises(TransportError, match="not started"):
        t.send(b"x")


def test_paused_reader_keeps_datagrams_for_the_next_drain() -> None:
    """Paused: nothing is handled on arrival, one drain reads the whole backlog in order;
    resumed: arrivals are handled by the reader again."""

    async def run(port: int) -> tuple[list[bytes], list[bytes], list[bytes], tuple[int, int]]:
        got: list[bytes] = []
        rx = MulticastTransport(
            _config(port), Authenticator(KEY), lambda o, t: got.append(o.payload)
        )
        tx = MulticastTransport(_config(port), Authenticator(KEY), None)
        await rx.start()
        await tx.start()
        try:
            assert rx.reading
            rx.pause()
            assert not rx.reading
            for i in range(5):
                tx.send(b"p%d" % i)
            await asyncio.sleep(0.2)  # the loop runs: a reader would have read them
            while_paused = list(got)
            first = rx.drain(limit=2)  # bounded: the rest stays queued
            read = (first, rx.drain())
            drained = list(got)
            rx.resume()
            tx.send(b"live")
            for _ in range(100):  # bounded wait (<= 2 s)
                if len(got) > len(drained):
                    break
                await asyncio.sleep(0.02)
            return while_paused, drained, got[len(drained) :], read
        finally:
            rx.close()
            tx.close()

    while_paused, drained, live, read = asyncio.run(run(_free_port()))
    assert while_paused == []
    assert drained == [b"p%d" % i for i in range(5)] and read == (2, 3)
    assert live == [b"live"]

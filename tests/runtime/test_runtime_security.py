"""Datagram authentication: exact bytes, tampering, replay window, key files, key ids,
oversize datagrams and clock-skew measurement."""

from __future__ import annotations

import hashlib
import hmac
import os
import stat
import struct

import pytest
from hypothesis import given
from hypothesis import strategies as st

from encircle.runtime.security import (
    HEADER_SIZE,
    MAX_DATAGRAM,
    MAX_FOREIGN_FLEETS,
    MAX_PAYLOAD,
    OVERHEAD,
    TAG_SIZE,
    WINDOW,
    Authenticator,
    KeyFileError,
    derive_key_id,
    parse_key,
    read_key_file,
    write_key_file,
)

KEY = bytes(range(32))
NONCE_A = b"AAAAAAAA"
NONCE_B = b"BBBBBBBB"


class Clock:
    def __init__(self, t: float = 1_700_000_000.0) -> None:
        self.t = t

    def __call__(self) -> float:
        return self.t


def pair(clock: Clock | None = None) -> tuple[Authenticator, Authenticator, Clock]:
    c = clock or Clock()
    return Authenticator(KEY, clock=c, nonce=NONCE_A), Authenticator(KEY, clock=c, nonce=NONCE_B), c


def test_exact_bytes() -> None:
    clock = Clock(1_700_000_000.25)
    a = Authenticator(KEY, clock=clock, nonce=NONCE_A)
    data = a.seal(b"hi")
    mac_key = hmac.new(KEY, b"encircle datagram v1", hashlib.sha256).digest()
    key_id = hmac.new(KEY, b"encircle key id v1", hashlib.sha256).digest()[:4]
    assert key_id == derive_key_id(KEY) == a.key_id
    head = b"\xe5\xc1\x02\x00" + key_id + NONCE_A + struct.pack(">QIH", 1_700_000_000_250_000, 1, 2)
    body = head + b"hi"
    assert data == body + hmac.new(mac_key, body, hashlib.sha256).digest()[:16]
    assert len(data) == OVERHEAD + 2 and TAG_SIZE * 8 >= 128 and HEADER_SIZE == 30
    assert OVERHEAD == 46 and MAX_PAYLOAD + OVERHEAD == MAX_DATAGRAM == 1400


def test_roundtrip_and_echo() -> None:
    a, b, _ = pair()
    d = a.seal(b"payload")
    opened = b.open(d)
    assert opened is not None and opened.payload == b"payload" and opened.nonce == NONCE_A
    assert a.open(d) is None and a.echoes == 1 and a.rejected_total == 0


def test_replay_rejected_exactly_once() -> None:
    a, b, _ = pair()
    d = a.seal(b"x")
    assert b.open(d) is not None
    assert b.open(d) is None
    assert b.rejected["replay"] == 1


def test_reordering_within_window_accepted_outside_rejected() -> None:
    a, b, _ = pair()
    sealed = [a.seal(bytes([i])) for i in range(WINDOW + 10)]
    assert b.open(sealed[-1]) is not None
    # within the window: accepted once, in any order
    for d in reversed(sealed[-WINDOW:-1]):
        assert b.open(d) is not None
    for d in sealed[-WINDOW:]:
        assert b.open(d) is None
    # older than the window: rejected
    for d in sealed[:10]:
        assert b.open(d) is None
    assert b.rejected["replay"] == WINDOW + 10


def test_stale_timestamp_rejected() -> None:
    a, b, clock = pair()
    d = a.seal(b"x")
    clock.t += 5.1
    assert b.open(d) is None and b.rejected["stale"] == 1
    clock.t -= 10.2
    assert b.open(d) is None and b.rejected["stale"] == 2


def test_replay_after_stream_expiry_is_stale() -> None:
    a, b, clock = pair()
    d = a.seal(b"x")
    assert b.open(d) is not None
    clock.t += 11.0  # stream forgotten after 2 * max_skew
    b.open(a.seal(b"y"))  # triggers expiry
    assert b.open(d) is None and b.rejected["stale"] == 1


def test_another_fleet_is_recognised_not_a_bad_tag() -> None:
    c = Clock()
    other = Authenticator(bytes(32), clock=c, nonce=NONCE_A)
    b = Authenticator(KEY, clock=c, nonce=NONCE_B)
    assert other.key_id != b.key_id
    assert b.open(other.seal(b"x")) is None
    c.t += 2.0
    assert b.open(other.seal(b"y")) is None
    assert b.rejected["foreign_fleet"] == 2 and b.rejected["bad_tag"] == 0
    (heard,) = b.foreign_fleets()
    assert heard.key_id == other.key_id and heard.datagrams == 2
    assert heard.first_heard_s == 1_700_000_000.0 and heard.last_heard_s == 1_700_000_002.0
    c.t += 10.0
    assert b.foreign_fleets(within_s=5.0) == [] and len(b.foreign_fleets(within_s=20.0)) == 1


def test_forgery_with_our_key_id_is_a_bad_tag() -> None:
    """An attacker copies our key id but has not got the key: bad_tag, no foreign fleet."""
    c = Clock()
    b = Authenticator(KEY, clock=c, nonce=NONCE_B)
    forged = bytearray(Authenticator(bytes(32), clock=c, nonce=NONCE_A).seal(b"x"))
    forged[4:8] = b.key_id
    assert b.open(bytes(forged)) is None
    assert b.rejected["bad_tag"] == 1 and b.rejected["foreign_fleet"] == 0
    assert b.foreign_fleets() == []


def test_foreign_key_ids_are_bounded() -> None:
    c = Clock()
    b = Authenticator(KEY, clock=c, nonce=NONCE_B)
    for i in range(MAX_FOREIGN_FLEETS + 10):
        c.t += 0.001
        b.open(Authenticator(i.to_bytes(32, "big"), clock=c, nonce=NONCE_A).seal(b"x"))
    assert len(b.foreign_fleets()) == MAX_FOREIGN_FLEETS
    assert b.rejected["foreign_fleet"] == MAX_FOREIGN_FLEETS + 10


def test_oversize_rejected_before_any_crypto(monkeypatch: pytest.MonkeyPatch) -> None:
    a, b, _ = pair()
    calls: list[int] = []
    real = hmac.digest

    def counting(key: bytes, msg: bytes, digest: str) -> bytes:
        calls.append(len(msg))
        return real(key, msg, digest)

    monkeypatch.setattr(hmac, "digest", counting)
    assert b.open(a.seal(b"p" * MAX_PAYLOAD)) is not None  # the largest valid one passes
    huge = a.seal(b"z") + b"\x00" * (65_000)
    calls.clear()
    assert b.open(huge) is None and b.open(b"\x00" * (MAX_DATAGRAM + 1)) is None
    assert b.rejected["oversize"] == 2 and calls == []


def test_clock_offset_measured_on_stale_datagrams() -> None:
    """Our clock is 30 s ahead of three peers: every datagram is stale, and the
    Authenticator measures -30 s with the three peers agreeing."""
    peers = Clock()
    ours = Clock(peers.t + 30.0)
    me = Authenticator(KEY, clock=ours, nonce=b"MEMEMEME")
    senders = [Authenticator(KEY, clock=peers, nonce=bytes([65 + i]) * 8) for i in range(3)]
    for _ in range(2):
        for s in senders:
            assert me.open(s.seal(b"x")) is None
        peers.t += 0.1
        ours.t += 0.1
    assert me.rejected["stale"] == 6 and me.accepted == 0
    est = me.clock_offset()
    assert est.peers == 3 and est.agreeing == 3 and est.skewed
    assert est.offset_s == pytest.approx(-30.0, abs=1e-6)


def test_clock_offset_one_skewed_peer_is_outvoted() -> None:
    """A peer 30 s ahead does not make us believe our clock is off."""
    c = Clock()
    ahead = Clock(c.t + 30.0)
    me = Authenticator(KEY, clock=c, nonce=b"MEMEMEME")
    good = [Authenticator(KEY, clock=c, nonce=bytes([65 + i]) * 8) for i in range(2)]
    bad = Authenticator(KEY, clock=ahead, nonce=b"ZZZZZZZZ")
    for s in [*good, bad]:
        me.open(s.seal(b"x"))
    est = me.clock_offset()
    assert est.peers == 3 and est.agreeing == 2 and est.offset_s == 0.0 and not est.skewed
    assert me.accepted == 2 and me.rejected["stale"] == 1


def test_clock_offset_ignores_replays_and_forgets_old_peers() -> None:
    peer_clock = Clock()
    ours = Clock(peer_clock.t)
    me = Authenticator(KEY, clock=ours, nonce=b"MEMEMEME", clock_horizon_s=30.0)
    peer = Authenticator(KEY, clock=peer_clock, nonce=NONCE_A)
    old = peer.seal(b"old")
    peer_clock.t += 1.0
    ours.t += 1.0
    assert me.open(peer.seal(b"new")) is not None
    ours.t += 10.0  # the old datagram, replayed later: stale, but it must not move the offset
    assert me.open(old) is None
    assert me.clock_offset().offset_s == pytest.approx(0.0, abs=1e-6)
    ours.t += 31.0
    assert me.clock_offset().peers == 0 and not me.clock_offset().skewed


def test_truncated_and_garbage() -> None:
    a, b, _ = pair()
    d = a.seal(b"hello")
    assert b.open(d[:-1]) is None
    assert b.open(d[:10]) is None
    assert b.open(b"") is None
    assert b.open(d + b"\x00") is None
    assert b.rejected["truncated"] == 3 and b.rejected["malformed"] == 1
    assert b.open(d) is not None  # the genuine one still passes


@given(st.integers(min_value=0, max_value=OVERHEAD + 3), st.integers(min_value=0, max_value=7))
def test_any_single_bit_flip_rejected(index: int, bit: int) -> None:
    a, b, _ = pair()
    d = bytearray(a.seal(b"abcd"))
    d[index] ^= 1 << bit
    assert b.open(bytes(d)) is None
    assert b.rejected_total == 1 and b.accepted == 0
    assert b.clock_offset().peers == 0  # nothing measured on a rejected datagram


@given(st.binary(max_size=200))
def test_random_bytes_never_accepted(data: bytes) -> None:
    _, b, _ = pair()
    assert b.open(data) is None


def test_key_file_roundtrip_and_mode(tmp_path: os.PathLike[str]) -> None:
    path = os.path.join(tmp_path, "fleet.key")
    key = write_key_file(path)
    assert stat.S_IMODE(os.stat(path).st_mode) == 0o600
    assert read_key_file(path) == key and len(key) == 32
    os.chmod(path, 0o644)
    with pytest.raises(KeyFileError, match="chmod 600"):
        read_key_file(path)
    with pytest.raises(KeyFileError, match="cannot read"):
        read_key_file(os.path.join(tmp_path, "missing.key"))


def test_parse_key_errors() -> None:
    with pytest.raises(KeyFileError, match="one line"):
        parse_key("# only a comment\n")
    with pytest.raises(KeyFileError, match="hexadecimal"):
        parse_key("zz" * 32)
    with pytest.raises(KeyFileError, match="16 bytes"):
        parse_key("00" * 16)

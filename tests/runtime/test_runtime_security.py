"""Datagram authentication: exact bytes, tampering, replay window, key files."""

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
    OVERHEAD,
    TAG_SIZE,
    WINDOW,
    Authenticator,
    KeyFileError,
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
    head = b"\xe5\xc1\x01\x00" + NONCE_A + struct.pack(">QIH", 1_700_000_000_250_000, 1, 2)
    body = head + b"hi"
    assert data == body + hmac.new(mac_key, body, hashlib.sha256).digest()[:16]
    assert len(data) == OVERHEAD + 2 and TAG_SIZE * 8 >= 128 and HEADER_SIZE == 26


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


def test_wrong_key_rejected() -> None:
    c = Clock()
    a = Authenticator(bytes(32), clock=c, nonce=NONCE_A)
    b = Authenticator(KEY, clock=c, nonce=NONCE_B)
    assert b.open(a.seal(b"x")) is None and b.rejected["bad_tag"] == 1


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

"""Wire format: exact bytes, round trips, and garbage only ever raising ProtocolError."""

from __future__ import annotations

import struct

import pytest
from hypothesis import given
from hypothesis import strategies as st

from encircle.errors import ProtocolError
from encircle.protocol import (
    BeatMessage,
    ClaimMessage,
    DynamicMessage,
    DynamicType,
    FullMessage,
    LeaveMessage,
    PoseMessage,
    StateMessage,
    StaticMessage,
    decode,
    encode,
)
from encircle.protocol.messages import bitset_to_int

HEADER = "ec04"


def test_static_exact_bytes() -> None:
    msg = StaticMessage(
        2, (True, False, True, True, False, False, False, False, True), 0x0102030405060708
    )
    # magic, version, kind 1 | position u16 | N u16 | nonce u64 | bitset LSB-first
    expected = bytes.fromhex(HEADER + "01" + "0002" + "0009" + "0102030405060708" + "0d01")
    assert encode(msg) == expected
    assert decode(expected) == msg


def test_dynamic_exact_bytes() -> None:
    msg = DynamicMessage(DynamicType.UPDATE, 1, (True, True, False))
    expected = bytes.fromhex(HEADER + "02" + "03" + "0001" + "0003" + "03")
    assert encode(msg) == expected
    assert decode(expected) == msg


def test_claim_exact_bytes() -> None:
    msg = ClaimMessage(0xAABBCCDDEEFF0011, 3, 7, 1.5)
    expected = bytes.fromhex(HEADER + "03" + "aabbccddeeff0011" + "00000003" + "00000007" + "0096")
    assert encode(msg) == expected
    assert decode(expected) == msg


def test_full_exact_bytes() -> None:
    msg = FullMessage(1, 0, 2, 0.0, 0xFFFF, ((1, 0, 2), (5, 1, 9)), ((7, 3),))
    expected = bytes.fromhex(
        HEADER
        + "04"
        + "0000000000000001"  # token
        + "00000000"  # seq
        + "00000002"  # beat
        + "0000"  # settled age (cs)
        + "000000000000ffff"  # digest
        + "0002"  # entries
        + "0001"  # tombstones
        + "0000000000000001"
        + "00000000"
        + "00000002"
        + "0000000000000005"
        + "00000001"
        + "00000009"
        + "0000000000000007"
        + "00000003"
    )
    assert encode(msg) == expected
    assert decode(expected) == msg


def test_beat_leave_exact_bytes() -> None:
    beat = BeatMessage(1, 0, 4, 2.25, 9, 3, 1, 0b101)
    expected = bytes.fromhex(
        HEADER
        + "05"
        + "0000000000000001"
        + "00000000"
        + "00000004"
        + "00e1"
        + "0000000000000009"
        + "0003"
        + "00000001"
        + "00"  # relayed levels
        + "05"
    )
    assert encode(beat) == expected
    assert decode(expected) == beat
    # the alive bitset is an int of ``count`` bits, checked both ways
    for bad_alive in (0b1000, -1, True):
        with pytest.raises(ProtocolError, match="alive"):
            encode(BeatMessage(1, 0, 4, 2.25, 9, 3, 1, bad_alive))
    with pytest.raises(ProtocolError, match="beyond its length"):
        decode(expected[:-1] + bytes([0b1101]))
    leave = LeaveMessage(1, 2, 3)
    assert encode(leave) == bytes.fromhex(
        HEADER + "06" + "0000000000000001" + "00000002" + "00000003"
    )


def test_state_and_pose_exact_bytes() -> None:
    state = StateMessage((1.0, -2.0, -30.0), (0.5, 0.0, 0.0), 4, 10)
    expected = (
        bytes.fromhex(HEADER + "10")
        + struct.pack(">6dii", 1.0, -2.0, -30.0, 0.5, 0.0, 0.0, 4, 10)
        + bytes.fromhex("00000000" + "00" + "00" + "ff" + "ffff")
    )  # epoch 0, phase/failsafe 0, battery and yaw unknown
    assert encode(state) == expected
    assert decode(expected) == state
    unknown = StateMessage((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), None, None)
    assert encode(unknown)[-17:-9] == b"\xff" * 8  # -1, -1
    assert decode(encode(unknown)) == unknown
    pose = PoseMessage(3, 1.5, 0.25, (1.0, 0.0, 0.0), 0.1, 48.0, 2.0, 100.0)
    expected = bytes.fromhex(HEADER + "11") + struct.pack(
        ">I9d", 3, 1.5, 0.25, 1.0, 0.0, 0.0, 0.1, 48.0, 2.0, 100.0
    )
    assert encode(pose) == expected
    assert decode(expected) == pose


@pytest.mark.parametrize(
    "data",
    [
        b"",
        b"\xec",
        b"\xec\x04",
        b"\xed\x04\x03" + bytes(18),  # bad magic
        b"\xec\x01\x03" + bytes(18),  # version 1 (before the state fields grew)
        b"\xec\x02\x05" + bytes(33),  # version 2 (a BEAT before relayed liveness)
        b"\xec\x03\x07" + bytes(36),  # version 3 (before a FULL could travel in parts)
        b"\xec\x04\x63",  # unknown kind
        bytes.fromhex(HEADER + "01" + "0002" + "0009" + "0102030405060708" + "0d"),  # short
        bytes.fromhex(HEADER + "01" + "0002" + "0009" + "0102030405060708" + "0d03"),  # bit 9
        bytes.fromhex(HEADER + "01" + "0009" + "0009" + "0102030405060708" + "0d01"),  # pos>=N
        bytes.fromhex(HEADER + "02" + "09" + "0001" + "0003" + "03"),  # bad dynamic type
        bytes.fromhex(HEADER + "03" + "aabbccddeeff0011" + "00000003" + "00000007" + "009600"),
        bytes.fromhex(HEADER + "10") + struct.pack(">6dii", float("nan"), 0, 0, 0, 0, 0, 1, 2),
        bytes.fromhex(HEADER + "10") + struct.pack(">6dii", 0, 0, 0, 0, 0, 0, -5, 2),
    ],
)
def test_malformed_raises_protocol_error(data: bytes) -> None:
    with pytest.raises(ProtocolError):
        decode(data)


def test_unencodable_raises_protocol_error() -> None:
    with pytest.raises(ProtocolError):
        encode(StaticMessage(5, (True, False), 1))
    with pytest.raises(ProtocolError):
        encode(ClaimMessage(-1, 0, 0))
    with pytest.raises(ProtocolError):
        encode(StateMessage((float("inf"), 0.0, 0.0), (0.0, 0.0, 0.0), None, None))
    with pytest.raises(ProtocolError):
        encode("not a message")  # type: ignore[arg-type]


u64 = st.integers(0, 2**64 - 1)
u32 = st.integers(0, 2**32 - 1)
age = st.integers(0, 0xFFFF).map(lambda cs: cs / 100.0)
finite = st.floats(allow_nan=False, allow_infinity=False, width=64)
bits = st.lists(st.booleans(), min_size=1, max_size=300).map(tuple)


@st.composite
def messages(draw: st.DrawFn) -> object:
    kind = draw(
        st.sampled_from(["static", "dynamic", "claim", "full", "beat", "leave", "state", "pose"])
    )
    if kind == "static":
        b = draw(bits)
        return StaticMessage(draw(st.integers(0, len(b) - 1)), b, draw(u64))
    if kind == "dynamic":
        b = draw(bits)
        return DynamicMessage(
            draw(st.sampled_from(list(DynamicType))), draw(st.integers(0, len(b) - 1)), b
        )
    if kind == "claim":
        return ClaimMessage(draw(u64), draw(u32), draw(u32), draw(age))
    if kind == "full":
        entries = tuple(draw(st.lists(st.tuples(u64, u32, u32), max_size=20)))
        tombs = tuple(draw(st.lists(st.tuples(u64, u32), max_size=5)))
        return FullMessage(draw(u64), draw(u32), draw(u32), draw(age), draw(u64), entries, tombs)
    if kind == "beat":
        b = draw(bits)
        return BeatMessage(
            draw(u64),
            draw(u32),
            draw(u32),
            draw(age),
            draw(u64),
            len(b),
            draw(u32),
            bitset_to_int(b),
        )
    if kind == "leave":
        return LeaveMessage(draw(u64), draw(u32), draw(u32))
    if kind == "state":
        slot = draw(st.none() | st.integers(0, 2**31 - 1))
        size = draw(st.none() | st.integers(0, 2**31 - 1))
        return StateMessage(
            (draw(finite), draw(finite), draw(finite)),
            (draw(finite), draw(finite), draw(finite)),
            slot,
            size,
        )
    return PoseMessage(
        draw(u32),
        draw(finite),
        draw(finite),
        (draw(finite), draw(finite), draw(finite)),
        draw(finite),
        draw(finite),
        draw(finite),
        draw(finite),
    )


@given(messages())
def test_round_trip(msg: object) -> None:
    data = encode(msg)  # type: ignore[arg-type]
    assert decode(data) == msg
    assert encode(decode(data)) == data


@given(st.binary(max_size=200))
def test_random_bytes_only_raise_protocol_error(data: bytes) -> None:
    try:
        out = decode(data)
    except ProtocolError:
        return
    assert encode(out) == data  # anything that decodes is a canonical datagram


@given(messages(), st.data())
def test_mutated_datagrams_only_raise_protocol_error(msg: object, data: st.DataObject) -> None:
    raw = bytearray(encode(msg))  # type: ignore[arg-type]
    op = data.draw(st.sampled_from(["flip", "truncate", "extend"]))
    if op == "flip":
        i = data.draw(st.integers(0, len(raw) - 1))
        raw[i] ^= data.draw(st.integers(1, 255))
    elif op == "truncate":
        raw = raw[: data.draw(st.integers(0, len(raw) - 1))]
    else:
        raw += data.draw(st.binary(min_size=1, max_size=8))
    try:
        out = decode(bytes(raw))
    except ProtocolError:
        return
    assert encode(out) == bytes(raw)  # whatever decodes is canonical

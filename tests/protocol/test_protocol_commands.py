"""Operator kinds on the wire (exact bytes, round trips, strict decoding) and the
mission chunker / reassembler."""

from __future__ import annotations

import hashlib
import math
import random
import struct

import pytest
from hypothesis import given
from hypothesis import strategies as st

from encircle.errors import MissionError, ProtocolError
from encircle.geo import Reference
from encircle.mission import Mission, dumps_mission
from encircle.protocol.commands import (
    MissionAdopted,
    MissionReassembler,
    MissionRefused,
    RefusalReason,
    mission_chunks,
)
from encircle.protocol.messages import (
    CHUNK_DATA,
    MAX_MISSION_BYTES,
    CommandKind,
    CommandMessage,
    Failsafe,
    FlightPhase,
    MissionChunkMessage,
    StateMessage,
    decode,
    encode,
)
from encircle.shapes import Pose, builtin

HEADER = "ec04"


def test_state_with_new_fields_exact_bytes() -> None:
    msg = StateMessage(
        (1.0, 2.0, -3.0),
        (0.0, 0.5, 0.0),
        1,
        3,
        7,
        FlightPhase.HOLDING,
        Failsafe.ALL_NEIGHBOURS_LOST,
        64,
        math.radians(123.45),
    )
    expected = (
        bytes.fromhex(HEADER + "10")
        + struct.pack(">6dii", 1.0, 2.0, -3.0, 0.0, 0.5, 0.0, 1, 3)
        + bytes.fromhex("00000007" + "05" + "03" + "40" + "3039")  # yaw 12345 cdeg
    )
    assert encode(msg) == expected
    assert decode(expected) == msg
    # the old constructor call still works: the new fields have defaults
    old = StateMessage((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), None, None)
    assert old.mission_epoch == 0 and old.phase is FlightPhase.UNKNOWN
    assert old.failsafe is Failsafe.NONE and old.battery_pct is None and old.yaw_rad is None
    assert encode(old)[-5:] == b"\x00\x00\xff\xff\xff"


def test_command_exact_bytes() -> None:
    msg = CommandMessage(9, CommandKind.FOLLOW_SPEED, 1_700_000_000.25, 0.01)
    expected = bytes.fromhex(HEADER + "12" + "00000009" + "05") + struct.pack(
        ">dQ", 0.01, 1_700_000_000_250_000
    )
    assert encode(msg) == expected
    assert decode(expected) == msg
    land = CommandMessage(10, CommandKind.LAND, 1_700_000_001.0)
    assert encode(land) == bytes.fromhex(HEADER + "12" + "0000000a" + "02") + struct.pack(
        ">dQ", 0.0, 1_700_000_001_000_000
    )


def test_mission_chunk_exact_bytes() -> None:
    data = b"format = 1\n"
    digest = hashlib.sha256(data).digest()
    msg = MissionChunkMessage(3, 0, 1, len(data), digest, data)
    expected = (
        bytes.fromhex(HEADER + "13" + "00000003" + "0000" + "0001" + "0000000b") + digest + data
    )
    assert encode(msg) == expected
    assert decode(expected) == msg


def _state_body(phase: int = 0, failsafe: int = 0, battery: int = 255, yaw: int = 0) -> bytes:
    return (
        bytes.fromhex(HEADER + "10")
        + struct.pack(">6dii", 0, 0, 0, 0, 0, 0, 1, 2)
        + struct.pack(">IBBBH", 0, phase, failsafe, battery, yaw)
    )


@pytest.mark.parametrize(
    "data",
    [
        _state_body()[:-1],  # short
        _state_body() + b"\x00",  # long
        bytes.fromhex("ec01" + "10") + struct.pack(">6dii", 0, 0, 0, 0, 0, 0, 1, 2),  # v1 state
        _state_body(phase=99),
        _state_body(failsafe=77),
        _state_body(battery=101),
        _state_body(yaw=36000),
        bytes.fromhex(HEADER + "12" + "00000001" + "09") + struct.pack(">dQ", 0.0, 1),  # kind
        bytes.fromhex(HEADER + "12" + "00000001" + "02") + struct.pack(">dQ", 0.5, 1),  # rate
        bytes.fromhex(HEADER + "12" + "00000001" + "05") + struct.pack(">dQ", float("nan"), 1),
        bytes.fromhex(HEADER + "12" + "00000001" + "05") + struct.pack(">dQ", 5.0, 1),  # fast
        bytes.fromhex(HEADER + "12" + "00000001" + "02") + struct.pack(">dQ", 0.0, 1) + b"\0",
        # chunk: count inconsistent with the length, index >= count, short data, huge total
        bytes.fromhex(HEADER + "13" + "00000001" + "0000" + "0002" + "0000000b")
        + bytes(32)
        + bytes(11),
        bytes.fromhex(HEADER + "13" + "00000001" + "0001" + "0001" + "0000000b")
        + bytes(32)
        + bytes(11),
        bytes.fromhex(HEADER + "13" + "00000001" + "0000" + "0001" + "0000000b")
        + bytes(32)
        + bytes(10),
        bytes.fromhex(HEADER + "13" + "00000001" + "0000" + "ffff" + "7fffffff")
        + bytes(32)
        + bytes(CHUNK_DATA),
        bytes.fromhex(HEADER + "13" + "00000001" + "0000" + "0000" + "00000000") + bytes(32),
    ],
)
def test_malformed_operator_kinds_raise_protocol_error(data: bytes) -> None:
    with pytest.raises(ProtocolError):
        decode(data)


def test_unencodable_operator_kinds() -> None:
    with pytest.raises(ProtocolError):
        encode(CommandMessage(1, CommandKind.HOLD, 1.0, 0.1))  # rate on a HOLD
    with pytest.raises(ProtocolError):
        encode(CommandMessage(-1, CommandKind.HOLD, 1.0))
    with pytest.raises(ProtocolError):
        encode(CommandMessage(1, CommandKind.HOLD, -5.0))
    with pytest.raises(ProtocolError):
        encode(StateMessage((0.0,) * 3, (0.0,) * 3, 1, 2, battery_pct=150))  # type: ignore[arg-type]
    with pytest.raises(ProtocolError):
        encode(MissionChunkMessage(1, 0, 1, 3, bytes(31), b"abc"))


u32 = st.integers(0, 2**32 - 1)
finite = st.floats(allow_nan=False, allow_infinity=False, width=64)


@st.composite
def operator_messages(draw: st.DrawFn) -> object:
    kind = draw(st.sampled_from(["state", "command", "chunk"]))
    if kind == "state":
        return StateMessage(
            (draw(finite), draw(finite), draw(finite)),
            (draw(finite), draw(finite), draw(finite)),
            draw(st.none() | st.integers(0, 2**31 - 1)),
            draw(st.none() | st.integers(0, 2**31 - 1)),
            draw(u32),
            draw(st.sampled_from(list(FlightPhase))),
            draw(st.sampled_from(list(Failsafe))),
            draw(st.none() | st.integers(0, 100)),
            draw(st.none() | st.integers(0, 35999).map(lambda cd: math.radians(cd / 100.0))),
        )
    if kind == "command":
        ck = draw(st.sampled_from(list(CommandKind)))
        rate = draw(st.floats(-1.0, 1.0)) if ck is CommandKind.FOLLOW_SPEED else 0.0
        issued = draw(st.integers(0, 2**53)) / 1e6
        return CommandMessage(draw(u32), ck, issued, rate)
    total = draw(st.integers(1, 3 * CHUNK_DATA))
    count = -(-total // CHUNK_DATA)
    index = draw(st.integers(0, count - 1))
    size = CHUNK_DATA if index < count - 1 else total - (count - 1) * CHUNK_DATA
    return MissionChunkMessage(
        draw(u32), index, count, total, draw(st.binary(min_size=32, max_size=32)), bytes(size)
    )


@given(operator_messages())
def test_operator_round_trip(msg: object) -> None:
    data = encode(msg)  # type: ignore[arg-type]
    assert decode(data) == msg
    assert encode(decode(data)) == data


@given(operator_messages(), st.data())
def test_mutated_operator_datagrams_only_raise_protocol_error(
    msg: object, data: st.DataObject
) -> None:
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
    assert encode(out) == bytes(raw)


# --------------------------------------------------------------------------- reassembler


def _mission(scale: float = 20.0, harmonics: int = 250) -> Mission:
    shape = builtin("pear", harmonics=harmonics, pose=Pose(scale=scale))
    return Mission(Reference(47.3977, 8.5456, 500.0), shape, {"kind": "builtin", "name": "pear"})


def test_chunks_reassemble_in_any_order_with_duplicates() -> None:
    mission = _mission()
    chunks = mission_chunks(mission, epoch=5)
    assert len(chunks) > 1  # 250 harmonics do not fit one datagram
    assert all(len(encode(c)) <= 1358 for c in chunks)  # fits the signed envelope
    wire = [decode(encode(c)) for c in chunks]
    order = wire + wire[:2]
    random.Random(1).shuffle(order)
    r = MissionReassembler()
    outcomes = [r.feed(c, 0.0) for c in order]  # type: ignore[arg-type]
    done = [o for o in outcomes if o is not None]
    assert len(done) == 1 and isinstance(done[0], MissionAdopted)
    assert done[0].epoch == 5 and r.epoch == 5
    assert dumps_mission(done[0].mission) == dumps_mission(mission)
    # the same update again, or an older one: never adopted twice
    assert all(r.feed(c, 1.0) is None for c in chunks)
    old = r.feed(mission_chunks(mission, epoch=4)[0], 1.0)
    assert isinstance(old, MissionRefused) and old.reason is RefusalReason.STALE_EPOCH


def test_digest_mismatch_and_bad_text_are_refused() -> None:
    chunks = mission_chunks(_mission(), epoch=2)
    bad = [
        MissionChunkMessage(c.epoch, c.index, c.count, c.total, bytes(32), c.data) for c in chunks
    ]
    r = MissionReassembler()
    out = [r.feed(c, 0.0) for c in bad]
    assert isinstance(out[-1], MissionRefused) and out[-1].reason is RefusalReason.DIGEST
    assert r.epoch == 0

    text = "format = 'encircle-mission'\nversion = 1\n"  # valid TOML, not a valid mission
    out2 = [r.feed(c, 0.0) for c in mission_chunks(text, epoch=3)]
    assert isinstance(out2[-1], MissionRefused) and out2[-1].reason is RefusalReason.INVALID
    assert "reference" in out2[-1].detail

    junk = bytes([0xFF, 0xFE]) * 10
    digest = hashlib.sha256(junk).digest()
    out3 = r.feed(MissionChunkMessage(4, 0, 1, len(junk), digest, junk), 0.0)
    assert isinstance(out3, MissionRefused) and out3.reason is RefusalReason.NOT_UTF8
    assert r.epoch == 0 and r.refused["invalid_mission"] == 1


def test_inconsistent_chunks_and_caps() -> None:
    a = mission_chunks(_mission(scale=20.0), epoch=7)
    b = mission_chunks(_mission(scale=25.0), epoch=7)
    r = MissionReassembler()
    assert r.feed(a[0], 0.0) is None
    out = r.feed(b[1], 0.0)
    assert isinstance(out, MissionRefused) and out.reason is RefusalReason.INCONSISTENT

    huge = _mission(scale=50_000.0, harmonics=10)
    out2 = [r.feed(c, 0.0) for c in mission_chunks(huge, epoch=8)][-1]
    assert isinstance(out2, MissionRefused) and "scale" in out2.detail

    with pytest.raises(MissionError):
        mission_chunks("x" * (MAX_MISSION_BYTES + 1), epoch=9)

    host = MissionReassembler(validate=lambda m: "below the ground")
    out3 = [host.feed(c, 0.0) for c in mission_chunks(_mission(), epoch=1)][-1]
    assert isinstance(out3, MissionRefused) and out3.reason is RefusalReason.REJECTED


def test_pending_transfers_are_bounded_and_expire() -> None:
    r = MissionReassembler(max_pending=2, timeout_s=5.0)
    for e in (1, 2, 3):
        assert r.feed(mission_chunks(_mission(), epoch=e)[0], 0.0) is None
    assert r.pending == 2
    r.feed(mission_chunks(_mission(), epoch=4)[0], 10.0)  # the others expired
    assert r.pending == 1
    r.advance(4)  # a pose at epoch 4 was adopted: the update at 4 is void
    assert r.pending == 0 and r.epoch == 4


def test_operator_epochs_obey_each_epoch_once_and_only_fresh_commands() -> None:
    from encircle.protocol.commands import OperatorEpochs

    gate = OperatorEpochs()
    assert gate.accept_pose(2) and not gate.accept_pose(2) and not gate.accept_pose(1)
    assert gate.accept_mission(3) and gate.mission_epoch == 3 and not gate.accept_pose(3)
    wall = 1_700_000_000.0
    land = CommandMessage(4, CommandKind.LAND, wall)
    assert gate.accept_command(land, wall + 1.0)
    assert not gate.accept_command(land, wall + 1.5)  # the resent copy: already obeyed
    assert not gate.accept_command(CommandMessage(3, CommandKind.HOLD, wall), wall)  # older
    late = CommandMessage(9, CommandKind.RETURN, wall)
    assert not gate.accept_command(late, wall + 60.0)  # issued a minute ago: void
    assert gate.command_epoch == 4 and gate.ignored == 6
    # the two classes are independent: a command epoch does not void a later pose
    assert gate.accept_pose(5)

"""Wire format of every encircle datagram: frozen dataclasses and a versioned binary codec.

Every datagram starts with a 3-byte header::

    offset  size  field
    0       1     magic 0xEC
    1       1     version (WIRE_VERSION = 4)
    2       1     kind (see ``Kind``)

followed by a kind-specific body.  All integers are big-endian (network order); floats
are IEEE-754 binary64 big-endian.  Boolean position arrays travel as bitsets: bit ``i``
is bit ``i % 8`` (least significant first) of byte ``i // 8``; the unused high bits of
the last byte must be zero.  ``decode`` checks the exact length of every datagram and
raises :class:`encircle.errors.ProtocolError` (and nothing else) on any malformed input.
The byte layout of every kind is tabulated in ``docs/protocol.md``.

Kinds
-----
* ``StaticMessage``   - paper Algorithm A1 (known fleet size): position, array, nonce.
* ``DynamicMessage``  - paper Algorithms A2/A3: JOIN / LEAVE / UPDATE, position, array.
* ``ClaimMessage``    - gossip-rank: a drone's first claim (token, join sequence, beat).
* ``FullMessage``     - gossip-rank: the sender's whole membership view + tombstones (a
  view too large for one datagram travels in parts, kind FULL_PART: :func:`full_parts`).
* ``BeatMessage``     - gossip-rank: heartbeat with view digest and liveness level bitsets.
* ``LeaveMessage``    - gossip-rank: announced departure.
* ``StateMessage``    - flight layer: position/velocity (NED) and slot, >= 5 Hz.
* ``PoseMessage``     - flight layer: a new shape pose for the mission (highest epoch wins).
* ``CommandMessage``  - operator: hold / land / return / resume / border-following speed.
* ``MissionChunkMessage`` - operator: one chunk of a whole new mission (TOML), see
  :mod:`encircle.protocol.commands` for the chunker and the reassembler.

Version history: 1 - first layout; 2 - ``StateMessage`` carries mission epoch, flight
phase, failsafe, battery and yaw; new kinds COMMAND (18) and MISSION_CHUNK (19); 3 -
``BeatMessage`` carries relayed liveness (hop levels after its ``alive`` bitset); 4 -
the kind FULL_PART (7): a view whose FULL does not fit one datagram travels in parts;
the failsafe code HEIGHT_DISAGREEMENT (8) in ``StateMessage``.

Every message a drone sends fits one datagram: at most :data:`MAX_PAYLOAD` bytes (the
runtime seals each in at most 1400 bytes, below a typical MTU).  A FULL is split
(:func:`full_parts`); a BEAT carries at most :func:`beat_levels_fit` relayed levels; the
largest fleet each protocol's messages can describe is :func:`largest_fleet`.
"""

from __future__ import annotations

import math
import struct
from collections import deque
from dataclasses import dataclass
from enum import IntEnum
from functools import lru_cache
from itertools import chain
from typing import Final

import numpy as np

from encircle.errors import ProtocolError

MAGIC: Final = 0xEC
WIRE_VERSION: Final = 4
#: Largest fleet / array size a datagram can describe (u16 counts).
MAX_FLEET: Final = 65535
#: Largest message one datagram carries (bytes): the runtime seals it into at most 1400
#: bytes (:mod:`encircle.runtime.security` adds its 46-byte header and tag), and the
#: simulator's medium drops a larger one as the runtime's transport refuses it.
MAX_PAYLOAD: Final = 1354
#: Beat value that marks a permanent tombstone (an announced LEAVE).
LEFT_BEAT: Final = 0xFFFFFFFF

_HEADER = struct.Struct(">BBB")


class Kind(IntEnum):
    """Datagram kinds (third header byte)."""

    STATIC = 1
    DYNAMIC = 2
    CLAIM = 3
    FULL = 4
    BEAT = 5
    LEAVE = 6
    FULL_PART = 7
    STATE = 16
    POSE = 17
    COMMAND = 18
    MISSION_CHUNK = 19


class DynamicType(IntEnum):
    """Message type of the paper's dynamic protocol (Algorithm A2/A3)."""

    JOIN = 1
    LEAVE = 2
    UPDATE = 3


class FlightPhase(IntEnum):
    """Flight phase a drone reports in its :class:`StateMessage` (one byte).

    The names, lower-cased, are the values of the drone core's ``Phase``.
    """

    UNKNOWN = 0  # not reported
    GROUND = 1
    TAKEOFF = 2
    FORMING = 3
    FOLLOWING = 4
    HOLDING = 5
    FAILSAFE = 6
    LANDING = 7
    RETURNING = 8
    LEFT = 9


class Failsafe(IntEnum):
    """Failsafe a drone reports in its :class:`StateMessage` (one byte; NONE = none).

    The names, lower-cased, are the drone core's failsafe and stop reasons.
    """

    NONE = 0
    POSITION_STALE = 1
    POSITION_IMPLAUSIBLE = 2
    ALL_NEIGHBOURS_LOST = 3
    AUTOPILOT_LINK_LOST = 4
    CLOCK_SKEW = 5
    FOREIGN_FLEET = 6
    BATTERY_RESERVE = 7
    HEIGHT_DISAGREEMENT = 8
    OTHER = 255


class CommandKind(IntEnum):
    """What a :class:`CommandMessage` asks the whole fleet to do."""

    HOLD = 1
    LAND = 2
    RETURN = 3
    RESUME = 4
    FOLLOW_SPEED = 5


#: Battery value of a :class:`StateMessage` when the vehicle does not report one.
BATTERY_UNKNOWN: Final = 255
#: Yaw value (centidegrees) of a :class:`StateMessage` when the heading is unknown.
YAW_UNKNOWN: Final = 0xFFFF
#: Bytes of mission text in every chunk but the last (keeps a sealed chunk < 1400 bytes).
CHUNK_DATA: Final = 1200
#: Largest mission text a chunked update may carry (bytes).
MAX_MISSION_BYTES: Final = 256 * 1024
#: Length of the SHA-256 digest of a whole mission update.
DIGEST_SIZE: Final = 32
#: Largest border-following rate a command may carry (rad/s of bearing).
MAX_FOLLOW_RATE_RAD_S: Final = 1.0


_TO_ASCII = bytes.maketrans(b"\x00\x01", b"01")


@lru_cache(maxsize=4096)
def bitset_to_int(bits: tuple[bool, ...]) -> int:
    """Pack a tuple of booleans into an int (bit ``i`` = ``bits[i]``); memoised."""
    if not bits:
        return 0
    return int(bytes(bits)[::-1].translate(_TO_ASCII), 2)


#: the last bitsets :func:`int_to_bitset` made: id -> (the tuple, its int), so that
#: packing one again (encoding the message it went into) costs nothing
_MADE: dict[int, tuple[tuple[bool, ...], int]] = {}
_MADE_ORDER: deque[int] = deque()
_MADE_KEEP: Final = 64


def packed_bits(bits: tuple[bool, ...]) -> int:
    """:func:`bitset_to_int`, free for a bitset :func:`int_to_bitset` just made (a
    message's bitset packed again to encode or record it, without hashing it)."""
    made = _MADE.get(id(bits))
    if made is not None and made[0] is bits:
        return made[1]
    return bitset_to_int(bits)


#: the 8 bits of each byte value, least significant first
_BYTE_BITS: Final = tuple(tuple(bool((b >> i) & 1) for i in range(8)) for b in range(256))


@lru_cache(maxsize=256)
def _bools(count: int) -> struct.Struct:
    return struct.Struct(f"{count}?")


def int_to_bitset(value: int, count: int) -> tuple[bool, ...]:
    """Unpack the low ``count`` bits of ``value`` into a tuple of booleans."""
    if count <= 0:
        return ()
    value &= (1 << count) - 1
    data = value.to_bytes((count + 7) // 8, "little")
    if count <= 64:
        table = _BYTE_BITS
        return tuple(chain.from_iterable([table[b] for b in data]))[:count]
    flags = np.unpackbits(np.frombuffer(data, dtype=np.uint8), count=count, bitorder="little")
    bits: tuple[bool, ...] = _bools(count).unpack(flags.tobytes())
    key = id(bits)
    if key not in _MADE:
        _MADE_ORDER.append(key)
        if len(_MADE_ORDER) > _MADE_KEEP:
            _MADE.pop(_MADE_ORDER.popleft(), None)
    _MADE[key] = (bits, value)
    return bits


def _bits_to_bytes(bits: tuple[bool, ...]) -> bytes:
    return packed_bits(bits).to_bytes((len(bits) + 7) // 8, "little")


def _bytes_to_int(data: bytes, count: int) -> int:
    """A little-endian bitset of ``count`` bits as an int; no bit set beyond ``count``."""
    value = int.from_bytes(data, "little")
    if value >> count:
        raise ProtocolError("bitset has bits set beyond its length")
    return value


def _bytes_to_bits(data: bytes, count: int) -> tuple[bool, ...]:
    return int_to_bitset(_bytes_to_int(data, count), count)


def _is_bitset(value: object, count: int) -> bool:
    """Whether ``value`` is an int bitset of ``count`` bits (not a bool, not negative)."""
    return isinstance(value, int) and not isinstance(value, bool) and 0 <= value < (1 << count)


# --------------------------------------------------------------------------- messages


@dataclass(frozen=True, slots=True)
class StaticMessage:
    """Algorithm A1 broadcast: ``Positions[]`` and ``myPosition`` (plus a tie-break nonce).

    ``positions[i]`` is True when position ``i`` is known to be chosen; ``len(positions)``
    is the known fleet size N.  ``nonce`` (u64) is drawn at each new choice of position
    and decides which of two conflicting drones keeps the position (see docs).
    """

    position: int
    positions: tuple[bool, ...]
    nonce: int


@dataclass(frozen=True, slots=True)
class DynamicMessage:
    """Algorithm A2/A3 broadcast: ``(myPosition, Positions[], MSG_TYPE)``."""

    type: DynamicType
    position: int
    positions: tuple[bool, ...]


@dataclass(frozen=True, slots=True)
class ClaimMessage:
    """gossip-rank: first claim of a drone.

    ``token`` (u64): random per-boot tie-breaker; ``seq`` (u32): join sequence (0 for the
    initial cohort, max known + 1 for a late joiner); ``beat`` (u32): the sender's
    heartbeat counter; ``settled_age_s``: seconds since the sender settled (0 = not).
    """

    token: int
    seq: int
    beat: int
    settled_age_s: float = 0.0


@dataclass(frozen=True, slots=True)
class FullMessage:
    """gossip-rank: the sender's whole view.

    ``entries``: ((token, seq, beat), ...) of every live member the sender knows, sorted
    by (seq, token); ``tombstones``: ((token, beat), ...) members known dead as of that
    beat (``LEFT_BEAT`` = announced leave); ``digest``: the sender's view digest.

    A view too large for one datagram travels in ``parts`` > 1 messages (:func:`full_parts`,
    wire kind FULL_PART): part ``part`` (0 .. parts - 1) carries a run of the entries and
    of the tombstones, every part the same header (token, seq, beat, age, digest) and
    ``view_size``, the number of entries of the whole view (-1 in a whole FULL: its
    ``len(entries)``, see :attr:`members`).  Each part is a set of facts a receiver can
    merge on its own.
    """

    token: int
    seq: int
    beat: int
    settled_age_s: float
    digest: int
    entries: tuple[tuple[int, int, int], ...]
    tombstones: tuple[tuple[int, int], ...] = ()
    part: int = 0
    parts: int = 1
    view_size: int = -1

    @property
    def members(self) -> int:
        """The number of entries of the sender's whole view."""
        return len(self.entries) if self.parts == 1 else self.view_size


@dataclass(frozen=True, slots=True)
class BeatMessage:
    """gossip-rank heartbeat: digest and size of the sender's view, its largest join
    sequence, ``alive``: a bitset of ``count`` bits (an int, as the relayed levels), bit
    ``r`` set when the sender heard the member of rank ``r`` (in the sender's view order)
    directly within its last two lease windows (or ``r`` is the sender), and
    ``relayed``: hop levels of relayed liveness.

    ``relayed[j]`` is a bitset (an int, bit ``r`` = rank ``r``) of the members the sender
    holds within ``j + 2`` hops in its last two lease windows.  Levels are cumulative
    (each a superset of the one before, ``relayed[0]`` of ``alive``) and the last differs
    from the one before it (trailing equal levels are not sent: a level beyond the last
    equals the last).  Empty when the sender holds nobody beyond its direct neighbours.
    """

    token: int
    seq: int
    beat: int
    settled_age_s: float
    digest: int
    count: int
    max_seq: int
    alive: int
    relayed: tuple[int, ...] = ()


@dataclass(frozen=True, slots=True)
class LeaveMessage:
    """gossip-rank: announced departure of ``token``."""

    token: int
    seq: int
    beat: int


@dataclass(frozen=True, slots=True)
class StateMessage:
    """Flight layer state, broadcast >= 5 Hz for neighbours' collision avoidance.

    ``position_ned`` in m relative to the mission reference point C; ``velocity_ned`` in
    m/s; ``slot``/``fleet_size`` None when unknown (-1 on the wire).  ``mission_epoch``
    (u32): the epoch of the mission/pose the drone flies (0: the mission it started with);
    ``phase`` and ``failsafe``: one byte each; ``battery_pct``: 0..100, None when the
    vehicle does not report it (255 on the wire); ``yaw_rad``: heading of the vehicle (rad
    from north towards east, in [0, 2π); 0.01° steps on the wire, None = unknown).
    Allocation agents ignore this kind.
    """

    position_ned: tuple[float, float, float]
    velocity_ned: tuple[float, float, float]
    slot: int | None
    fleet_size: int | None
    mission_epoch: int = 0
    phase: FlightPhase = FlightPhase.UNKNOWN
    failsafe: Failsafe = Failsafe.NONE
    battery_pct: int | None = None
    yaw_rad: float | None = None


@dataclass(frozen=True, slots=True)
class PoseMessage:
    """Flight layer: a new pose of the mission shape (the highest ``epoch`` wins).

    ``scale`` (dimensionless), ``rotation_rad`` (planar rotation), ``tilt_axis`` (unit
    3-vector, NED), ``tilt_angle_rad``, and the reference point ``lat_deg``, ``lon_deg``,
    ``alt_m`` (WGS84).  Allocation agents ignore this kind.
    """

    epoch: int
    scale: float
    rotation_rad: float
    tilt_axis: tuple[float, float, float]
    tilt_angle_rad: float
    lat_deg: float
    lon_deg: float
    alt_m: float


@dataclass(frozen=True, slots=True)
class CommandMessage:
    """Operator command to the whole fleet (the highest ``epoch`` wins).

    ``epoch`` (u32) is drawn from the same counter as the station's pose and mission
    epochs; ``kind`` says what to do; ``rate_rad_s`` is the border-following rate (rad/s
    of bearing, FOLLOW_SPEED only, 0.0 for every other kind); ``issued_at_s`` is the
    operator's wall clock (s since the Unix epoch, microsecond resolution on the wire).
    """

    epoch: int
    kind: CommandKind
    issued_at_s: float
    rate_rad_s: float = 0.0


@dataclass(frozen=True, slots=True)
class MissionChunkMessage:
    """One chunk of a whole-mission update (mission TOML, UTF-8).

    ``epoch`` (u32) of the update; ``index`` of this chunk in ``0..count-1``; ``total``
    length in bytes of the whole text; ``digest``: SHA-256 of the whole text (32 bytes);
    ``data``: bytes ``index * CHUNK_DATA`` onwards (``CHUNK_DATA`` bytes except in the
    last chunk).
    """

    epoch: int
    index: int
    count: int
    total: int
    digest: bytes
    data: bytes


Message = (
    StaticMessage
    | DynamicMessage
    | ClaimMessage
    | FullMessage
    | BeatMessage
    | LeaveMessage
    | StateMessage
    | PoseMessage
    | CommandMessage
    | MissionChunkMessage
)

#: Message classes that protocol agents act on (the other kinds belong to the host).
ALLOCATION_KINDS = (
    StaticMessage,
    DynamicMessage,
    ClaimMessage,
    FullMessage,
    BeatMessage,
    LeaveMessage,
)

# --------------------------------------------------------------------------- bodies

_STATIC = struct.Struct(">HHQ")  # position, N, nonce; then bitset
_DYNAMIC = struct.Struct(">BHH")  # type, position, N; then bitset
_CLAIM = struct.Struct(">QIIH")  # token, seq, beat, settled age (centiseconds, saturated)
_FULL_HEAD = struct.Struct(">QIIHQHH")  # token, seq, beat, age, digest, n_entries, n_tomb
#: ... then part, parts, entries of the whole view
_FULL_PART_HEAD = struct.Struct(">QIIHQHHHHH")
_ENTRY = struct.Struct(">QII")
_TOMB = struct.Struct(">QI")
#: token, seq, beat, age, digest, count, max_seq, relayed levels; then the bitsets
_BEAT = struct.Struct(">QIIHQHIB")
#: Most relayed levels a BEAT may carry (u8 count).
MAX_RELAYED: Final = 255
_LEAVE = struct.Struct(">QII")
_STATE = struct.Struct(">6diiIBBBH")
_POSE = struct.Struct(">I9d")
_COMMAND = struct.Struct(">IBdQ")  # epoch, kind, rate (rad/s), issued at (us since epoch)
_CHUNK = struct.Struct(">IHHI32s")  # epoch, index, count, total, digest; then data

_U64 = (1 << 64) - 1
_MAX_ISSUED_S = float(1 << 53) / 1e6  # microseconds exact in a binary64
_U32 = (1 << 32) - 1


def _age_cs(age_s: float) -> int:
    if not math.isfinite(age_s) or age_s < 0:
        raise ProtocolError(f"settled age must be finite and >= 0, got {age_s!r}")
    return min(round(age_s * 100.0), 0xFFFF)


def _check_uint(value: int, top: int, what: str) -> None:
    if not isinstance(value, int) or isinstance(value, bool) or not 0 <= value <= top:
        raise ProtocolError(f"{what} must be an integer in [0, {top}], got {value!r}")


def _check_levels(alive: int, relayed: tuple[int, ...], count: int) -> None:
    """A BEAT's relayed levels: ints of ``count`` bits, each a superset of the one before
    (the first of ``alive``), the last not equal to the one before it."""
    below = alive
    for k, level in enumerate(relayed):
        if not _is_bitset(level, count):
            raise ProtocolError(f"relayed level {k} must be a bitset of {count} bits")
        if below & ~level:
            raise ProtocolError(f"relayed level {k} must hold every member of the level below")
        below = level
    if relayed and relayed[-1] == (relayed[-2] if len(relayed) > 1 else alive):
        raise ProtocolError("the last relayed level must differ from the one below it")


def _check_part(part: int, parts: int, view_size: int, n_entries: int) -> None:
    """A FULL_PART's numbering: 2 <= parts, part < parts, n_entries <= view_size."""
    _check_uint(parts, MAX_FLEET, "parts")
    if parts < 2:
        raise ProtocolError(f"a FULL in parts has at least 2 of them, got {parts}")
    _check_uint(part, parts - 1, "part")
    _check_uint(view_size, MAX_FLEET, "view_size")
    if n_entries > view_size:
        raise ProtocolError(f"a part of {n_entries} entries of a view of {view_size}")


def _check_array(positions: tuple[bool, ...], position: int) -> None:
    if not 1 <= len(positions) <= MAX_FLEET:
        raise ProtocolError(f"positions array length must be in [1, {MAX_FLEET}]")
    _check_uint(position, len(positions) - 1, "position")


def _check_command(kind: CommandKind, rate_rad_s: float, issued_at_s: float) -> None:
    if not isinstance(rate_rad_s, float) or not math.isfinite(rate_rad_s):
        raise ProtocolError(f"command rate must be a finite float, got {rate_rad_s!r}")
    if kind is not CommandKind.FOLLOW_SPEED and rate_rad_s != 0.0:
        raise ProtocolError(f"a {kind.name} command carries rate 0.0, got {rate_rad_s!r}")
    if abs(rate_rad_s) > MAX_FOLLOW_RATE_RAD_S:
        raise ProtocolError(
            f"border-following rate must be within ±{MAX_FOLLOW_RATE_RAD_S} rad/s, "
            f"got {rate_rad_s!r}"
        )
    if not math.isfinite(issued_at_s) or not 0.0 <= issued_at_s <= _MAX_ISSUED_S:
        raise ProtocolError(f"issued_at_s must be a time in [1970, 2255], got {issued_at_s!r}")


def _check_chunk(index: int, count: int, total: int, digest_len: int, data_len: int) -> None:
    _check_uint(total, MAX_MISSION_BYTES, "mission length")
    if total < 1:
        raise ProtocolError("a mission update is at least 1 byte long")
    expected_count = -(-total // CHUNK_DATA)
    if count != expected_count:
        raise ProtocolError(f"{total} bytes travel in {expected_count} chunks, not {count}")
    _check_uint(index, count - 1, "chunk index")
    if digest_len != DIGEST_SIZE:
        raise ProtocolError(f"mission digest must be {DIGEST_SIZE} bytes, got {digest_len}")
    size = CHUNK_DATA if index < count - 1 else total - (count - 1) * CHUNK_DATA
    if data_len != size:
        raise ProtocolError(f"chunk {index} of {count} must carry {size} bytes, got {data_len}")


def encode(msg: Message) -> bytes:
    """Encode ``msg`` into its datagram (pure; raises ProtocolError on unencodable values)."""
    try:
        return _encode(msg)
    except struct.error as exc:
        raise ProtocolError(f"cannot encode {type(msg).__name__}: {exc}") from None
    except (OverflowError, ValueError) as exc:
        raise ProtocolError(f"cannot encode {type(msg).__name__}: {exc}") from None


def full_parts(msg: FullMessage, limit: int = MAX_PAYLOAD) -> tuple[FullMessage, ...]:
    """``msg`` (a whole FULL) as messages of at most ``limit`` bytes each: itself when it
    fits, else parts (kind FULL_PART) carrying consecutive runs of its entries, then of
    its tombstones, as many to a part as fit.  Merging every part is merging ``msg``."""
    if msg.parts != 1:
        raise ProtocolError("full_parts takes a whole FULL")
    whole = _HEADER.size + _FULL_HEAD.size
    n_e, n_t = len(msg.entries), len(msg.tombstones)
    if whole + n_e * _ENTRY.size + n_t * _TOMB.size <= limit:
        return (msg,)
    room = limit - _HEADER.size - _FULL_PART_HEAD.size
    if room < max(_ENTRY.size, _TOMB.size):
        raise ProtocolError(f"no FULL part fits {limit} bytes")
    runs: list[tuple[int, int, int, int]] = []  # entries [a, b), tombstones [c, d)
    e = t = 0
    while e < n_e or t < n_t or not runs:
        left = room
        take_e = min(n_e - e, left // _ENTRY.size)
        left -= take_e * _ENTRY.size
        take_t = min(n_t - t, left // _TOMB.size) if e + take_e == n_e else 0
        runs.append((e, e + take_e, t, t + take_t))
        e, t = e + take_e, t + take_t
    count = len(runs)
    if count > MAX_FLEET:
        raise ProtocolError("a view too large for any FULL")
    return tuple(
        FullMessage(
            msg.token,
            msg.seq,
            msg.beat,
            msg.settled_age_s,
            msg.digest,
            msg.entries[a:b],
            msg.tombstones[c:d],
            k,
            count,
            n_e,
        )
        for k, (a, b, c, d) in enumerate(runs)
    )


def beat_levels_fit(count: int, limit: int = MAX_PAYLOAD) -> int:
    """The most relayed levels a BEAT of a ``count``-member view can carry in ``limit``
    bytes (-1: not even its ``alive`` bitset fits)."""
    size = max(1, (count + 7) // 8)
    room = limit - _HEADER.size - _BEAT.size
    return min(MAX_RELAYED, room // size - 1) if room >= size else -1


def largest_fleet(kind: Kind, limit: int = MAX_PAYLOAD) -> int:
    """The largest fleet whose every message of ``kind`` fits ``limit`` bytes: a BEAT
    without relayed levels (gossip-rank; its FULL is split, its levels are cut), or a
    STATIC or DYNAMIC position array (the paper's protocols)."""
    fixed = {Kind.BEAT: _BEAT.size, Kind.STATIC: _STATIC.size, Kind.DYNAMIC: _DYNAMIC.size}
    if kind not in fixed:
        raise ProtocolError(f"no fleet limit for kind {kind!r}")
    return min(MAX_FLEET, (limit - _HEADER.size - fixed[kind]) * 8)


def _encode(msg: Message) -> bytes:
    if isinstance(msg, StaticMessage):
        _check_array(msg.positions, msg.position)
        _check_uint(msg.nonce, _U64, "nonce")
        body = _STATIC.pack(msg.position, len(msg.positions), msg.nonce)
        return _HEADER.pack(MAGIC, WIRE_VERSION, Kind.STATIC) + body + _bits_to_bytes(msg.positions)
    if isinstance(msg, DynamicMessage):
        _check_array(msg.positions, msg.position)
        body = _DYNAMIC.pack(int(DynamicType(msg.type)), msg.position, len(msg.positions))
        return (
            _HEADER.pack(MAGIC, WIRE_VERSION, Kind.DYNAMIC) + body + _bits_to_bytes(msg.positions)
        )
    if isinstance(msg, ClaimMessage):
        body = _CLAIM.pack(msg.token, msg.seq, msg.beat, _age_cs(msg.settled_age_s))
        return _HEADER.pack(MAGIC, WIRE_VERSION, Kind.CLAIM) + body
    if isinstance(msg, FullMessage):
        if len(msg.entries) > MAX_FLEET or len(msg.tombstones) > MAX_FLEET:
            raise ProtocolError("too many entries for one datagram")
        fields = (
            msg.token,
            msg.seq,
            msg.beat,
            _age_cs(msg.settled_age_s),
            msg.digest,
            len(msg.entries),
            len(msg.tombstones),
        )
        if msg.parts == 1 and msg.part == 0 and msg.view_size == -1:
            parts = [_HEADER.pack(MAGIC, WIRE_VERSION, Kind.FULL), _FULL_HEAD.pack(*fields)]
        else:
            _check_part(msg.part, msg.parts, msg.view_size, len(msg.entries))
            parts = [
                _HEADER.pack(MAGIC, WIRE_VERSION, Kind.FULL_PART),
                _FULL_PART_HEAD.pack(*fields, msg.part, msg.parts, msg.view_size),
            ]
        parts.extend(_ENTRY.pack(*e) for e in msg.entries)
        parts.extend(_TOMB.pack(*t) for t in msg.tombstones)
        return b"".join(parts)
    if isinstance(msg, BeatMessage):
        _check_uint(msg.count, MAX_FLEET, "count")
        alive = msg.alive
        if not _is_bitset(alive, msg.count):
            raise ProtocolError(f"alive must be a bitset of count = {msg.count} bits")
        if len(msg.relayed) > MAX_RELAYED:
            raise ProtocolError(f"a beat carries at most {MAX_RELAYED} relayed levels")
        size = (msg.count + 7) // 8
        if msg.relayed:
            _check_levels(alive, msg.relayed, msg.count)
        body = _BEAT.pack(
            msg.token,
            msg.seq,
            msg.beat,
            _age_cs(msg.settled_age_s),
            msg.digest,
            msg.count,
            msg.max_seq,
            len(msg.relayed),
        )
        levels = b"".join(v.to_bytes(size, "little") for v in msg.relayed)
        return (
            _HEADER.pack(MAGIC, WIRE_VERSION, Kind.BEAT)
            + body
            + alive.to_bytes(size, "little")
            + levels
        )
    if isinstance(msg, LeaveMessage):
        return _HEADER.pack(MAGIC, WIRE_VERSION, Kind.LEAVE) + _LEAVE.pack(
            msg.token, msg.seq, msg.beat
        )
    if isinstance(msg, StateMessage):
        values = (*msg.position_ned, *msg.velocity_ned)
        if len(values) != 6 or not all(math.isfinite(v) for v in values):
            raise ProtocolError("state position/velocity must be 3 finite floats each")
        slot = -1 if msg.slot is None else msg.slot
        size = -1 if msg.fleet_size is None else msg.fleet_size
        if slot < -1 or size < -1:
            raise ProtocolError("slot and fleet_size must be >= 0 or None")
        _check_uint(msg.mission_epoch, _U32, "mission_epoch")
        if msg.battery_pct is None:
            battery = BATTERY_UNKNOWN
        else:
            _check_uint(msg.battery_pct, 100, "battery_pct")
            battery = msg.battery_pct
        yaw_cd = YAW_UNKNOWN
        if msg.yaw_rad is not None:
            if not math.isfinite(msg.yaw_rad):
                raise ProtocolError(f"yaw_rad must be finite or None, got {msg.yaw_rad!r}")
            yaw_cd = round(math.degrees(msg.yaw_rad) * 100.0) % 36000
        body = _STATE.pack(
            *values,
            slot,
            size,
            msg.mission_epoch,
            int(FlightPhase(msg.phase)),
            int(Failsafe(msg.failsafe)),
            battery,
            yaw_cd,
        )
        return _HEADER.pack(MAGIC, WIRE_VERSION, Kind.STATE) + body
    if isinstance(msg, PoseMessage):
        pose = (
            msg.scale,
            msg.rotation_rad,
            *msg.tilt_axis,
            msg.tilt_angle_rad,
            msg.lat_deg,
            msg.lon_deg,
            msg.alt_m,
        )
        if len(pose) != 9 or not all(math.isfinite(v) for v in pose):
            raise ProtocolError("pose fields must be finite floats (tilt_axis: 3 of them)")
        return _HEADER.pack(MAGIC, WIRE_VERSION, Kind.POSE) + _POSE.pack(msg.epoch, *pose)
    if isinstance(msg, CommandMessage):
        _check_uint(msg.epoch, _U32, "epoch")
        kind = CommandKind(msg.kind)
        _check_command(kind, msg.rate_rad_s, msg.issued_at_s)
        issued_us = round(msg.issued_at_s * 1e6)
        body = _COMMAND.pack(msg.epoch, int(kind), msg.rate_rad_s, issued_us)
        return _HEADER.pack(MAGIC, WIRE_VERSION, Kind.COMMAND) + body
    if isinstance(msg, MissionChunkMessage):
        _check_uint(msg.epoch, _U32, "epoch")
        _check_chunk(msg.index, msg.count, msg.total, len(msg.digest), len(msg.data))
        head = _CHUNK.pack(msg.epoch, msg.index, msg.count, msg.total, bytes(msg.digest))
        return _HEADER.pack(MAGIC, WIRE_VERSION, Kind.MISSION_CHUNK) + head + bytes(msg.data)
    raise ProtocolError(f"cannot encode object of type {type(msg).__name__}")


def _expect(data: bytes, size: int, what: str) -> None:
    if len(data) != size:
        raise ProtocolError(f"{what} datagram must be {size} bytes, got {len(data)}")


def decode(data: bytes) -> Message:
    """Decode one datagram.  Raises :class:`ProtocolError` (only) when it is malformed."""
    if not isinstance(data, (bytes, bytearray, memoryview)):
        raise ProtocolError(f"datagram must be bytes, got {type(data).__name__}")
    data = bytes(data)
    if len(data) < _HEADER.size:
        raise ProtocolError(f"datagram too short ({len(data)} bytes)")
    magic, version, kind = _HEADER.unpack_from(data)
    if magic != MAGIC:
        raise ProtocolError(f"bad magic byte 0x{magic:02x}")
    if version != WIRE_VERSION:
        raise ProtocolError(f"unsupported wire version {version} (this is {WIRE_VERSION})")
    body = data[_HEADER.size :]
    try:
        return _decode_body(kind, body)
    except ProtocolError:
        raise
    except (struct.error, ValueError, IndexError, OverflowError) as exc:
        raise ProtocolError(f"malformed datagram of kind {kind}: {exc}") from None


def _decode_body(kind: int, body: bytes) -> Message:
    if kind == Kind.STATIC:
        if len(body) < _STATIC.size:
            raise ProtocolError("static datagram too short")
        position, n, nonce = _STATIC.unpack_from(body)
        _expect(body, _STATIC.size + (n + 7) // 8, "static")
        if n < 1 or position >= n:
            raise ProtocolError(f"position {position} outside fleet of {n}")
        return StaticMessage(position, _bytes_to_bits(body[_STATIC.size :], n), nonce)
    if kind == Kind.DYNAMIC:
        if len(body) < _DYNAMIC.size:
            raise ProtocolError("dynamic datagram too short")
        mtype, position, n = _DYNAMIC.unpack_from(body)
        _expect(body, _DYNAMIC.size + (n + 7) // 8, "dynamic")
        if mtype not in DynamicType.__members__.values():
            raise ProtocolError(f"unknown dynamic message type {mtype}")
        if n < 1 or position >= n:
            raise ProtocolError(f"position {position} outside array of {n}")
        return DynamicMessage(
            DynamicType(mtype), position, _bytes_to_bits(body[_DYNAMIC.size :], n)
        )
    if kind == Kind.CLAIM:
        _expect(body, _CLAIM.size, "claim")
        token, seq, beat, age = _CLAIM.unpack(body)
        return ClaimMessage(token, seq, beat, age / 100.0)
    if kind in (Kind.FULL, Kind.FULL_PART):
        whole = kind == Kind.FULL
        head = _FULL_HEAD if whole else _FULL_PART_HEAD
        if len(body) < head.size:
            raise ProtocolError("full datagram too short")
        if whole:
            token, seq, beat, age, digest, n_e, n_t = _FULL_HEAD.unpack_from(body)
            part, parts, view_size = 0, 1, -1
        else:
            token, seq, beat, age, digest, n_e, n_t, part, parts, view_size = (
                _FULL_PART_HEAD.unpack_from(body)
            )
            _check_part(part, parts, view_size, n_e)
        _expect(body, head.size + n_e * _ENTRY.size + n_t * _TOMB.size, "full")
        off = head.size
        entries = tuple(_ENTRY.iter_unpack(body[off : off + n_e * _ENTRY.size]))
        off += n_e * _ENTRY.size
        tombs = tuple(_TOMB.iter_unpack(body[off:]))
        return FullMessage(
            token, seq, beat, age / 100.0, digest, entries, tombs, part, parts, view_size
        )
    if kind == Kind.BEAT:
        if len(body) < _BEAT.size:
            raise ProtocolError("beat datagram too short")
        token, seq, beat, age, digest, count, max_seq, n_lv = _BEAT.unpack_from(body)
        size = (count + 7) // 8
        _expect(body, _BEAT.size + (1 + n_lv) * size, "beat")
        off = _BEAT.size
        alive = _bytes_to_int(body[off : off + size], count)
        relayed = tuple(
            int.from_bytes(body[off + k * size : off + (k + 1) * size], "little")
            for k in range(1, n_lv + 1)
        )
        if relayed:
            _check_levels(alive, relayed, count)
        return BeatMessage(token, seq, beat, age / 100.0, digest, count, max_seq, alive, relayed)
    if kind == Kind.LEAVE:
        _expect(body, _LEAVE.size, "leave")
        return LeaveMessage(*_LEAVE.unpack(body))
    if kind == Kind.STATE:
        _expect(body, _STATE.size, "state")
        v = _STATE.unpack(body)
        if not all(math.isfinite(x) for x in v[:6]):
            raise ProtocolError("state datagram carries non-finite numbers")
        if v[6] < -1 or v[7] < -1:
            raise ProtocolError("state slot/fleet_size below -1")
        if v[9] not in _PHASES or v[10] not in _FAILSAFES:
            raise ProtocolError(f"state carries unknown phase {v[9]} or failsafe {v[10]}")
        if v[11] > 100 and v[11] != BATTERY_UNKNOWN:
            raise ProtocolError(f"state battery {v[11]} % is not in 0..100 (255 = unknown)")
        if v[12] >= 36000 and v[12] != YAW_UNKNOWN:
            raise ProtocolError(f"state yaw {v[12]} cdeg is not in 0..35999 (65535 = unknown)")
        return StateMessage(
            (v[0], v[1], v[2]),
            (v[3], v[4], v[5]),
            None if v[6] == -1 else v[6],
            None if v[7] == -1 else v[7],
            v[8],
            FlightPhase(v[9]),
            Failsafe(v[10]),
            None if v[11] == BATTERY_UNKNOWN else v[11],
            None if v[12] == YAW_UNKNOWN else math.radians(v[12] / 100.0),
        )
    if kind == Kind.POSE:
        _expect(body, _POSE.size, "pose")
        p = _POSE.unpack(body)
        if not all(math.isfinite(x) for x in p[1:]):
            raise ProtocolError("pose datagram carries non-finite numbers")
        return PoseMessage(p[0], p[1], p[2], (p[3], p[4], p[5]), p[6], p[7], p[8], p[9])
    if kind == Kind.COMMAND:
        _expect(body, _COMMAND.size, "command")
        epoch, ckind, rate, issued_us = _COMMAND.unpack(body)
        if ckind not in _COMMAND_KINDS:
            raise ProtocolError(f"unknown command kind {ckind}")
        command = CommandKind(ckind)
        _check_command(command, rate, issued_us / 1e6)
        return CommandMessage(epoch, command, issued_us / 1e6, rate)
    if kind == Kind.MISSION_CHUNK:
        if len(body) < _CHUNK.size:
            raise ProtocolError("mission chunk datagram too short")
        epoch, index, count, total, digest = _CHUNK.unpack_from(body)
        data = body[_CHUNK.size :]
        _check_chunk(index, count, total, len(digest), len(data))
        return MissionChunkMessage(epoch, index, count, total, digest, data)
    raise ProtocolError(f"unknown datagram kind {kind}")


_PHASES = frozenset(int(p) for p in FlightPhase)
_FAILSAFES = frozenset(int(f) for f in Failsafe)
_COMMAND_KINDS = frozenset(int(k) for k in CommandKind)


@lru_cache(maxsize=8192)
def decode_cached(data: bytes) -> Message:
    """:func:`decode` memoised on the datagram bytes (messages are immutable, so a host
    that hands the same payload to many agents decodes it once).  Raises ProtocolError."""
    return decode(data)

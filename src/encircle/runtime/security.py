"""Datagram authentication for the drone-to-drone multicast link.

Every datagram on the fleet's multicast group is an *envelope* around one protocol
payload (the bytes of :func:`encircle.protocol.encode`).  The envelope is authenticated
with HMAC-SHA256 under a fleet-wide key, in the spirit of MAVLink 2 signing: a
timestamp bounds how old a datagram may be, a per-sender counter with a sliding replay
window makes every datagram acceptable at most once, and a random per-boot nonce lets a
drone recognise its own echoes without giving drones identities.  A key identifier
(derived from the fleet key, not the key) tells another fleet's traffic apart from
forgeries.

Wire layout (all integers big-endian, 46 bytes of overhead)::

    offset size field
    0      2    magic        b"\\xe5\\xc1"
    2      1    version      2
    3      1    flags        0 (reserved; a datagram with any flag set is rejected)
    4      4    key_id       HMAC-SHA256(fleet_key, b"encircle key id v1")[:4]
    8      8    nonce        random per boot of the sender (anonymous, not an identity)
    16     8    timestamp_us sender wall clock, microseconds since the Unix epoch
    24     4    counter      per-boot datagram counter, starts at 1, never repeats
    28     2    length       payload length in bytes
    30     n    payload      protocol wire format
    30+n   16   tag          HMAC-SHA256(k_dgram, bytes[0 : 30+n]) truncated to 128 bits

The MAC key is derived from the fleet key, ``k_dgram = HMAC-SHA256(fleet_key,
b"encircle datagram v1")``, and so is the key identifier (another label), so that the
same key file serves both without cross-use.  Key files hold 32 random bytes as 64 hex
digits.

Checks, in order, each counted in :attr:`Authenticator.rejected`: longer than
:data:`MAX_DATAGRAM` (``oversize``, before any parsing or crypto); shorter than the
header or than the announced length (``truncated``); bad magic, version, flags, zero
counter or trailing bytes (``malformed``); another key identifier (``foreign_fleet``:
recorded per key id, no HMAC computed); wrong tag (``bad_tag``); our own nonce (an echo,
counted apart); timestamp outside the window (``stale``, and the clock offset is
recorded); counter already seen (``replay``).

Clock skew.  For every datagram whose tag is valid, accepted or stale, the receiver
records ``offset = sender timestamp - own clock`` for the sender's nonce (only when its
counter moved forward, so replays cannot move it).  :meth:`Authenticator.clock_offset`
returns the median over the peers heard recently and how many peers agree with it: a
drone whose clock is off sees every peer offset by the same amount.
"""

from __future__ import annotations

import enum
import hashlib
import hmac
import os
import secrets
import stat
import statistics
import struct
import time
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from encircle._io import atomic_write_text, read_input_text
from encircle.errors import EncircleError
from encircle.limits import MAX_KEY_FILE_BYTES
from encircle.protocol.messages import MAX_PAYLOAD

MAGIC = b"\xe5\xc1"
VERSION = 2
HEADER = struct.Struct(">2sBB4s8sQIH")
HEADER_SIZE = HEADER.size  # 30
KEY_ID_OFFSET = 4
KEY_ID_SIZE = 4
TAG_SIZE = 16  # 128-bit truncated HMAC-SHA256 tag
OVERHEAD = HEADER_SIZE + TAG_SIZE  # 46
# a message fits MAX_PAYLOAD (the wire format's bound, which the simulator's medium
# applies too): sealed, 1400 bytes at most, below a typical MTU without fragmentation
MAX_DATAGRAM = MAX_PAYLOAD + OVERHEAD
KEY_SIZE = 32
NONCE_SIZE = 8
WINDOW = 64  # replay window, in counter values
_KEY_LABEL = b"encircle datagram v1"
_KEY_ID_LABEL = b"encircle key id v1"
#: Foreign key ids remembered at most (the least recently heard is forgotten first).
MAX_FOREIGN_FLEETS = 64


class KeyFileError(EncircleError, ValueError):
    """A fleet key file is missing, malformed or readable by other users."""


class Rejection(enum.Enum):
    """Why an incoming datagram was dropped (the keys of :attr:`Authenticator.rejected`)."""

    OVERSIZE = "oversize"
    TRUNCATED = "truncated"
    MALFORMED = "malformed"
    FOREIGN_FLEET = "foreign_fleet"
    BAD_TAG = "bad_tag"
    STALE = "stale"
    REPLAY = "replay"


def generate_key() -> bytes:
    """32 bytes from the operating system's CSPRNG."""
    return secrets.token_bytes(KEY_SIZE)


def format_key(key: bytes) -> str:
    """The text of a key file holding ``key`` (a comment line and 64 hex digits)."""
    if len(key) != KEY_SIZE:
        raise KeyFileError(f"a fleet key has {KEY_SIZE} bytes, got {len(key)}")
    return "# encircle fleet key (HMAC-SHA256); keep it secret, mode 0600\n" + key.hex() + "\n"


def write_key_file(path: str | os.PathLike[str], key: bytes | None = None) -> bytes:
    """Write a new key file atomically with permissions 0600; return the key."""
    key = generate_key() if key is None else key
    atomic_write_text(path, format_key(key), mode=0o600)
    return key


def parse_key(text: str, source: str = "<key>") -> bytes:
    """Parse key-file text: blank lines and ``#`` comments ignored, one line of 64 hex."""
    lines = [ln.strip() for ln in text.splitlines()]
    lines = [ln for ln in lines if ln and not ln.startswith("#")]
    if len(lines) != 1:
        raise KeyFileError(f"{source}: expected one line of {2 * KEY_SIZE} hex digits")
    try:
        key = bytes.fromhex(lines[0])
    except ValueError:
        raise KeyFileError(f"{source}: the key is not hexadecimal") from None
    if len(key) != KEY_SIZE:
        raise KeyFileError(f"{source}: the key has {len(key)} bytes, expected {KEY_SIZE}")
    return key


def read_key_file(path: str | os.PathLike[str], *, check_mode: bool = True) -> bytes:
    """Read a fleet key file; refuse it (like ssh) if group or others may read it."""
    p = Path(path)
    try:
        st = p.stat()
    except OSError as exc:
        raise KeyFileError(f"{p}: cannot read key file ({exc.strerror})") from None
    text = read_input_text(p, "key file", limit=MAX_KEY_FILE_BYTES, error=KeyFileError)
    if check_mode and st.st_mode & (stat.S_IRWXG | stat.S_IRWXO):
        raise KeyFileError(
            f"{p}: key file permissions {stat.S_IMODE(st.st_mode):04o} are too open; "
            "run chmod 600 on it"
        )
    return parse_key(text, str(p))


def derive_datagram_key(fleet_key: bytes) -> bytes:
    """The MAC key of the datagram envelope, derived from the fleet key."""
    return hmac.new(fleet_key, _KEY_LABEL, hashlib.sha256).digest()


def derive_key_id(fleet_key: bytes) -> bytes:
    """The public 4-byte identifier of a fleet key (reveals nothing usable of the key)."""
    return hmac.new(fleet_key, _KEY_ID_LABEL, hashlib.sha256).digest()[:KEY_ID_SIZE]


def seal_envelope(
    mac_key: bytes, key_id: bytes, nonce: bytes, timestamp_us: int, counter: int, payload: bytes
) -> bytes:
    """One envelope (header, payload, tag) with explicit fields; see the module doc."""
    head = HEADER.pack(MAGIC, VERSION, 0, key_id, nonce, timestamp_us, counter, len(payload))
    body = head + payload
    return body + hmac.digest(mac_key, body, "sha256")[:TAG_SIZE]


@dataclass(frozen=True)
class ForeignFleet:
    """Traffic heard under another key id on our group.

    key_id: the 4-byte identifier; datagrams: how many were heard; first_heard_s and
    last_heard_s: wall-clock times (s since the Unix epoch, our clock).
    """

    key_id: bytes
    datagrams: int
    first_heard_s: float
    last_heard_s: float


@dataclass(frozen=True)
class ClockOffset:
    """How far our clock is from the peers', measured on authenticated datagrams.

    offset_s: median over the recent peers of (peer timestamp - our clock), s; add it to
    our clock to agree with them (0.0 with no peer).  peers: peers (sender nonces) in the
    estimate.  agreeing: peers whose offset is within ``tolerance_s`` of the median.
    tolerance_s: the window used (the Authenticator's ``max_skew_s``).
    """

    offset_s: float
    peers: int
    agreeing: int
    tolerance_s: float

    @property
    def skewed(self) -> bool:
        """True when a majority of the peers puts our clock outside the window."""
        return (
            self.peers > 0
            and abs(self.offset_s) > self.tolerance_s
            and 2 * self.agreeing > self.peers
        )


@dataclass
class _PeerClock:
    """Last clock offset measured for one sender boot."""

    offset_s: float
    counter: int
    heard_s: float


@dataclass
class _Stream:
    """Replay state of one sender boot: highest counter and a bitmap below it."""

    highest: int
    bitmap: int  # bit i set: counter (highest - i) was accepted
    last_seen: float


@dataclass
class Opened:
    """An accepted datagram: the sender's per-boot nonce and the protocol payload."""

    nonce: bytes
    payload: bytes
    timestamp_s: float
    counter: int


@dataclass
class Authenticator:
    """Seals outgoing payloads and opens incoming datagrams, with replay protection.

    Parameters
    ----------
    fleet_key:
        The 32-byte fleet key (from :func:`read_key_file`).
    max_skew_s:
        A datagram whose timestamp differs from the receiver's clock by more than this
        (seconds) is rejected as stale.  Clocks of the drones must agree to better than
        this (GPS or NTP time).
    clock:
        Wall-clock source in seconds since the Unix epoch (injectable for tests).
    nonce:
        This sender's per-boot nonce (random by default).
    max_streams:
        Sender boots remembered at most (replay windows and clock offsets).
    clock_horizon_s:
        A peer's clock offset counts in :meth:`clock_offset` for this long (s) after its
        last authenticated datagram.

    Accessors for the drone core and the station: :attr:`key_id`,
    :meth:`foreign_fleets` (other fleets heard, with counts and last-heard times) and
    :meth:`clock_offset` (median offset of our clock from the peers').

    Replay guarantee: a sender's stream is remembered for at least ``2 * max_skew_s``
    after its last accepted datagram, and every datagram older than ``max_skew_s`` is
    stale, so each sealed datagram is accepted at most once per receiver (up to
    ``max_streams`` simultaneously active senders).
    """

    fleet_key: bytes
    max_skew_s: float = 5.0
    clock: Callable[[], float] = time.time
    nonce: bytes = field(default_factory=lambda: secrets.token_bytes(NONCE_SIZE))
    max_streams: int = 4096
    clock_horizon_s: float = 30.0
    counter: int = 0
    rejected: dict[str, int] = field(default_factory=lambda: {r.value: 0 for r in Rejection})
    accepted: int = 0
    echoes: int = 0
    _mac_key: bytes = field(init=False, repr=False)
    key_id: bytes = field(init=False)
    _streams: OrderedDict[bytes, _Stream] = field(init=False, repr=False)
    _foreign: OrderedDict[bytes, ForeignFleet] = field(init=False, repr=False)
    _clocks: OrderedDict[bytes, _PeerClock] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        if len(self.fleet_key) != KEY_SIZE:
            raise KeyFileError(f"a fleet key has {KEY_SIZE} bytes, got {len(self.fleet_key)}")
        if len(self.nonce) != NONCE_SIZE:
            raise ValueError(f"nonce must have {NONCE_SIZE} bytes")
        self._mac_key = derive_datagram_key(self.fleet_key)
        self.key_id = derive_key_id(self.fleet_key)
        self._streams = OrderedDict()
        self._foreign = OrderedDict()
        self._clocks = OrderedDict()

    @property
    def rejected_total(self) -> int:
        """Number of datagrams dropped for any reason (echoes not included)."""
        return sum(self.rejected.values())

    def _tag(self, data: bytes) -> bytes:
        return hmac.digest(self._mac_key, data, "sha256")[:TAG_SIZE]  # one-shot, C fast path

    def seal(self, payload: bytes) -> bytes:
        """Wrap ``payload`` in an authenticated envelope (increments the counter)."""
        if len(payload) > MAX_PAYLOAD:
            raise ValueError(f"payload of {len(payload)} bytes exceeds {MAX_PAYLOAD}")
        self.counter += 1
        if self.counter >= 2**32:
            raise EncircleError("datagram counter exhausted; restart with a new nonce")
        ts_us = int(self.clock() * 1e6)
        return seal_envelope(self._mac_key, self.key_id, self.nonce, ts_us, self.counter, payload)

    def _reject(self, why: Rejection) -> None:
        self.rejected[why.value] += 1

    def open(self, datagram: bytes) -> Opened | None:
        """Verify ``datagram``; return its content, or ``None`` if dropped (counted).

        Own echoes (our nonce) return ``None`` and count in :attr:`echoes`, not as
        rejections.  Never raises on any input.
        """
        if len(datagram) > MAX_DATAGRAM:
            self._reject(Rejection.OVERSIZE)
            return None
        if len(datagram) < OVERHEAD:
            self._reject(Rejection.TRUNCATED)
            return None
        magic, version, flags, key_id, nonce, ts_us, counter, length = HEADER.unpack_from(datagram)
        if magic != MAGIC or version != VERSION or flags != 0 or counter == 0:
            self._reject(Rejection.MALFORMED)
            return None
        if len(datagram) != OVERHEAD + length:
            self._reject(
                Rejection.TRUNCATED if len(datagram) < OVERHEAD + length else Rejection.MALFORMED
            )
            return None
        if key_id != self.key_id:
            self._reject(Rejection.FOREIGN_FLEET)
            self._heard_foreign(bytes(key_id))
            return None
        body = datagram[: HEADER_SIZE + length]
        if not hmac.compare_digest(self._tag(body), datagram[HEADER_SIZE + length :]):
            self._reject(Rejection.BAD_TAG)
            return None
        if nonce == self.nonce:
            self.echoes += 1
            return None
        now = self.clock()
        ts = ts_us / 1e6
        self._measure_clock(bytes(nonce), ts - now, counter, now)
        if abs(now - ts) > self.max_skew_s:
            self._reject(Rejection.STALE)
            return None
        if not self._check_and_update(nonce, counter, now):
            self._reject(Rejection.REPLAY)
            return None
        self.accepted += 1
        return Opened(
            nonce=nonce,
            payload=bytes(datagram[HEADER_SIZE : HEADER_SIZE + length]),
            timestamp_s=ts,
            counter=counter,
        )

    def _check_and_update(self, nonce: bytes, counter: int, now: float) -> bool:
        self._expire(now)
        st = self._streams.get(nonce)
        if st is None:
            if len(self._streams) >= self.max_streams:
                self._streams.popitem(last=False)
            self._streams[nonce] = _Stream(highest=counter, bitmap=1, last_seen=now)
            return True
        if counter > st.highest:
            shift = counter - st.highest
            st.bitmap = ((st.bitmap << shift) | 1) & ((1 << WINDOW) - 1) if shift < WINDOW else 1
            st.highest = counter
        else:
            offset = st.highest - counter
            if offset >= WINDOW or st.bitmap & (1 << offset):
                return False
            st.bitmap |= 1 << offset
        st.last_seen = now
        self._streams.move_to_end(nonce)
        return True

    def _expire(self, now: float) -> None:
        horizon = now - 2.0 * self.max_skew_s
        while self._streams:
            nonce, st = next(iter(self._streams.items()))
            if st.last_seen >= horizon:
                break
            del self._streams[nonce]

    def _heard_foreign(self, key_id: bytes) -> None:
        now = self.clock()
        known = self._foreign.pop(key_id, None)
        if known is None:
            if len(self._foreign) >= MAX_FOREIGN_FLEETS:
                self._foreign.popitem(last=False)
            known = ForeignFleet(key_id, 0, now, now)
        self._foreign[key_id] = ForeignFleet(key_id, known.datagrams + 1, known.first_heard_s, now)

    def _measure_clock(self, nonce: bytes, offset_s: float, counter: int, now: float) -> None:
        peer = self._clocks.get(nonce)
        if peer is not None and counter <= peer.counter:
            return  # not newer than what this sender already told us (a replay or reorder)
        if peer is None and len(self._clocks) >= self.max_streams:
            self._clocks.popitem(last=False)
        self._clocks[nonce] = _PeerClock(offset_s, counter, now)
        self._clocks.move_to_end(nonce)

    def foreign_fleets(self, within_s: float | None = None) -> list[ForeignFleet]:
        """Other fleets heard on the group (one entry per key id), least recently heard
        first; ``within_s``: only those heard in the last ``within_s`` s (our clock)."""
        fleets = list(self._foreign.values())
        if within_s is None:
            return fleets
        horizon = self.clock() - within_s
        return [f for f in fleets if f.last_heard_s >= horizon]

    def clock_offset(self) -> ClockOffset:
        """The robust estimate of our clock's offset from the peers heard in the last
        :attr:`clock_horizon_s` seconds (see :class:`ClockOffset`)."""
        horizon = self.clock() - self.clock_horizon_s
        while self._clocks:
            nonce, peer = next(iter(self._clocks.items()))
            if peer.heard_s >= horizon:
                break
            del self._clocks[nonce]
        offsets = [p.offset_s for p in self._clocks.values()]
        if not offsets:
            return ClockOffset(0.0, 0, 0, self.max_skew_s)
        median = statistics.median(offsets)
        agreeing = sum(1 for o in offsets if abs(o - median) <= self.max_skew_s)
        return ClockOffset(float(median), len(offsets), agreeing, self.max_skew_s)

    @property
    def active_streams(self) -> int:
        """Number of sender boots currently remembered by the replay window."""
        return len(self._streams)

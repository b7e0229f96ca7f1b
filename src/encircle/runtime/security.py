"""Datagram authentication for the drone-to-drone multicast link.

Every datagram on the fleet's multicast group is an *envelope* around one protocol
payload (the bytes of :func:`encircle.protocol.encode`).  The envelope is authenticated
with HMAC-SHA256 under a fleet-wide key, in the spirit of MAVLink 2 signing: a
timestamp bounds how old a datagram may be, a per-sender counter with a sliding replay
window makes every datagram acceptable at most once, and a random per-boot nonce lets a
drone recognise its own echoes without giving drones identities.

Wire layout (all integers big-endian, 42 bytes of overhead)::

    offset size field
    0      2    magic        b"\\xe5\\xc1"
    2      1    version      1
    3      1    flags        0 (reserved; a datagram with any flag set is rejected)
    4      8    nonce        random per boot of the sender (anonymous, not an identity)
    12     8    timestamp_us sender wall clock, microseconds since the Unix epoch
    20     4    counter      per-boot datagram counter, starts at 1, never repeats
    24     2    length       payload length in bytes
    26     n    payload      protocol wire format
    26+n   16   tag          HMAC-SHA256(k_dgram, bytes[0 : 26+n]) truncated to 128 bits

The MAC key is derived from the fleet key, ``k_dgram = HMAC-SHA256(fleet_key,
b"encircle datagram v1")``, so that the same key file can later serve other purposes
without cross-protocol reuse.  Key files hold 32 random bytes as 64 hex digits.
"""

from __future__ import annotations

import enum
import hashlib
import hmac
import os
import secrets
import stat
import struct
import time
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from encircle._io import atomic_write_text
from encircle.errors import EncircleError

MAGIC = b"\xe5\xc1"
VERSION = 1
HEADER = struct.Struct(">2sBB8sQIH")
HEADER_SIZE = HEADER.size  # 26
TAG_SIZE = 16  # 128-bit truncated HMAC-SHA256 tag
OVERHEAD = HEADER_SIZE + TAG_SIZE
MAX_PAYLOAD = 1400 - OVERHEAD  # stay below a typical MTU without fragmentation
KEY_SIZE = 32
NONCE_SIZE = 8
WINDOW = 64  # replay window, in counter values
_KEY_LABEL = b"encircle datagram v1"


class KeyFileError(EncircleError, ValueError):
    """A fleet key file is missing, malformed or readable by other users."""


class Rejection(enum.Enum):
    """Why an incoming datagram was dropped (the keys of :attr:`Authenticator.rejected`)."""

    TRUNCATED = "truncated"
    MALFORMED = "malformed"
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
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise KeyFileError(f"{p}: cannot read key file ({exc.strerror})") from None
    except UnicodeDecodeError:
        raise KeyFileError(f"{p}: the key file is not text") from None
    if check_mode and st.st_mode & (stat.S_IRWXG | stat.S_IRWXO):
        raise KeyFileError(
            f"{p}: key file permissions {stat.S_IMODE(st.st_mode):04o} are too open; "
            "run chmod 600 on it"
        )
    return parse_key(text, str(p))


def derive_datagram_key(fleet_key: bytes) -> bytes:
    """The MAC key of the datagram envelope, derived from the fleet key."""
    return hmac.new(fleet_key, _KEY_LABEL, hashlib.sha256).digest()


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
    counter: int = 0
    rejected: dict[str, int] = field(default_factory=lambda: {r.value: 0 for r in Rejection})
    accepted: int = 0
    echoes: int = 0
    _mac_key: bytes = field(init=False, repr=False)
    _streams: OrderedDict[bytes, _Stream] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        if len(self.fleet_key) != KEY_SIZE:
            raise KeyFileError(f"a fleet key has {KEY_SIZE} bytes, got {len(self.fleet_key)}")
        if len(self.nonce) != NONCE_SIZE:
            raise ValueError(f"nonce must have {NONCE_SIZE} bytes")
        self._mac_key = derive_datagram_key(self.fleet_key)
        self._streams = OrderedDict()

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
        head = HEADER.pack(MAGIC, VERSION, 0, self.nonce, ts_us, self.counter, len(payload))
        body = head + payload
        return body + self._tag(body)

    def _reject(self, why: Rejection) -> None:
        self.rejected[why.value] += 1

    def open(self, datagram: bytes) -> Opened | None:
        """Verify ``datagram``; return its content, or ``None`` if dropped (counted).

        Own echoes (our nonce) return ``None`` and count in :attr:`echoes`, not as
        rejections.  Never raises on any input.
        """
        if len(datagram) < OVERHEAD:
            self._reject(Rejection.TRUNCATED)
            return None
        magic, version, flags, nonce, ts_us, counter, length = HEADER.unpack_from(datagram)
        if magic != MAGIC or version != VERSION or flags != 0 or counter == 0:
            self._reject(Rejection.MALFORMED)
            return None
        if len(datagram) != OVERHEAD + length:
            self._reject(
                Rejection.TRUNCATED if len(datagram) < OVERHEAD + length else Rejection.MALFORMED
            )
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

    @property
    def active_streams(self) -> int:
        """Number of sender boots currently remembered by the replay window."""
        return len(self._streams)

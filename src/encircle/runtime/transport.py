"""Authenticated UDP multicast between the drones of a fleet (asyncio).

One :class:`MulticastTransport` per drone joins the fleet's multicast group, seals every
outgoing protocol payload with :class:`~encircle.runtime.security.Authenticator` and hands
only authenticated, fresh, non-replayed payloads of *other* drones to its callback.
Everything else is dropped and counted; nothing a peer (or an attacker) sends can raise
out of the receive path.

Defaults: group ``239.255.42.99`` (IPv4 organisation-local scope, RFC 2365), port
``14650`` (unassigned, away from MAVLink's 14550/14540/14580), TTL 1 (one hop: the
drones' shared Wi-Fi/mesh segment).  For a fleet on one machine use interface
``127.0.0.1`` with TTL 0.
"""

from __future__ import annotations

import asyncio
import contextlib
import ipaddress
import socket
import struct
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from encircle.errors import EncircleError
from encircle.runtime.security import Authenticator, Opened

DEFAULT_GROUP = "239.255.42.99"
DEFAULT_PORT = 14650


class TransportError(EncircleError):
    """The multicast socket cannot be set up (bad group, interface or port)."""


@dataclass(frozen=True)
class MulticastConfig:
    """Where the fleet talks.

    group: IPv4 multicast address; port: UDP port; interface: IPv4 address of the local
    interface to send from and join on (``"0.0.0.0"``: let the routing table choose);
    ttl: IP multicast TTL (0 = this host only, 1 = the local link); loop: deliver our own
    datagrams to sockets of this host too (needed when several drones share one host).
    """

    group: str = DEFAULT_GROUP
    port: int = DEFAULT_PORT
    interface: str = "0.0.0.0"
    ttl: int = 1
    loop: bool = True

    def __post_init__(self) -> None:
        try:
            g = ipaddress.IPv4Address(self.group)
            ipaddress.IPv4Address(self.interface)
        except ValueError as exc:
            raise TransportError(f"bad address: {exc}") from None
        if not g.is_multicast:
            raise TransportError(f"group {self.group} is not an IPv4 multicast address")
        if not 1 <= self.port <= 65535:
            raise TransportError(f"port {self.port} is not in 1..65535")
        if not 0 <= self.ttl <= 255:
            raise TransportError(f"ttl {self.ttl} is not in 0..255")

    @classmethod
    def loopback(cls, group: str = DEFAULT_GROUP, port: int = DEFAULT_PORT) -> MulticastConfig:
        """The configuration for several drones on one machine (127.0.0.1, TTL 0)."""
        return cls(group=group, port=port, interface="127.0.0.1", ttl=0, loop=True)


def parse_group(text: str) -> tuple[str, int]:
    """Parse ``"ADDR:PORT"`` (or ``"ADDR"``, default port) into (group, port)."""
    host, sep, port_s = text.rpartition(":")
    if not sep:
        host, port_s = text, str(DEFAULT_PORT)
    try:
        port = int(port_s)
    except ValueError:
        raise TransportError(f"bad group {text!r}: port must be an integer") from None
    MulticastConfig(group=host, port=port)  # validates
    return host, port


def open_multicast_socket(config: MulticastConfig) -> socket.socket:
    """A non-blocking UDP socket bound to the group's port and joined to the group.

    SO_REUSEADDR and SO_REUSEPORT let several processes of one host bind the same port;
    binding to the group address keeps unrelated unicast traffic to that port out.
    """
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM, socket.IPPROTO_UDP)
    try:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        if hasattr(socket, "SO_REUSEPORT"):
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT, 1)
        sock.bind((config.group, config.port))
        iface = socket.inet_aton(config.interface)
        mreq = struct.pack("4s4s", socket.inet_aton(config.group), iface)
        sock.setsockopt(socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP, mreq)
        sock.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF, iface)
        sock.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, config.ttl)
        sock.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_LOOP, 1 if config.loop else 0)
        sock.setblocking(False)
    except OSError as exc:
        sock.close()
        raise TransportError(
            f"cannot join multicast group {config.group}:{config.port} on interface "
            f"{config.interface}: {exc.strerror or exc}"
        ) from None
    return sock


@dataclass
class TransportStats:
    """Datagram counters of one transport (received counts every datagram that arrived)."""

    sent: int = 0
    received: int = 0
    send_errors: int = 0
    bytes_sent: int = 0
    bytes_received: int = 0


Handler = Callable[[Opened, float], None]

#: Datagrams read at most per wake-up of the reader (the rest waits for the next one, so
#: a flood cannot starve the event loop).
DRAIN_MAX = 64
#: Datagrams read at most by one batch :meth:`MulticastTransport.drain` of a host that
#: polls once per control period (100 drones at 10 Hz: 100 states and BEATs a period).
BATCH_MAX = 1024
_RECV_SIZE = 65536  # larger than any UDP payload: an oversize datagram is read whole


class MulticastTransport:
    """Authenticated multicast endpoint of one drone.

    ``handler(opened, now)`` is called for every accepted datagram of another drone, with
    ``now`` from the event loop's monotonic clock (seconds).  Exceptions raised by the
    handler are caught and counted as ``handler_errors`` so that a peer cannot crash the
    drone by any payload.

    Receiving: one reader callback on the socket reads every datagram already queued
    (up to :data:`DRAIN_MAX`) in one event-loop wake-up, and :meth:`drain` does the same
    from the host's own timer (e.g. right after it broadcast, which on one host queues
    our own multicast echo at once).  :meth:`pause` removes the reader: datagrams then
    wait in the socket's buffer until the host's next :meth:`drain` (a host that polls at
    its control rate wakes once per period instead of once per datagram);
    :meth:`resume` puts it back.  Sending: straight to the non-blocking socket; a
    full send buffer drops the datagram and counts it in ``send_errors`` (UDP's own
    semantics, there is no queue to grow).
    """

    def __init__(
        self, config: MulticastConfig, auth: Authenticator, handler: Handler | None = None
    ) -> None:
        self.config = config
        self.auth = auth
        self.handler = handler
        self.stats = TransportStats()
        self.handler_errors = 0
        self.recv_errors = 0
        self._sock: socket.socket | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._dest = (config.group, config.port)
        self._reading = False

    async def start(self) -> None:
        """Open the socket and start receiving."""
        self._loop = asyncio.get_running_loop()
        self._sock = open_multicast_socket(self.config)
        self.resume()

    @property
    def reading(self) -> bool:
        """True while every arrival is read at once (the reader is installed)."""
        return self._reading

    def pause(self) -> None:
        """Stop reading on arrival: datagrams wait for the next :meth:`drain`."""
        if self._reading and self._sock is not None and self._loop is not None:
            self._loop.remove_reader(self._sock.fileno())
        self._reading = False

    def resume(self) -> None:
        """Read every datagram on arrival again (the default after :meth:`start`)."""
        if not self._reading and self._sock is not None and self._loop is not None:
            self._loop.add_reader(self._sock.fileno(), self.drain)
            self._reading = True

    def close(self) -> None:
        """Close the socket (idempotent)."""
        sock, self._sock = self._sock, None
        if sock is None:
            return
        if self._reading and self._loop is not None:
            with contextlib.suppress(ValueError, OSError, RuntimeError):
                self._loop.remove_reader(sock.fileno())
        self._reading = False
        sock.close()

    def drain(self, limit: int = DRAIN_MAX) -> int:
        """Read and handle every datagram already queued (at most ``limit``); returns how
        many were read.  Never raises on what a peer sent."""
        sock = self._sock
        if sock is None:
            return 0
        count = 0
        for _ in range(limit):
            try:
                data = sock.recv(_RECV_SIZE)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                self.recv_errors += 1
                break
            count += 1
            self._on_datagram(data)
        return count

    @property
    def rejected(self) -> int:
        """Datagrams dropped by authentication (forged, stale, replayed, truncated...)."""
        return self.auth.rejected_total

    def counters(self) -> dict[str, Any]:
        """All counters as a JSON-ready dict (sent, received, rejected, by reason, echoes)."""
        return {
            "sent": self.stats.sent,
            "received": self.stats.received,
            "accepted": self.auth.accepted,
            "echoes": self.auth.echoes,
            "rejected": self.auth.rejected_total,
            "rejected_by_reason": dict(self.auth.rejected),
            "send_errors": self.stats.send_errors,
            "recv_errors": self.recv_errors,
            "handler_errors": self.handler_errors,
            "bytes_sent": self.stats.bytes_sent,
            "bytes_received": self.stats.bytes_received,
        }

    def send(self, payload: bytes) -> None:
        """Seal ``payload`` and multicast it (never raises on a transient send error)."""
        if self._sock is None:
            raise TransportError("transport is not started")
        data = self.auth.seal(payload)
        try:
            self._sock.sendto(data, self._dest)
        except OSError:  # a full send buffer (EAGAIN), no route, ...: the datagram is lost
            self.stats.send_errors += 1
            return
        self.stats.sent += 1
        self.stats.bytes_sent += len(data)

    def send_raw(self, data: bytes) -> None:
        """Send bytes as they are, without sealing (for fault injection in tests)."""
        if self._sock is None:
            raise TransportError("transport is not started")
        with contextlib.suppress(OSError):
            self._sock.sendto(data, self._dest)

    def _on_datagram(self, data: bytes) -> None:
        self.stats.received += 1
        self.stats.bytes_received += len(data)
        opened = self.auth.open(data)
        if opened is None or self.handler is None:
            return
        now = self._loop.time() if self._loop is not None else 0.0
        try:
            self.handler(opened, now)
        except Exception:
            self.handler_errors += 1

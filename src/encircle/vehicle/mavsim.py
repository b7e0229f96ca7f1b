"""A simulated copter that speaks MAVLink 2 over UDP, the way ArduPilot SITL does.

:class:`SimCopter` is the thin UDP server around the sans-IO
:class:`encircle.vehicle.autopilot.SimAutopilot` (which holds every behaviour: flight
modes, setpoints, telemetry, battery, signing).  Like a SITL vehicle it sends its
telemetry to a fixed UDP address (``127.0.0.1:14550`` by default) and answers whoever
talks to it: every outgoing datagram goes to the fixed target and to the last few peers
heard from.  ``encircle vehicle-sim`` runs it.
"""

from __future__ import annotations

import math
import select
import socket
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from encircle.control.config import ControllerConfig
from encircle.vehicle.autopilot import SimAutopilot, SimCopterConfig, SimCopterError
from encircle.vehicle.model import QuadrotorParams

__all__ = ["SimAutopilot", "SimCopter", "SimCopterConfig", "SimCopterError"]


class SimCopter:
    """One simulated MAVLink copter on a UDP socket (see the module docstring).

    Drive it with :meth:`run` (blocking, bounded by ``duration_s`` or ``stop``) or by
    calling :meth:`service` repeatedly from your own loop.  :attr:`autopilot` is the
    simulated autopilot; the most used parts of its state are mirrored as properties.

    Raises
    ------
    SimCopterError
        When the socket cannot be bound.
    """

    def __init__(
        self,
        config: SimCopterConfig | None = None,
        *,
        params: QuadrotorParams | None = None,
        controller: ControllerConfig | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        cfg = config if config is not None else SimCopterConfig()
        self.clock = clock
        self.autopilot = SimAutopilot(
            cfg, params=params, controller=controller, now=clock(), wall_time_s=time.time()
        )
        try:
            self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            self.sock.bind(cfg.bind)
            self.sock.setblocking(False)
        except OSError as exc:
            raise SimCopterError(f"cannot bind {cfg.bind[0]}:{cfg.bind[1]}: {exc}") from None
        self.peers: list[tuple[str, int]] = [cfg.target]
        self.sent = 0

    # -- mirrors of the autopilot's state ---------------------------------------------
    @property
    def config(self) -> SimCopterConfig:
        return self.autopilot.config

    @property
    def mode(self) -> str:
        return self.autopilot.mode

    @property
    def armed(self) -> bool:
        return self.autopilot.armed

    @property
    def in_air(self) -> bool:
        return self.autopilot.in_air

    @property
    def position_ned(self) -> np.ndarray[Any, np.dtype[np.float64]]:
        """True position (3,) m in the local NED frame (origin: home)."""
        return self.autopilot.position_ned

    @property
    def setpoints_received(self) -> int:
        return self.autopilot.setpoints_received

    @property
    def messages_received(self) -> int:
        return self.autopilot.messages_received

    @property
    def rejected_messages(self) -> int:
        return self.autopilot.rejected_messages

    def status(self) -> dict[str, Any]:
        """The autopilot's true state and counters as a JSON-ready dict."""
        return self.autopilot.status()

    @property
    def address(self) -> tuple[str, int]:
        """The local (host, port) the copter listens on."""
        host, port = self.sock.getsockname()[:2]
        return str(host), int(port)

    def close(self) -> None:
        """Close the socket."""
        self.sock.close()

    # -- the socket loop ---------------------------------------------------------------
    def run(self, duration_s: float | None = None, stop: Callable[[], bool] | None = None) -> None:
        """Serve until ``duration_s`` elapsed or ``stop()`` returns True."""
        end = math.inf if duration_s is None else self.clock() + duration_s
        while self.clock() < end and not (stop is not None and stop()):
            wake = min(self.autopilot.next_deadline, end)
            timeout = max(0.0, wake - self.clock())
            try:
                select.select([self.sock], [], [], min(timeout, 0.1))
            except (OSError, ValueError):
                return
            self.service()

    def service(self) -> None:
        """Receive pending datagrams, advance the autopilot to now, send what it returns."""
        for _ in range(256):
            try:
                data, addr = self.sock.recvfrom(4096)
            except OSError:  # BlockingIOError: nothing more; others: the socket is gone
                break
            if addr not in self.peers:
                self.peers.append(addr)
                del self.peers[1:-4]  # the fixed target plus the last few clients
            self._send(self.autopilot.receive(data, self.clock()))
        self._send(self.autopilot.step(self.clock()))

    def _send(self, packets: list[bytes]) -> None:
        for buf in packets:
            for peer in self.peers:
                try:
                    self.sock.sendto(buf, peer)
                    self.sent += 1
                except OSError:
                    pass

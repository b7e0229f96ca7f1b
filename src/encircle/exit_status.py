"""Exit statuses of the ``encircle`` commands (the contract of ``run_agent`` too).

The table in docs/runtime.md and the ``--help`` of ``agent`` and ``fleet`` list them.
"""

from __future__ import annotations

import enum


class ExitStatus(enum.IntEnum):
    """How a command (or one drone process) ended."""

    #: A clean end: the command finished, or the drone was stopped and landed (or RTL).
    OK = 0
    #: Start-up failed: no autopilot heartbeat, no position fix, arming or take-off
    #: refused, or a fleet whose drones failed.
    STARTUP_FAILED = 1
    #: Bad input or an unusable file: one line on stderr, nothing written.
    USAGE = 2
    #: The flight was ended by a failsafe (autopilot link lost, neighbours lost,
    #: implausible or stale telemetry, clock skew in the air).
    FAILSAFE = 3
    #: Take-off refused: another fleet is on the group, or this drone's clock is off.
    REFUSED = 4
    #: Interrupted by Ctrl-C in a command that is not a drone (SIGINT).
    INTERRUPTED = 130


__all__ = ["ExitStatus"]

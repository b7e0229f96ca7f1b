"""Exit statuses of the ``encircle`` commands (the contract of ``run_agent`` too).

The table in docs/runtime.md and the ``--help`` of ``agent``, ``fleet``, ``keygen`` and
``vehicle-sim`` list them.
"""

from __future__ import annotations

import enum


class ExitStatus(enum.IntEnum):
    """How a command (or one drone process) ended."""

    #: A clean end: the command finished, or the drone was stopped and landed (or RTL).
    OK = 0
    #: The run failed: for ``agent`` a start-up failure (no autopilot heartbeat, no fix,
    #: arming or take-off refused, take-off refused because of another fleet or clock
    #: skew), a failsafe that ended the flight, or LAND/RTL not confirmed; for ``fleet``
    #: a process of the fleet failed.
    FAILED = 1
    #: Bad input or an unusable file: one line on stderr, nothing written.
    USAGE = 2
    #: Interrupted by Ctrl-C in a command that is not a drone (SIGINT).
    INTERRUPTED = 130


__all__ = ["ExitStatus"]

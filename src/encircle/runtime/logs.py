"""Structured logs of the runtime: one JSON object per line.

Each record has ``t`` (wall clock, s since the Unix epoch), ``event`` (a short name) and
the event's fields.  A log is an append-only stream (a crashed drone must leave the
lines it wrote), so it is the one output of the runtime that is not written atomically.
"""

from __future__ import annotations

import json
import os
import sys
import time
from typing import IO, Any

from encircle._io import jsonable


class JsonLinesLog:
    """Write events as JSON lines to a file (appended) or to a stream (stderr default)."""

    def __init__(self, path: str | os.PathLike[str] | None = None, stream: IO[str] | None = None):
        self._own = path is not None
        if path is not None:
            self._fh: IO[str] = open(path, "a", encoding="utf-8", buffering=1)  # noqa: SIM115
        else:
            self._fh = stream if stream is not None else sys.stderr
        self.records = 0

    def event(self, event: str, **fields: Any) -> None:
        """Write one record (never raises on an unwritable stream)."""
        record = {"t": round(time.time(), 3), "event": event, **fields}
        try:
            self._fh.write(json.dumps(jsonable(record), allow_nan=False) + "\n")
        except (OSError, ValueError):
            return
        self.records += 1

    def close(self) -> None:
        """Close the file (streams given by the caller are left open)."""
        if self._own:
            self._fh.close()

"""Operator commands on the wire: the mission chunker and the sans-IO mission reassembler.

A whole-mission update is the mission's TOML text (:func:`encircle.mission.dumps_mission`,
UTF-8) cut into :class:`~encircle.protocol.messages.MissionChunkMessage` chunks of
``CHUNK_DATA`` bytes; every chunk carries the update's epoch, the chunk count, the total
length and the SHA-256 digest of the whole text.  The receiver feeds every chunk it gets
(in any order, with duplicates) to a :class:`MissionReassembler`; once all the chunks of
one epoch are there it checks the digest, parses and validates the mission and returns
either :class:`MissionAdopted` or :class:`MissionRefused` with the reason.

The reassembler owns no socket and no clock: the host passes ``now`` (seconds on its own
monotonic clock).  It trusts nothing it is given: the wire decoder already bounds the
length (``MAX_MISSION_BYTES``) and the chunk geometry; here the chunks of one epoch must
agree on count, length and digest, an epoch not above the one adopted is refused, at most
``max_pending`` transfers are buffered at a time and each expires after ``timeout_s``.

Epochs: the station draws pose, mission and command epochs from one increasing counter.
A drone keeps one *mission epoch* (the highest pose or mission update it adopted) and
one *command epoch* (the highest command it obeyed); a message whose epoch is not above
the drone's epoch of its class is ignored (:class:`OperatorEpochs` keeps both).  When
the host adopts a pose it calls :meth:`MissionReassembler.advance` so that an older
mission update arriving late is refused.
"""

from __future__ import annotations

import enum
import hashlib
import math
from collections.abc import Callable
from dataclasses import dataclass, field

from encircle.errors import EncircleError, MissionError
from encircle.mission import Mission, dumps_mission, loads_mission
from encircle.protocol.messages import (
    CHUNK_DATA,
    MAX_MISSION_BYTES,
    CommandMessage,
    MissionChunkMessage,
)

#: Most harmonics a mission update may carry (a signature of 2 x 2048 samples).
MAX_UPDATE_HARMONICS = 2048
#: Largest scale (m per signature unit) a mission update may set.
MAX_UPDATE_SCALE_M = 10_000.0


class RefusalReason(enum.Enum):
    """Why a mission update was not adopted."""

    STALE_EPOCH = "stale_epoch"  # not above the mission epoch already flown
    INCONSISTENT = "inconsistent"  # chunks of one epoch disagree on count/length/digest
    DIGEST = "digest_mismatch"  # the reassembled text does not hash to the digest
    NOT_UTF8 = "not_utf8"
    INVALID = "invalid_mission"  # not a valid mission file, or outside the caps
    REJECTED = "rejected_by_host"  # the host's own check refused it


@dataclass(frozen=True)
class MissionAdopted:
    """A complete, checked mission update: adopt ``mission`` at ``epoch``."""

    epoch: int
    mission: Mission


@dataclass(frozen=True)
class MissionRefused:
    """A mission update that must not be adopted, and why (``detail``: one line)."""

    epoch: int
    reason: RefusalReason
    detail: str


MissionOutcome = MissionAdopted | MissionRefused


def mission_chunks(mission: Mission | str, epoch: int) -> list[MissionChunkMessage]:
    """Cut a mission (or its TOML text) into the chunks of one update at ``epoch``.

    Raises :class:`encircle.errors.MissionError` when the text exceeds
    ``MAX_MISSION_BYTES``.
    """
    text = dumps_mission(mission) if isinstance(mission, Mission) else mission
    data = text.encode("utf-8")
    if not 1 <= len(data) <= MAX_MISSION_BYTES:
        raise MissionError(
            f"a mission update must be 1..{MAX_MISSION_BYTES} bytes of TOML, got {len(data)}"
        )
    digest = hashlib.sha256(data).digest()
    count = -(-len(data) // CHUNK_DATA)
    return [
        MissionChunkMessage(
            epoch, i, count, len(data), digest, data[i * CHUNK_DATA : (i + 1) * CHUNK_DATA]
        )
        for i in range(count)
    ]


def check_update(mission: Mission) -> str | None:
    """The caps every mission update must respect; returns the reason it breaks one."""
    h = mission.shape.harmonics
    if len(h.index) > MAX_UPDATE_HARMONICS:
        return f"{len(h.index)} harmonics, at most {MAX_UPDATE_HARMONICS} allowed"
    scale = mission.shape.pose.scale
    if not (math.isfinite(scale) and 0.0 < scale <= MAX_UPDATE_SCALE_M):
        return f"scale {scale} m is not in (0, {MAX_UPDATE_SCALE_M:g}]"
    return None


@dataclass
class _Transfer:
    count: int
    total: int
    digest: bytes
    started_s: float
    parts: dict[int, bytes] = field(default_factory=dict)


@dataclass
class MissionReassembler:
    """Collects mission chunks and returns a checked mission update (sans-IO).

    Parameters
    ----------
    epoch:
        The mission epoch the host flies now (updates at or below it are refused).
    max_pending:
        Transfers (distinct epochs) buffered at once; the oldest is dropped beyond it.
    timeout_s:
        A transfer not complete this many seconds after its first chunk is dropped.
    validate:
        Optional host check of a parsed mission (e.g. "no target below the ground"):
        returns None to accept or a one-line reason to refuse.
    """

    epoch: int = 0
    max_pending: int = 2
    timeout_s: float = 30.0
    validate: Callable[[Mission], str | None] | None = None
    refused: dict[str, int] = field(default_factory=lambda: {r.value: 0 for r in RefusalReason})
    adopted: int = 0
    _pending: dict[int, _Transfer] = field(default_factory=dict, repr=False)
    _done: set[int] = field(default_factory=set, repr=False)

    def advance(self, epoch: int) -> None:
        """The host adopted something at ``epoch`` (e.g. a pose): older updates are void."""
        if epoch > self.epoch:
            self.epoch = epoch
            for e in [e for e in self._pending if e <= epoch]:
                del self._pending[e]

    @property
    def pending(self) -> int:
        """Number of incomplete transfers buffered."""
        return len(self._pending)

    def _refuse(self, epoch: int, reason: RefusalReason, detail: str) -> MissionRefused:
        self.refused[reason.value] += 1
        self._pending.pop(epoch, None)
        self._done.add(epoch)
        if len(self._done) > 64:
            self._done = {e for e in self._done if e > self.epoch}
        return MissionRefused(epoch, reason, detail)

    def feed(self, chunk: MissionChunkMessage, now: float) -> MissionOutcome | None:
        """Take one chunk; returns an outcome once per epoch, None while incomplete.

        Chunks of an epoch already decided (adopted or refused), duplicates, and chunks of
        an epoch at or below the current one after its first refusal return None.
        """
        self._expire(now)
        e = chunk.epoch
        if e in self._done:
            return None
        if e <= self.epoch:
            return self._refuse(e, RefusalReason.STALE_EPOCH, f"epoch {e} <= {self.epoch}")
        tr = self._pending.get(e)
        if tr is None:
            while len(self._pending) >= self.max_pending:
                del self._pending[min(self._pending, key=lambda k: self._pending[k].started_s)]
            tr = _Transfer(chunk.count, chunk.total, bytes(chunk.digest), now)
            self._pending[e] = tr
        elif (tr.count, tr.total, tr.digest) != (chunk.count, chunk.total, bytes(chunk.digest)):
            return self._refuse(
                e, RefusalReason.INCONSISTENT, "chunks disagree on count, length or digest"
            )
        if not 0 <= chunk.index < tr.count:
            return self._refuse(e, RefusalReason.INCONSISTENT, "chunk index out of range")
        tr.parts.setdefault(chunk.index, bytes(chunk.data))
        if len(tr.parts) < tr.count:
            return None
        del self._pending[e]
        return self._complete(e, tr)

    def _complete(self, epoch: int, tr: _Transfer) -> MissionOutcome:
        data = b"".join(tr.parts[i] for i in range(tr.count))
        if len(data) != tr.total:
            return self._refuse(epoch, RefusalReason.INCONSISTENT, "length mismatch")
        if hashlib.sha256(data).digest() != tr.digest:
            return self._refuse(epoch, RefusalReason.DIGEST, "SHA-256 of the text differs")
        try:
            text = data.decode("utf-8")
        except UnicodeDecodeError:
            return self._refuse(epoch, RefusalReason.NOT_UTF8, "the mission is not UTF-8")
        try:
            mission = loads_mission(text, f"<mission update {epoch}>")
        except (EncircleError, ValueError, RecursionError) as exc:
            return self._refuse(epoch, RefusalReason.INVALID, str(exc))
        why = check_update(mission)
        if why is not None:
            return self._refuse(epoch, RefusalReason.INVALID, why)
        if self.validate is not None:
            why = self.validate(mission)
            if why is not None:
                return self._refuse(epoch, RefusalReason.REJECTED, why)
        self.epoch = epoch
        self._done.add(epoch)
        self.adopted += 1
        for e in [e for e in self._pending if e <= epoch]:
            del self._pending[e]
        return MissionAdopted(epoch, mission)

    def _expire(self, now: float) -> None:
        for e in [e for e, t in self._pending.items() if now - t.started_s > self.timeout_s]:
            del self._pending[e]


#: A command issued longer ago than this (s, operator's clock vs drone's) is not obeyed.
MAX_COMMAND_AGE_S = 10.0


@dataclass
class OperatorEpochs:
    """The drone side's epoch bookkeeping for operator messages (sans-IO).

    ``mission_epoch``: the highest pose or mission update adopted (0: the mission file);
    ``command_epoch``: the highest command obeyed.  The envelope has already dropped
    unsigned and replayed datagrams; these checks drop older epochs and stale commands.
    """

    mission_epoch: int = 0
    command_epoch: int = 0
    max_command_age_s: float = MAX_COMMAND_AGE_S
    ignored: int = 0

    def accept_pose(self, epoch: int) -> bool:
        """True (and the epoch is taken) when a pose of ``epoch`` must be adopted."""
        if epoch <= self.mission_epoch:
            self.ignored += 1
            return False
        self.mission_epoch = epoch
        return True

    def accept_mission(self, epoch: int) -> bool:
        """True (and the epoch is taken) when a complete mission update may be adopted."""
        return self.accept_pose(epoch)

    def accept_command(self, msg: CommandMessage, wall_s: float) -> bool:
        """True (and the epoch is taken) when ``msg`` must be obeyed now.

        ``wall_s``: the drone's wall clock (s since the Unix epoch).  A command is obeyed
        once: its epoch must be above the last obeyed one and it must have been issued
        within ``max_command_age_s`` (so a copy held back and sent much later is void).
        """
        fresh = abs(wall_s - msg.issued_at_s) <= self.max_command_age_s
        if msg.epoch <= self.command_epoch or not (math.isfinite(wall_s) and fresh):
            self.ignored += 1
            return False
        self.command_epoch = msg.epoch
        return True

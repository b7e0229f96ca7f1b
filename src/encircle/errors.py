"""Exception hierarchy.

Every error that encircle raises on purpose derives from :class:`EncircleError`, so that
the command line can turn it into one clear line on stderr and exit status 2.  Errors
caused by a user's input also derive from :class:`ValueError`.
"""


class EncircleError(Exception):
    """Base class of every error raised on purpose by encircle."""


class ShapeError(EncircleError, ValueError):
    """A shape signature, sample file, polygon or harmonic set is unusable."""


class MissionError(EncircleError, ValueError):
    """A mission file is malformed, of the wrong version, or inconsistent."""


class ScenarioError(EncircleError, ValueError):
    """A scenario file has an unknown key or a bad value."""


class ProtocolError(EncircleError):
    """A datagram cannot be decoded, or a protocol message is invalid."""

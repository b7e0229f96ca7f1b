"""The tunable parameters of the allocation protocols: names, types, bounds, checks.

Each protocol module defines its table (``PARAMETERS``: name -> :class:`Parameter`) next
to its agent class; :data:`encircle.protocol.PROTOCOLS` carries it, and every host checks
options against it with :func:`encircle.protocol.check_options` before it creates an
agent: the flight scenario's ``[protocol]`` table, ``encircle agent --protocol-option``,
the allocation host's ``[allocation] options`` and :func:`encircle.protocol.create_agent`
itself.  A value is an ``int`` or a ``float`` (SI units: seconds for names ending ``_s``).
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Mapping
from dataclasses import dataclass

from encircle.errors import ProtocolError

#: One protocol option's value (an integer parameter keeps ``int``).
OptionValue = int | float
#: Options as a host stores them: ``((name, value), ...)`` sorted by name.
Options = tuple[tuple[str, OptionValue], ...]


class OptionError(ProtocolError, ValueError):
    """A protocol option that the protocol does not have, or a value out of its bounds.

    ``key`` is the option's name and ``what`` the reason; ``str(error)`` is
    ``"KEY: what"``, which hosts prefix with the table or option they read it from.
    """

    def __init__(self, key: str, what: str) -> None:
        super().__init__(f"{key}: {what}")
        self.key = key
        self.what = what


@dataclass(frozen=True)
class Parameter:
    """One keyword parameter of an agent class.

    ``integer``: an integer parameter (else a real number; an integer is accepted for it
    and stored as a float); ``low`` / ``high``: inclusive bounds (``high`` None: none);
    ``low_open``: the value must be above ``low``, not equal to it.  Every value must be
    finite.  ``default``: the agent's default (the table does not set it, the agent's
    signature does; a test checks that the two agree).  ``summary``: one line for the
    docs, with the unit.
    """

    default: OptionValue
    summary: str
    integer: bool = False
    low: float = 0.0
    high: float | None = None
    low_open: bool = False

    def describe(self) -> str:
        """The accepted values in words, e.g. ``"an integer in [2, 34]"``."""
        what = "an integer" if self.integer else "a finite number"
        lo = f"{self.low:g}"
        if self.high is not None:
            hi = f"{self.high:g}"
            return f"{what} in {'(' if self.low_open else '['}{lo}, {hi}]"
        return f"{what} {'>' if self.low_open else '>='} {lo}"

    def check(self, key: str, value: object) -> OptionValue:
        """``value`` as the agent takes it (``int`` or ``float``); raises
        :class:`OptionError` naming ``key`` when it is not of the parameter's type or
        out of its bounds (a bool is not a number here)."""
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise OptionError(key, f"must be {self.describe()}, got {value!r}")
        v: OptionValue
        if self.integer:
            if not isinstance(value, int):
                raise OptionError(key, f"must be {self.describe()}, got {value!r}")
            v = int(value)
        else:
            v = float(value)
            if not math.isfinite(v):
                raise OptionError(key, f"must be {self.describe()}, got {value!r}")
        below = v <= self.low if self.low_open else v < self.low
        if below or (self.high is not None and v > self.high):
            raise OptionError(key, f"must be {self.describe()}, got {value!r}")
        return v

    def parse(self, key: str, text: str) -> OptionValue:
        """:meth:`check` of a value written as text (a command-line option)."""
        s = text.strip()
        value: object = s
        try:
            value = int(s)
        except ValueError:
            if not self.integer:
                with contextlib.suppress(ValueError):
                    value = float(s)
        return self.check(key, value)


def check_table(
    protocol: str, table: Mapping[str, Parameter], options: Mapping[str, object]
) -> Options:
    """``options`` checked against ``table`` (of protocol ``protocol``), sorted by name.

    Raises :class:`OptionError` for the first unknown name (the message lists the
    protocol's parameters, or says it has none) or bad value.
    """
    out: list[tuple[str, OptionValue]] = []
    for key in sorted(options):
        p = table.get(key)
        if p is None:
            known = ", ".join(sorted(table))
            has = f"its parameters: {known}" if known else "it has none"
            raise OptionError(key, f"not a parameter of protocol {protocol!r} ({has})")
        out.append((key, p.check(key, options[key])))
    return tuple(out)

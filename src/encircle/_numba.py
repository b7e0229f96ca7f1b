"""numba's ``njit`` for encircle's compiled loops, typed for mypy.

Only the simulator's hosts use compiled loops (the state channel, the bulk BEAT board);
each module that has them imports this lazily, so that a drone process never loads numba.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, TypeVar, cast

from numba import njit

_F = TypeVar("_F", bound=Callable[..., Any])


def jit(f: _F) -> _F:
    """``numba.njit(cache=True, nogil=True)``, typed as the function it compiles.  The
    compiled code is cached beside the module (numba's cache); ``NUMBA_DISABLE_JIT=1``
    runs the plain Python function instead."""
    return cast(_F, njit(cache=True, nogil=True)(f))

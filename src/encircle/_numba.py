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
    compiled code is cached where numba's cache finds room: ``NUMBA_CACHE_DIR`` when it
    is set, else beside the module, else the user's cache directory;
    ``NUMBA_DISABLE_JIT=1`` runs the plain Python function instead.

    With nowhere to cache (a read-only install run by a user without a writable home, as
    a service or in a read-only container) numba refuses ``cache=True`` with a
    RuntimeError at the decoration; the loops are then compiled in each process
    instead (some seconds at the first world's build), not refused."""
    try:
        return cast(_F, njit(cache=True, nogil=True)(f))
    except RuntimeError as exc:
        if "no locator available" not in str(exc):
            raise
        return cast(_F, njit(nogil=True)(f))

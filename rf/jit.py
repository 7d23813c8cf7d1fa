"""`jit`: numba's `njit(cache=True, nogil=True)`, still working where no cache directory is writable.

The compiled machine code is cached on disk (next to the source in `__pycache__`, else the
user-wide numba cache, or `NUMBA_CACHE_DIR`) so only the first process on a machine pays the
compile. Numba tries those places in turn but raises `RuntimeError` at decoration — i.e. at import
— when none of them is writable (a read-only install and home); then the kernel is compiled in
memory at its first call instead, every process paying the compile again. `nogil` lets other
threads (the simulator's physics, the server's event loop) run while a kernel works.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from typing import TypeVar

import numba

_log = logging.getLogger(__name__)
F = TypeVar("F", bound=Callable)


def jit(func: F) -> F:
    """Compile `func` in nopython mode without the GIL, cached on disk when a cache place is writable."""
    try:
        return numba.njit(cache=True, nogil=True)(func)
    except RuntimeError as exc:  # "cannot cache function ...: no locator available for file ..."
        if "no locator available" not in str(exc):
            raise
        _log.warning(
            "numba cache unavailable (%s); compiling %s in memory each run (set NUMBA_CACHE_DIR)",
            exc, func.__qualname__,
        )
        return numba.njit(cache=False, nogil=True)(func)

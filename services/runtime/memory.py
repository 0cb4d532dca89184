"""Handing memory back to the system after a backlog: what a long-running observer needs to stay flat.

An observer's loop yields the CPU to the control loop
(``runtime/scheduling.py``), so on a busy machine its queue can grow for a
moment: at 1,000 robots a second's wait holds about 7.5 MB of payloads. Once
the loop has caught up those payloads are freed, but the C allocator keeps
the pages in its heaps (they are reused, never returned), so the process's
resident size keeps the backlog's high-water mark for the rest of the run.
``Backlog`` notices a backlog and, when the queue is empty again, asks glibc
to return the free pages (``malloc_trim(0)``, which releases free pages in
the middle of every arena, not only at the top). On a C library without it
nothing is done, and that is said once.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import logging
from collections.abc import Callable
from typing import Any

log = logging.getLogger("zentrack.memory")

BACKLOG_BYTES = 4 << 20
"""Payload bytes taken in one pass that count as a backlog: about half a second of a 1,000-robot fleet."""


def _malloc_trim() -> Any:
    """glibc's ``malloc_trim``, or None for a C library without it."""
    try:
        trim = ctypes.CDLL(ctypes.util.find_library("c")).malloc_trim
    except (OSError, AttributeError, TypeError):
        return None
    trim.argtypes = [ctypes.c_size_t]
    trim.restype = ctypes.c_int
    return trim


_TRIM = _malloc_trim()


def release_freed_memory() -> bool:
    """Return the allocator's free pages to the system; False where the C library cannot (not glibc)."""
    if _TRIM is None:
        return False
    _TRIM(0)
    return True


class Backlog:
    """Watches a loop's passes: after one that took ``bound`` bytes or more, frees memory once the queue is empty.

    ``taken(nbytes, empty)`` is called after each pass with the bytes it took
    and whether the queue is now empty; ``releases`` counts the times memory
    was handed back (the health answer shows it).
    """

    def __init__(self, bound: int = BACKLOG_BYTES, release: Callable[[], bool] = release_freed_memory) -> None:
        if bound <= 0:
            raise ValueError(f"a backlog bound must be > 0 bytes, got {bound}")
        self.bound = bound
        self._release = release
        self.pending = False
        self.releases = 0
        self.peak_bytes = 0
        """The most payload bytes one pass took: how far behind the loop has been."""
        self._unsupported = False

    def taken(self, nbytes: int, empty: bool) -> bool:
        """One pass took ``nbytes``; True if memory was handed back now."""
        self.peak_bytes = max(self.peak_bytes, nbytes)
        if nbytes >= self.bound:
            self.pending = True
        if not (self.pending and empty):
            return False
        self.pending = False
        if self._release():
            self.releases += 1
            return True
        if not self._unsupported:
            self._unsupported = True
            log.info("this C library cannot return freed memory (no malloc_trim): a backlog's pages stay resident")
        return False

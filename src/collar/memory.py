"""Handing freed memory back to the operating system between the stages of ``collar run``.

Why: glibc's allocator serves blocks below its mmap threshold (which grows, after the first large
free, up to 32 MB) from heaps it keeps, one per thread that allocated. The fetches, the checks and
the terrain read allocate and free hundreds of such blocks (COPY chunks of 32–56 MB, face chunks of
24 MB, the checks' temporaries), and freed pages inside a heap stay resident: the process's RSS,
which is what ``/usr/bin/time -v`` and an out-of-memory killer see, counts them as if still used.
``malloc_trim(0)`` returns every whole free page of every heap. Elsewhere than glibc it does nothing.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import functools
import logging

log = logging.getLogger(__name__)

__all__ = ["release_freed_memory"]


@functools.lru_cache(maxsize=1)
def _malloc_trim():  # the C function, or None where the C library has none (musl, macOS)
    name = ctypes.util.find_library("c")
    try:
        libc = ctypes.CDLL(name)
        trim = libc.malloc_trim
    except (OSError, AttributeError, TypeError):
        return None
    trim.argtypes, trim.restype = [ctypes.c_size_t], ctypes.c_int
    return trim


def release_freed_memory() -> bool:
    """Return the allocator's free pages to the system (True when it could). Costs a walk of the
    heaps: milliseconds, even after the 1 M-vertex checks."""
    trim = _malloc_trim()
    if trim is None:
        return False
    return bool(trim(0))

"""Freed memory handed back to the system between the stages of ``collar run`` (collar.memory)."""

from __future__ import annotations

import os
import platform

import numpy as np
import pytest

from collar.memory import release_freed_memory


def _rss_kb() -> int:
    with open("/proc/self/statm") as fh:
        return int(fh.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") // 1024


@pytest.mark.skipif(platform.system() != "Linux" or not os.path.exists("/proc/self/statm"),
                    reason="glibc's malloc_trim and /proc are Linux's")
def test_freed_heap_blocks_leave_the_resident_set() -> None:
    """Blocks below the mmap threshold come from the heap and stay resident once freed, until
    trimmed: 160 MB of 64 kB arrays, every other one freed (so the heap cannot shrink from its
    top), must leave the resident set by at least 50 MB."""
    blocks = [np.ones(8192) for _ in range(2500)]  # 8192 float64 = 64 kB each, touched
    keep = blocks[1::2]
    del blocks
    before = _rss_kb()
    assert release_freed_memory() is True
    after = _rss_kb()
    assert before - after >= 50_000, (before, after)
    assert all(float(b[0]) == 1.0 for b in keep)  # what is still used stays usable

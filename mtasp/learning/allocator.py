"""Keep freed memory in the process, so torch's CPU tensors do not page-fault on every call.

glibc's ``malloc`` serves a block of 128 KiB or more with its own ``mmap`` and hands it back
to the kernel on ``free``; smaller blocks come from the heap, whose top is trimmed back to
the kernel past a threshold. Its "dynamic" thresholds grow after the first large free, but
not far enough for an update that allocates and frees dozens of such tensors: torch's CPU
allocator has no cache of its own, so each activation of the next call is fresh memory, and
the kernel faults in and zeroes every page of it on first touch. Measured on a stacked
update of 8 FetchReach teachers (``[8, 256, 64]`` activations, 512 KiB each): 1,400 minor
page faults a call and 18 ms of CPU, against 3 faults and 11 ms with the thresholds below.
A one-by-one update's 64 KiB tensors were below the threshold all along.

Fixed thresholds switch the dynamic ones off: no block is ``mmap``-ed below 32 MiB (glibc's
largest), and the heap is trimmed only past 1 GiB free. The process then keeps its peak
working set, which for these networks is a few tens of MiB beside the replay buffers. The
arithmetic is untouched: every result is bit for bit the same.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import logging

LOG = logging.getLogger(__name__)

_M_TRIM_THRESHOLD = -1  # glibc's malloc.h
_M_MMAP_THRESHOLD = -3
MMAP_THRESHOLD = 32 << 20  # glibc refuses more than HEAP_MAX_SIZE / 2 = 32 MiB on 64-bit
TRIM_THRESHOLD = 1 << 30

_applied: bool | None = None


def keep_freed_memory() -> bool:
    """Set glibc's ``mmap`` and trim thresholds for this process; True where they took.

    Idempotent, and a no-op (False) under another C library, where ``mallopt`` is absent.
    """
    global _applied
    if _applied is None:
        _applied = _set_thresholds()
    return _applied


def keep_defaults() -> None:
    """Leave glibc's thresholds as they are for this process (what ``benchmarks/allocator.py`` and
    its test compare against): a later :func:`keep_freed_memory` then does nothing."""
    global _applied
    _applied = False


def _set_thresholds() -> bool:
    name = ctypes.util.find_library("c")
    try:
        mallopt = ctypes.CDLL(name).mallopt
    except (OSError, AttributeError, TypeError):
        LOG.debug("no mallopt in the C library (%s): allocator thresholds left alone", name)
        return False
    mallopt.argtypes, mallopt.restype = [ctypes.c_int, ctypes.c_int], ctypes.c_int
    took = mallopt(_M_MMAP_THRESHOLD, MMAP_THRESHOLD) == 1 and mallopt(_M_TRIM_THRESHOLD, TRIM_THRESHOLD) == 1
    if not took:
        LOG.debug("mallopt refused the allocator thresholds")
    return took

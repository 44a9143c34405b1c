"""Keep freed camera-size buffers in the process instead of handing them back to the kernel.

Every 1920x1200 frame a process takes or publishes is a few fresh 6.9 MB allocations (the
DDS sample, the serialised message, the Python bytes). glibc serves an allocation above
M_MMAP_THRESHOLD with its own mmap and unmaps it on free, and trims a heap whose free top
exceeds M_TRIM_THRESHOLD, so the next frame's buffers start as untouched pages: a page
fault and a zeroed page per 4 KiB. On a 2-core machine, 1920x1200 rgb8 frames at 10 Hz
over the shared-memory profile cost the process taking them from a raw subscription about
33 ms of CPU per frame and the publisher about 26 ms; with the thresholds below, 11 and
12 ms (bench/bench_image_wire.py). Raising both lets the heap keep and reuse that memory.

The dynamic threshold glibc adjusts by itself stops at 32 MiB and would reach it too, but
only after it has freed such a block and never past a trim; setting them fixes both.
Processes that are not on glibc (musl, macOS) keep their allocator's behaviour.
"""

from __future__ import annotations

import ctypes
import sys

# mallopt parameters from glibc's malloc.h
_M_TRIM_THRESHOLD = -1
_M_MMAP_THRESHOLD = -3

#: Allocations up to this size come from the heap (glibc's largest mmap threshold).
MMAP_THRESHOLD_BYTES = 32 * 1024 * 1024
#: Free memory at the heap's top kept for reuse before glibc trims it.
TRIM_THRESHOLD_BYTES = 256 * 1024 * 1024


def keep_large_buffers() -> bool:
    """Set glibc's mmap and trim thresholds for frame-sized buffers; True when they were
    set, False on another C library or platform (nothing changes then)."""
    if not sys.platform.startswith('linux'):
        return False
    try:
        mallopt = ctypes.CDLL(None).mallopt
    except (OSError, AttributeError):
        return False
    mallopt.argtypes = (ctypes.c_int, ctypes.c_int)
    mallopt.restype = ctypes.c_int
    return bool(mallopt(_M_MMAP_THRESHOLD, MMAP_THRESHOLD_BYTES)) and \
        bool(mallopt(_M_TRIM_THRESHOLD, TRIM_THRESHOLD_BYTES))


__all__ = ['MMAP_THRESHOLD_BYTES', 'TRIM_THRESHOLD_BYTES', 'keep_large_buffers']

"""The process's malloc policy: memory freed in one tick is kept for the next one.

glibc returns the top of its heap to the kernel when more than M_TRIM_THRESHOLD is free there
and serves blocks above M_MMAP_THRESHOLD from mmap (unmapped again on free); both adapt to
the largest block freed so far. A tick at 100k particles allocates and frees megabytes (the
cloud's 2 MB data, rclpy's copy of it into the C message, the serialised buffer, the
fluid's temporaries), and the adaptive thresholds let most of it go back each tick: every
4 KiB page is then a fault on first touch in the next (about 1,900 a cloud at 98k, more
than the cloud's own work on a loaded virtual machine). Fixing the thresholds above a
tick's turnover keeps those pages; the resident size stays at the high-water mark instead
of breathing with each tick.
"""

from __future__ import annotations

import ctypes
import sys

# glibc <malloc.h> mallopt parameters
M_TRIM_THRESHOLD = -1
M_MMAP_THRESHOLD = -3

TRIM_BYTES = 64 << 20  # free space kept at the top of the heap
MMAP_BYTES = 32 << 20  # blocks larger than this still come from (and go back to) mmap


def keep_freed_memory() -> bool:
    """Set the fixed thresholds (glibc; elsewhere nothing happens). True if they were set."""
    if not sys.platform.startswith('linux'):
        return False
    try:
        mallopt = ctypes.CDLL(None).mallopt
    except (OSError, AttributeError):
        return False
    mallopt.argtypes = (ctypes.c_int, ctypes.c_int)
    mallopt.restype = ctypes.c_int
    # M_MMAP_THRESHOLD first: setting either stops the adaptation of both.
    return bool(mallopt(M_MMAP_THRESHOLD, MMAP_BYTES)) and bool(mallopt(M_TRIM_THRESHOLD,
                                                                         TRIM_BYTES))

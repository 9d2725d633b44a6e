"""The C allocator's settings for processes that train: freed memory is kept for reuse.

glibc hands every allocation above its mmap threshold (128 KiB at start, raised as large blocks
are freed) a fresh mapping and gives freed memory at the top of the heap back to the system
beyond its trim threshold. An ensemble update allocates and frees tens of megabytes of
activations and gradients, so each update paged them in again: 4,000 minor page faults per
100-agent 2×64 update, 15,000 at 2×256, measured with ``getrusage``. With blocks up to
``MMAP_THRESHOLD`` taken from the heap and up to ``TRIM_THRESHOLD`` of free heap kept, an update
in the steady state faults no page and the peak resident memory stays the same.
``bench/allocator.py`` times an update with and without these settings.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import logging
import os

log = logging.getLogger("rvsdrl.allocator")
M_TRIM_THRESHOLD, M_MMAP_THRESHOLD = -1, -3  # glibc's <malloc.h>
TRIM_THRESHOLD = 256 << 20
MMAP_THRESHOLD = 32 << 20  # glibc's own ceiling of the dynamic threshold on 64-bit systems
DISABLE_ENV = "RVSDRL_SYSTEM_MALLOC"  # set (to anything) to keep the allocator's own settings


def keep_freed_memory() -> bool:
    """Apply the settings above where the C library is glibc; True if they were applied."""
    if os.environ.get(DISABLE_ENV):
        return False
    name = ctypes.util.find_library("c")
    try:
        libc = ctypes.CDLL(name)
        mallopt = libc.mallopt
    except (OSError, AttributeError, TypeError):  # not glibc (musl, macOS): nothing to set
        return False
    ok = (
        mallopt(M_TRIM_THRESHOLD, TRIM_THRESHOLD) == 1
        and mallopt(M_MMAP_THRESHOLD, MMAP_THRESHOLD) == 1
    )
    if not ok:
        log.debug("mallopt refused the allocator settings")
    return ok

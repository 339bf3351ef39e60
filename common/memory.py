"""The process's C heap: keep freed memory for reuse instead of handing it back to the kernel.

glibc returns the free top of its heap to the kernel once more than ``M_TRIM_THRESHOLD`` bytes
lie there, and serves blocks above ``M_MMAP_THRESHOLD`` with mappings of their own (both
thresholds adapt, up to 32 MB, from the sizes freed). The PPO learner allocates and frees
the same few-megabyte activations hundreds of times a batch (2048 × 400 floats: 3.3 MB each,
several alive at once), so with the defaults each minibatch maps and faults in ~2000 fresh
pages: on AMD EPYC Zen 3, 19.8 µs per sample-epoch against 17.6 µs with the memory kept
(the same arithmetic, so the same bits). The cost: a process holds on to its peak heap.
"""

from __future__ import annotations

import ctypes
import sys

#: mallopt's parameter numbers (glibc's malloc.h).
M_TRIM_THRESHOLD, M_MMAP_THRESHOLD = -1, -3
#: Free memory kept, and the size below which a block comes from the heap: 1 GiB.
KEEP_BYTES = 1 << 30


def _glibc():
    """The process's C library if it is glibc (the one with ``mallopt`` and these parameters), else None."""
    if not sys.platform.startswith("linux"):
        return None
    try:
        libc = ctypes.CDLL(None)
        libc.gnu_get_libc_version  # only glibc has it
    except (OSError, AttributeError):
        return None
    return libc


def keep_freed_memory(limit: int = KEEP_BYTES) -> bool:
    """Set glibc's trim and mmap thresholds to ``limit`` bytes (an int in [0, 2**31 - 1]) for the
    rest of the process. Returns whether both took effect; False, with nothing changed, where the
    C library is not glibc. Training and its benchmarks call it at start (their allocations are
    the same batch after batch); it changes no result, only where memory comes from."""
    if isinstance(limit, bool) or not isinstance(limit, int) or not 0 <= limit <= 2**31 - 1:
        raise ValueError(f"limit must be an int number of bytes in [0, {2**31 - 1}], got {limit!r}")
    libc = _glibc()
    if libc is None:
        return False
    return bool(libc.mallopt(M_MMAP_THRESHOLD, limit)) and bool(libc.mallopt(M_TRIM_THRESHOLD, limit))

"""Keep freed memory in the process heap (glibc), so batches do not page-fault it back in.

A batch allocates and frees hundreds of tensors of a few hundred kilobytes to megabytes. glibc
serves such sizes by mmap (above its threshold) and returns freed heap tops to the kernel, so
the next batch faults the same pages in again: thousands of minor page faults per batch, about a
tenth of a search's time. Raising the mmap and trim thresholds keeps that memory for reuse (the
process keeps its peak heap). Nothing happens where glibc's mallopt is not available."""
from __future__ import annotations

import ctypes
import ctypes.util

M_TRIM_THRESHOLD, M_TOP_PAD, M_MMAP_THRESHOLD = -1, -2, -3
MMAP_THRESHOLD = 32 << 20      # glibc's largest allowed value on 64-bit systems
TRIM_THRESHOLD = 256 << 20
TOP_PAD = 64 << 20

_done = False


def keep_freed_memory() -> bool:
    """Set the thresholds once per process; True if glibc accepted them."""
    global _done
    if _done:
        return True
    _done = True
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError):
        return False
    mallopt.argtypes, mallopt.restype = [ctypes.c_int, ctypes.c_int], ctypes.c_int
    return all(mallopt(k, v) == 1 for k, v in ((M_MMAP_THRESHOLD, MMAP_THRESHOLD),
                                                (M_TRIM_THRESHOLD, TRIM_THRESHOLD), (M_TOP_PAD, TOP_PAD)))

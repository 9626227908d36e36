"""Process settings for fast CPU inference, for the commands that run a network repeatedly.

Eager PyTorch has no caching allocator on CPU: every large intermediate map (an 11-channel
400 x 400 input is 7 MB) goes through glibc's malloc, which hands blocks above its mmap
threshold to fresh ``mmap`` pages and returns them on free, so each forward pass first-touches
(page-faults and zeroes) tens of MB again -- ~6,000 faults and ~1/3 of a small U-Net's time
on this machine. ``keep_freed_memory`` makes malloc keep freed blocks for reuse instead.
onnxruntime allocates from its own arena and needs none of this.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import logging

log = logging.getLogger("riskcvar.deploy")

# mallopt(3) parameters
_M_TRIM_THRESHOLD = -1
_M_MMAP_THRESHOLD = -3
#: glibc's largest mmap threshold (HEAP_MAX / 2 on 64-bit): blocks up to it can come from the
#: heap; a 400 x 400 grid's largest map (18 channels) is 12 MB.
MMAP_THRESHOLD = 32 << 20
#: Freed heap memory up to this much stays with the process instead of going back to the OS.
TRIM_THRESHOLD = 1 << 30


def keep_freed_memory() -> bool:
    """Ask glibc's malloc to serve blocks up to ``MMAP_THRESHOLD`` from its heap and to keep
    up to ``TRIM_THRESHOLD`` of freed memory (``mallopt``; process-wide, affects later
    allocations only). The cost: the process keeps its peak heap. Returns False (changing
    nothing) where the C library has no ``mallopt`` (not glibc)."""
    name = ctypes.util.find_library("c")
    try:
        libc = ctypes.CDLL(name)
        mallopt = libc.mallopt
    except (OSError, AttributeError, TypeError):
        log.debug("no mallopt in %s: allocator settings left as they are", name)
        return False
    mallopt.argtypes, mallopt.restype = [ctypes.c_int, ctypes.c_int], ctypes.c_int
    ok = bool(mallopt(_M_MMAP_THRESHOLD, MMAP_THRESHOLD))
    return bool(mallopt(_M_TRIM_THRESHOLD, TRIM_THRESHOLD)) and ok


def single_threaded_blas() -> bool:
    """Run numpy's BLAS (OpenBLAS) on one thread from now on (``threadpoolctl``; process-wide).
    The mapping's BLAS calls are tall and thin -- a (N, 3) x (3, 3) product moves a scan --
    where a second thread gains nothing, and on a shared machine its busy-waiting threads made
    that product 50x slower (100 ms instead of 2 for a 125k-point KITTI scan). Returns False
    where threadpoolctl finds no BLAS to limit."""
    import numpy  # noqa: F401  # load both BLAS copies (numpy's, scipy's) before limiting them
    import scipy.linalg  # noqa: F401
    from threadpoolctl import threadpool_limits

    return bool(threadpool_limits(1, user_api="blas").get_original_num_threads().get("blas"))

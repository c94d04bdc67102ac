"""Process-wide malloc settings for trainers that send large reward requests at high rates.

A request of 16 raw 84 x 84 frames is ~340 KB. With glibc's adaptive thresholds such buffers
are often fresh memory mappings, and their page faults cost more than the rest of the call:
measured on 2 cores, ``compute_rewards`` of 16 frames went from ~2,700 to ~3,800 frames/s with
this tuning (the reward server and the C++ benchmark client do the same at start-up).
"""

from __future__ import annotations

import ctypes
import ctypes.util

_M_TRIM_THRESHOLD = -1
_M_MMAP_THRESHOLD = -3


def tune_allocator(
    mmap_threshold_bytes: int = 64 << 20, trim_threshold_bytes: int = 256 << 20
) -> bool:
    """Keeps buffers below ``mmap_threshold_bytes`` in the heap and returns freed heap memory
    to the system only beyond ``trim_threshold_bytes``, for the whole process.

    Opt-in (call it once at start-up): it trades up to ``trim_threshold_bytes`` of retained
    memory per malloc arena for fewer page faults, which suits a trainer process but is not
    something a library should decide on import.

    Returns:
        True when applied; False where the C library is not glibc (nothing changed).
    """
    name = ctypes.util.find_library("c") or "libc.so.6"
    try:
        libc = ctypes.CDLL(name)
        mallopt = libc.mallopt
    except (OSError, AttributeError):
        return False
    mallopt.argtypes = [ctypes.c_int, ctypes.c_int]
    mallopt.restype = ctypes.c_int
    return bool(mallopt(_M_MMAP_THRESHOLD, int(mmap_threshold_bytes))) and bool(
        mallopt(_M_TRIM_THRESHOLD, int(trim_threshold_bytes))
    )

"""The C allocator's settings for a training process: freed tensors stay in the heap for the next step.

glibc's ``malloc`` serves blocks above its mmap threshold (128 KiB, raised as blocks are freed, at
most 32 MiB) with fresh ``mmap`` pages and gives them back on ``free``, so every step of a CPU
training loop faults in its activations' pages again; and it trims the heap's top once 128 KiB
are free. Measured on the `cpu` SGRv2 step (one thread, batch 8, 1,024 points): 0.398 -> 0.351 s
in bf16 and 0.669 -> 0.634 s in fp32 with the threshold fixed at 32 MiB and trimming off
(docs/benchmarks.md). Memory freed during a run then stays with the process until it ends.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import sys

M_TRIM_THRESHOLD, M_TOP_PAD, M_MMAP_THRESHOLD = -1, -2, -3
"""``mallopt`` parameters (``malloc.h``)"""
MMAP_THRESHOLD = 32 << 20
"""glibc's largest allowed mmap threshold on 64-bit machines: blocks up to it come from the heap"""
_DONE: list[bool] = []


def keep_freed_memory() -> bool:
    """Set glibc's allocator to reuse freed blocks (fixed 32 MiB mmap threshold, no trimming, a
    256 MiB top pad); once per process. False where the C library is not glibc (nothing changed)."""
    if _DONE:
        return _DONE[0]
    ok = False
    if sys.platform.startswith("linux"):
        try:
            libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
            mallopt = libc.mallopt
            mallopt.argtypes, mallopt.restype = [ctypes.c_int, ctypes.c_int], ctypes.c_int
            ok = bool(mallopt(M_MMAP_THRESHOLD, MMAP_THRESHOLD))
            ok = ok and bool(mallopt(M_TRIM_THRESHOLD, 2**31 - 1)) and bool(mallopt(M_TOP_PAD, 256 << 20))
        except (OSError, AttributeError):  # musl and others have no mallopt
            ok = False
    _DONE.append(ok)
    return ok

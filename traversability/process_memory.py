"""Keep freed memory in the process: glibc's allocator tuned so that large tensors reuse pages.

PyTorch's CPU allocator has no cache: every intermediate tensor is ``malloc``-ed and freed on each
call.  glibc serves blocks above its mmap threshold (128 kB at start, raised dynamically up to
32 MB) with fresh ``mmap`` pages and returns the top of the heap to the OS once more than the trim
threshold lies free there, so a network whose activations are a few MB each (the METAVerse U-Net
on a 128 x 128 canvas: 2 MB a layer) faults its pages in again on every frame.  Fixing both
thresholds high keeps those pages in the process: a frame's inference took 0.72-0.84x the time at an
unchanged peak RSS (docs/PERFORMANCE.md, "Faster planning and map inference on the slower host";
in the env's step, where other work shares the core, 0.93x the step).  This is what the PyTorch CPU tuning guides obtain with the
``MALLOC_MMAP_THRESHOLD_`` / ``MALLOC_TRIM_THRESHOLD_`` environment variables, or with jemalloc
or tcmalloc; it is applied here at run time, as the process builds the map or the planner.

Both thresholds must be set together: fixing the trim threshold alone also fixes the mmap
threshold at its 128 kB start value (glibc stops adjusting it), which makes matters worse.
Process-wide and not undone; a no-op (returning False) where the C library is not glibc.
"""
from __future__ import annotations

import ctypes
import ctypes.util
import sys

M_TRIM_THRESHOLD = -1  # glibc's mallopt parameter numbers (malloc.h)
M_MMAP_THRESHOLD = -3
MMAP_THRESHOLD_BYTES = 256 << 20  # blocks up to 256 MiB come from the heap, not from fresh mmap pages
TRIM_THRESHOLD_BYTES = 1 << 30  # free memory at the heap's top is returned to the OS beyond 1 GiB

_applied = False


def keep_freed_memory() -> bool:
    """Set glibc's mmap and trim thresholds (:data:`MMAP_THRESHOLD_BYTES`,
    :data:`TRIM_THRESHOLD_BYTES`) for this process; idempotent. Returns True where they are set
    (now or by an earlier call), False where the C library is not glibc or refused them."""
    global _applied
    if _applied:
        return True
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        mallopt = libc.mallopt
        libc.gnu_get_libc_version  # glibc only (musl has no such symbol)
    except (OSError, AttributeError):
        return False
    mallopt.argtypes, mallopt.restype = (ctypes.c_int, ctypes.c_int), ctypes.c_int
    # the mmap threshold first: mallopt returns 1 on success
    _applied = bool(mallopt(M_MMAP_THRESHOLD, MMAP_THRESHOLD_BYTES)) and bool(mallopt(M_TRIM_THRESHOLD, TRIM_THRESHOLD_BYTES))
    return _applied

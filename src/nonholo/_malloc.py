"""Keep freed host memory in the process (glibc's malloc), so XLA's CPU buffers are reused.

XLA's CPU runtime allocates each program's temporaries with ``malloc`` and frees them when
the call returns. With glibc's defaults a large block is mapped on allocation and unmapped
on free (or trimmed off the top of the heap), so every call of a compiled sweep chunk pays
the kernel to map and zero its working set again: measured on a 2-core VM, a third to a half
of a sweep's compute time went to page faults (system time 0.3 s of 0.6 s for the shipped
``radius_speed_friction`` sweep, 0.005 s with the settings below).

`keep_freed_memory` sets, through ``mallopt(3)``: no trimming of a heap's top, no block
mapped on its own however large, and 256 MiB of padding on each growth of the main heap. The
process's resident size then stays near its peak instead of falling between calls (in the
sweeps measured, the peak itself did not grow). The ``nonholo`` command and its dask workers
call it; importing nonholo does not (a Python user calls ``nonholo.keep_freed_memory()``).

What it cannot do: a thread's own arena (glibc gives threads arenas of their own) grows in
heaps of at most 64 MiB, so a block larger than that, there, is still mapped and unmapped on
every call. XLA packs a call's temporaries into one such block: a chunk whose temporaries
stay under 64 MiB (``radius_speed_friction``'s 54 MiB) gains, a larger one does not
(``two_wheel_design`` evaluated 100 geometries at a time: 5.6 MiB per geometry as measured
with 10 and 16 per chunk). On a CPU, sweeps size their chunks to stay under that heap by
their estimate (`compute.ARENA_HEAP_MAX`, `compute.layout`). One arena
for all threads (``M_ARENA_MAX = 1``) would cover those too, but was measured to slow
XLA's compile by ~20%, which outweighs it for most sweeps. It is a no-op where the C
library is not glibc, and the environment variable ``NONHOLO_MALLOC=default`` turns it off.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os
import sys

# mallopt(3) parameter numbers (glibc's malloc.h).
_M_TRIM_THRESHOLD, _M_TOP_PAD, _M_MMAP_MAX = -1, -2, -4
_SETTINGS = (
    (_M_TRIM_THRESHOLD, -1),  # -1: never trim (mallopt(3))
    (_M_MMAP_MAX, 0),  # no block mapped on its own, however large
    (_M_TOP_PAD, 2**28),
)
_applied: bool | None = None


def keep_freed_memory() -> bool:
    """Apply the settings above once per process; True where glibc accepted all of them."""
    global _applied
    if _applied is not None:
        return _applied
    _applied = False
    if not sys.platform.startswith("linux") or os.environ.get("NONHOLO_MALLOC") == "default":
        return False
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError):  # not glibc (e.g. musl has no mallopt)
        return False
    mallopt.argtypes, mallopt.restype = (ctypes.c_int, ctypes.c_int), ctypes.c_int
    _applied = all(mallopt(param, value) == 1 for param, value in _SETTINGS)
    return _applied

"""`nonholo.keep_freed_memory`: glibc keeps freed memory for XLA's next call, when asked (the
`nonholo` command asks); importing nonholo leaves the allocator alone (no JAX computation)."""

import os
import platform
import subprocess
import sys

import pytest

glibc = pytest.mark.skipif(
    not sys.platform.startswith("linux") or platform.libc_ver()[0] != "glibc",
    reason="mallopt settings are glibc's",
)

PROBE = (
    "from nonholo._malloc import keep_freed_memory as k; "
    "print(k(), k())"  # the second call answers from the first
)


def _probe(**env) -> str:
    proc = subprocess.run([sys.executable, "-c", PROBE], env={**os.environ, **env},
                          capture_output=True, text=True, timeout=120)  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    return proc.stdout.split()


@glibc
def test_glibc_accepts_every_setting_once_per_process():
    assert _probe() == ["True", "True"]


def test_the_environment_turns_it_off():
    assert _probe(NONHOLO_MALLOC="default") == ["False", "False"]


HEAP = """
import ctypes, os
import nonholo
import numpy as np
if os.environ.get("KEEP") == "1":
    nonholo.keep_freed_memory()  # as the `nonholo` command does

class Info(ctypes.Structure):  # glibc's struct mallinfo2 (size_t fields)
    _fields_ = [(name, ctypes.c_size_t) for name in (
        "arena", "ordblks", "smblks", "hblks", "hblkhd", "usmblks", "fsmblks", "uordblks",
        "fordblks", "keepcost")]

info = ctypes.CDLL("libc.so.6").mallinfo2
info.restype = Info
block = np.ones(2**23)  # 64 MiB
mapped = info().hblkhd  # bytes in blocks mapped on their own
del block
print(mapped, info().fordblks)  # and the free bytes the heap keeps
"""


def _heap(**env) -> tuple[int, int]:
    proc = subprocess.run([sys.executable, "-c", HEAP], env={**os.environ, **env},
                          capture_output=True, text=True, timeout=120)  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    mapped, free = proc.stdout.split()
    return int(mapped), int(free)


@glibc
def test_a_large_block_comes_from_the_heap_and_stays_there_when_freed():
    """glibc's defaults map a 64 MiB block on its own and unmap it on free (the next one is
    mapped and zeroed again, page by page); kept, it comes from the heap, and the heap keeps
    it when freed, for the next call's temporaries."""
    mib = 2**20
    mapped, free = _heap(KEEP="1", NONHOLO_MALLOC="default")
    assert mapped >= 64 * mib and free < 64 * mib, (mapped, free)
    mapped, free = _heap(KEEP="1")
    assert mapped < 64 * mib and free >= 64 * mib, (mapped, free)


@glibc
def test_importing_nonholo_leaves_the_allocator_alone():
    """No side effect on import: after ``import nonholo`` (and its use), glibc's defaults
    still hold, exactly as in a process that never asked."""
    mib = 2**20
    mapped, free = _heap(KEEP="0")
    assert mapped >= 64 * mib and free < 64 * mib, (mapped, free)

"""`nonholo._malloc`: glibc keeps freed memory for XLA's next call (no JAX computation)."""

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

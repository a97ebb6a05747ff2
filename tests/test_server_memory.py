"""server/memory.py: the malloc arena limit and the heap trim reach glibc (this machine's C library)."""

import platform
import subprocess
import sys

import pytest

from server.memory import limit_arenas, trim_heap

glibc = pytest.mark.skipif(platform.libc_ver()[0] != "glibc", reason="glibc only")


@glibc
def test_arena_limit_is_accepted_by_glibc():
    # mallopt answers 0 to a parameter it does not know: a wrong M_ARENA_MAX would fail here
    code = "from server.memory import limit_arenas; import sys; sys.exit(0 if limit_arenas(2) else 1)"
    assert subprocess.run([sys.executable, "-c", code], check=False).returncode == 0


def test_zero_leaves_the_default():
    assert limit_arenas(0) is False


def test_trim_heap_runs():
    trim_heap()  # no error, with or without glibc

"""The server process's heap: how many malloc arenas glibc may make, and handing freed memory back.

glibc gives each thread that allocates while another holds the main arena an arena of its
own, up to 8 per core. The server's threads (the event loop, the thread pool of sync routes,
the job workers and their encoder threads, the predict batcher, the 3D view's) each free large
arrays of their own, and every arena keeps its freed memory and fragments on its own: resident
memory then steps up as new threads first take part, and creeps. Two arenas (as many
long-running Python services set with ``MALLOC_ARENA_MAX=2``) keep it in fewer, reused pools;
``malloc_trim`` after a job returns what the job freed. Both are no-ops where the C library is
not glibc.
"""

from __future__ import annotations

import ctypes

M_ARENA_MAX = -8  # glibc's mallopt parameter number (malloc.h)

_libc = None


def _glibc():
    global _libc
    if _libc is None:
        try:
            lib = ctypes.CDLL("libc.so.6")
            _libc = lib if hasattr(lib, "mallopt") and hasattr(lib, "malloc_trim") else False
        except OSError:
            _libc = False
    return _libc


def limit_arenas(n: int) -> bool:
    """At most ``n`` malloc arenas from now on (0: leave glibc's default). Call it before the
    server starts its threads: arenas already made stay. True when it took effect."""
    lib = _glibc()
    if not n or not lib:
        return False
    return bool(lib.mallopt(M_ARENA_MAX, int(n)))


def trim_heap() -> None:
    """Hand the memory a job freed back to the OS. glibc keeps freed heap memory in the arena of
    the thread that freed it, and a job frees large arrays from several threads: without this
    the server's resident memory stepped up with jobs that overlapped other requests (the
    memory soak in benchmarks/bench_server.py)."""
    lib = _glibc()
    if lib:
        lib.malloc_trim(0)

"""Keep the memory a compiled program frees for its next call (glibc's malloc on Linux).

XLA's CPU runtime allocates one buffer for all of a program's temporaries on every call (about 3.9 GB for
NoMaD's train step at batch 32) and frees it at the end. glibc serves a request that large with a fresh `mmap`
and returns it with `munmap`, so every call faults about a million new pages in: a third of the train step's
CPU time was the kernel's (BENCHMARKS.md, "Host memory"). `reuse_freed_memory()` tells glibc to serve every
thread from one heap that is never given back (`mallopt`: one arena, no mmap, no trimming), so from the second
call on a program mostly reuses the pages of the first (now and then, in a process's first calls, a small
allocation splits a freed temporary and the heap grows by one more). The peak resident size stays about the same
(6.65 GiB against 6.72 GiB for that train step): the largest call's, which a training process holds anyway.

It is process-wide and must run before JAX starts its threads (before the first computation); the `dcling`
command and the experiments' scripts call it first. `DCLING_REUSE_MEMORY=off` keeps glibc's defaults. Elsewhere
than glibc (macOS, musl) it does nothing.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os
import sys

ENV_VAR = "DCLING_REUSE_MEMORY"
# mallopt parameters, from glibc's malloc.h
M_TRIM_THRESHOLD = -1
M_MMAP_MAX = -4
M_ARENA_MAX = -8
_SETTINGS = ((M_ARENA_MAX, 1), (M_MMAP_MAX, 0), (M_TRIM_THRESHOLD, -1))  # -1: never trim


def reuse_freed_memory() -> bool:
    """Apply the settings above -> whether they are in force (False off glibc or with DCLING_REUSE_MEMORY=off)."""
    if os.environ.get(ENV_VAR, "").strip().lower() == "off" or not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError):  # not glibc
        return False
    mallopt.argtypes, mallopt.restype = (ctypes.c_int, ctypes.c_int), ctypes.c_int
    return all(mallopt(param, value) == 1 for param, value in _SETTINGS)

"""Keep the memory a compiled program frees for its next call (glibc's malloc on Linux).

XLA's CPU runtime allocates one buffer for all of a program's temporaries on every call (about 3.9 GB for
NoMaD's train step at batch 32) and frees it at the end. glibc serves a request that large with a fresh `mmap`
and returns it with `munmap`, so every call faults about a million new pages in: a third of the train step's
CPU time was the kernel's (BENCHMARKS.md, "Host memory"). `reuse_freed_memory()` tells glibc to serve every
thread from one heap that is never given back (`mallopt`: one arena, no mmap, no trimming), so from the second
call on a program mostly reuses the pages of the first: that train step takes 2.37 s instead of 3.10 s.

The price is memory. A freed buffer stays with the process, and a smaller program that runs in between (the
validation step) takes part of the train step's freed buffer, so the heap grows by one more train-step buffer
before it settles: the resident size is about the sum of the temporaries of the programs that alternate, not the
largest one (10.2 GiB against 6.7 GiB for a full-size fit loop with validation). Hence it is opt in:
`DCLING_REUSE_MEMORY=on`, read by the `dcling` command and the experiments' scripts, which call this first.

It is process-wide and must run before JAX starts its threads (before the first computation). Elsewhere than
glibc (macOS, musl) it does nothing.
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
    """Apply the settings above when DCLING_REUSE_MEMORY=on -> whether they are in force (never off glibc)."""
    if os.environ.get(ENV_VAR, "").strip().lower() != "on" or not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError):  # not glibc
        return False
    mallopt.argtypes, mallopt.restype = (ctypes.c_int, ctypes.c_int), ctypes.c_int
    return all(mallopt(param, value) == 1 for param, value in _SETTINGS)

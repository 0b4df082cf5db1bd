"""Host memory for XLA's CPU runtime (glibc's malloc on Linux): huge pages by default, freed memory kept on request.

XLA's CPU runtime allocates one buffer for all of a program's temporaries on every call (about 3.9 GB for
NoMaD's train step at batch 32) and frees it at the end. glibc serves a request that large with a fresh `mmap`
and returns it with `munmap`, so every call faults about a million new 4 KiB pages in: a third of the train
step's CPU time was the kernel's (BENCHMARKS.md, "Host memory"). Two remedies, both process-wide:

- `use_huge_pages()`, the default: glibc asks for transparent huge pages for the memory it maps
  (`GLIBC_TUNABLES=glibc.malloc.hugetlb=1`), so the same buffer takes 512 times fewer faults: that train step
  2.48 s instead of 3.39 s, the same peak memory. glibc reads the setting only when a process starts, so the
  function starts the process again with it (`os.execve` of the same command line, same pid) when it is not set
  yet; `DCLING_HUGE_PAGES=off` keeps the process as it is. Where the kernel offers no huge pages it changes nothing.
- `reuse_freed_memory()`, opt in with `DCLING_REUSE_MEMORY=on`: one arena, no mmap, no trimming (`mallopt`), so a
  program reuses the pages of its first call: 2.37 s instead of 3.10 s. The price is memory: a smaller program
  that runs in between (the validation step) takes part of the train step's freed buffer and the heap grows by one
  more, so the process holds about the sum of the temporaries of the programs that alternate, not the largest
  (10.2 GiB against 6.9 GiB for a full-size fit loop with validation). It must run before JAX starts its threads.

Compiling a large program leaves the compiler's freed memory in glibc's heap, scattered below live blocks where
glibc does not give it back by itself: about 2 GiB after compiling NoMaD's train step, still resident when the
program first runs and its 3.7 GiB of temporaries come on top. `trim_after_compiles()` (the default, not with the
reuse above) hands the free pages back (`malloc_trim`) after every compilation of at least `TRIM_AFTER_COMPILE_S`,
before the program runs: 1.4 GiB of them for that train step, whose peak resident memory is 5.45 GiB instead of
6.86 GiB (BENCHMARKS.md).

`configure_process()` does all three, first thing in the `dcling` command and the experiments' scripts. Off glibc
(macOS, musl) nothing changes.
"""

from __future__ import annotations

import ctypes
import functools
import os
import platform
import sys

REUSE_ENV_VAR = "DCLING_REUSE_MEMORY"
HUGE_PAGES_ENV_VAR = "DCLING_HUGE_PAGES"
HUGE_PAGES_TUNABLE = "glibc.malloc.hugetlb=1"
# mallopt parameters, from glibc's malloc.h
M_TRIM_THRESHOLD = -1
M_MMAP_MAX = -4
M_ARENA_MAX = -8
_SETTINGS = ((M_ARENA_MAX, 1), (M_MMAP_MAX, 0), (M_TRIM_THRESHOLD, -1))  # -1: never trim
COMPILE_EVENT = "/jax/core/compile/backend_compile_duration"  # JAX's monitoring event after each XLA compilation
TRIM_AFTER_COMPILE_S = 1.0  # shorter compilations leave too little behind to be worth a trim


def on_glibc() -> bool:
    return sys.platform.startswith("linux") and platform.libc_ver()[0] == "glibc"


def reuse_freed_memory() -> bool:
    """Apply the settings above when DCLING_REUSE_MEMORY=on -> whether they are in force (never off glibc)."""
    if os.environ.get(REUSE_ENV_VAR, "").strip().lower() != "on" or not on_glibc():
        return False
    mallopt = ctypes.CDLL(None).mallopt  # this process's own C library
    mallopt.argtypes, mallopt.restype = (ctypes.c_int, ctypes.c_int), ctypes.c_int
    return all(mallopt(param, value) == 1 for param, value in _SETTINGS)


def huge_pages_environment(environ) -> dict | None:
    """The environment to start this process again in for huge pages, or None where it needs no restart (already
    set, DCLING_HUGE_PAGES=off, not glibc, or no command line to restart)."""
    tunables = environ.get("GLIBC_TUNABLES", "")
    if (
        environ.get(HUGE_PAGES_ENV_VAR, "").strip().lower() == "off"
        or "glibc.malloc.hugetlb" in tunables
        or not on_glibc()
        or not getattr(sys, "orig_argv", None)
    ):
        return None
    return {**environ, "GLIBC_TUNABLES": ":".join(filter(None, (tunables, HUGE_PAGES_TUNABLE)))}


def use_huge_pages() -> None:
    """Start this process again with glibc's huge pages for mapped memory, unless `huge_pages_environment` says no.
    Call it first thing in a program's entry point (nothing is lost: nothing has run yet)."""
    environ = huge_pages_environment(os.environ)
    if environ is not None:
        sys.stdout.flush()
        sys.stderr.flush()
        os.execve(sys.executable, [sys.executable, *sys.orig_argv[1:]], environ)


@functools.cache  # one listener per process, however often it is asked for
def trim_after_compiles() -> bool:
    """After each XLA compilation of at least TRIM_AFTER_COMPILE_S seconds, give glibc's free heap pages back to the
    system (`malloc_trim(0)`), before the compiled program first runs -> whether installed (glibc only)."""
    if not on_glibc():
        return False
    import jax

    trim = ctypes.CDLL(None).malloc_trim
    trim.argtypes, trim.restype = (ctypes.c_size_t,), ctypes.c_int

    def after_compile(event: str, duration_s: float, **_) -> None:
        if event == COMPILE_EVENT and duration_s >= TRIM_AFTER_COMPILE_S:
            trim(0)

    jax.monitoring.register_event_duration_secs_listener(after_compile)
    return True


def configure_process() -> None:
    """What the `dcling` command and the experiments' scripts do first: huge pages (restarting the process if
    needed), then the opt-in reuse of freed memory or, without it, trimming after compilations."""
    use_huge_pages()
    if not reuse_freed_memory():
        trim_after_compiles()

"""`host_memory`: the `dcling` process restarts itself once with glibc's huge pages (same pid, one command run);
with `DCLING_REUSE_MEMORY=on` a compiled program's temporaries mostly reuse pages after its first call instead of
faulting in fresh ones, and glibc's defaults stay without it; after a long compilation the freed heap goes back to
the system. Each case is its own process (the settings are
process-wide); page faults are the kernel's count (`ru_minflt`)."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from dcling_jax.host_memory import (
    HUGE_PAGES_ENV_VAR,
    HUGE_PAGES_TUNABLE,
    REUSE_ENV_VAR,
    huge_pages_environment,
    on_glibc,
)

# A program with 128 MiB of temporaries, a 64 MiB matrix product and its rows reversed (glibc mmaps anything above
# 32 MiB by default); about 0.15 s a call on 2 cores.
CHILD = """
import ctypes, json, resource
ctypes.CDLL(None).prctl(41, 1, 0, 0, 0)  # PR_SET_THP_DISABLE: 4 KiB pages, whatever this kernel's THP mode
from dcling_jax.host_memory import reuse_freed_memory
applied = reuse_freed_memory()
import jax, jax.numpy as jnp
x, w = jnp.ones((65536, 256)), jnp.full((256, 256), 1e-3)
f = jax.jit(lambda x, w: (jnp.flip(x @ w, 0) * jnp.arange(65536.0)[:, None]).sum(0) @ w)
faults = []
for _ in range(24):
    before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    f(x, w).block_until_ready()
    faults.append(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)
print(json.dumps({"applied": applied, "faults": faults}))
"""
TEMP_PAGES = 2 * 64 * 2**20 // os.sysconf("SC_PAGE_SIZE")

glibc_only = pytest.mark.skipif(not on_glibc(), reason="glibc's malloc only")


def without_tunables() -> dict:
    return {k: v for k, v in os.environ.items() if k not in ("GLIBC_TUNABLES", HUGE_PAGES_ENV_VAR)}


def run_child(**env) -> dict:
    done = subprocess.run(
        [sys.executable, "-c", CHILD], env={**without_tunables(), **env}, capture_output=True, text=True, timeout=300
    )
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout.strip().splitlines()[-1])


@glibc_only
def test_a_programs_temporaries_reuse_the_pages_of_its_first_call():
    default = run_child(**{REUSE_ENV_VAR: ""})
    assert not default["applied"]
    assert min(default["faults"][1:]) > TEMP_PAGES / 2, default  # fresh pages for every call

    kept = run_child(**{REUSE_ENV_VAR: "on"})
    assert kept["applied"]
    # Most calls touch no new page; now and then a small allocation splits a freed temporary and the heap grows
    # by one more (measured: 1 to 9 of 29 calls, most of them among the first 10).
    assert sum(kept["faults"][1:]) < sum(default["faults"][1:]) / 3, (kept, default)


@glibc_only
def test_huge_pages_join_the_users_tunables_and_are_asked_for_once():
    assert huge_pages_environment({})["GLIBC_TUNABLES"] == HUGE_PAGES_TUNABLE
    mine = {"GLIBC_TUNABLES": "glibc.malloc.arena_max=2", "HOME": "/h"}
    joined = {"GLIBC_TUNABLES": f"glibc.malloc.arena_max=2:{HUGE_PAGES_TUNABLE}", "HOME": "/h"}
    assert huge_pages_environment(mine) == joined
    assert huge_pages_environment({"GLIBC_TUNABLES": "glibc.malloc.hugetlb=0"}) is None  # the user's choice stands
    assert huge_pages_environment({HUGE_PAGES_ENV_VAR: "off"}) is None


# The `dcling` entry point with its command replaced by one that reports the process's tunables and pid.
ENTRY = """
import os, sys
import dcling_jax.cli as cli
cli.main = lambda: print(os.getpid(), os.environ.get("GLIBC_TUNABLES"), flush=True) or 0
cli.run()
"""


@glibc_only
def test_the_dcling_process_restarts_once_with_huge_pages_and_keeps_its_pid():
    env = without_tunables()
    child = subprocess.Popen([sys.executable, "-c", ENTRY], env=env, stdout=subprocess.PIPE, text=True)
    lines = child.communicate(timeout=120)[0].splitlines()
    assert child.returncode == 0
    assert lines == [f"{child.pid} {HUGE_PAGES_TUNABLE}"]  # one command run, in the same process

    off = subprocess.run([sys.executable, "-c", ENTRY], env={**env, HUGE_PAGES_ENV_VAR: "off"}, capture_output=True,
                         text=True, timeout=120)
    assert off.stdout.split()[1:] == ["None"]


# 300 MiB of freed heap below a live block (glibc cannot give it back by itself), then JAX's compile event with
# durations below and at the threshold; resident memory (VmRSS, MiB) after each.
TRIM_CHILD = """
import ctypes, json
libc = ctypes.CDLL(None)
libc.prctl(41, 1, 0, 0, 0)  # PR_SET_THP_DISABLE
from dcling_jax.host_memory import COMPILE_EVENT, TRIM_AFTER_COMPILE_S, trim_after_compiles
import jax

def rss_mib():
    return next(int(line.split()[1]) for line in open("/proc/self/status") if line.startswith("VmRSS")) / 1024

installed = trim_after_compiles()
libc.malloc.restype, libc.free.argtypes = ctypes.c_void_p, (ctypes.c_void_p,)
blocks = [libc.malloc(8192) for _ in range(38400)]
for block in blocks:
    ctypes.memset(block, 1, 8192)
for block in blocks[:-1]:
    libc.free(block)
rss = {"freed": rss_mib()}
jax.monitoring.record_event_duration_secs(COMPILE_EVENT, TRIM_AFTER_COMPILE_S / 2)
rss["short compile"] = rss_mib()
jax.monitoring.record_event_duration_secs(COMPILE_EVENT, TRIM_AFTER_COMPILE_S)
rss["long compile"] = rss_mib()
seen = []
jax.monitoring.register_event_duration_secs_listener(lambda event, duration, **_: seen.append(event))
jax.jit(lambda x: x * 2)(1.0).block_until_ready()
print(json.dumps({"installed": installed, "rss": rss, "compile_event_fired": COMPILE_EVENT in seen}))
"""


@glibc_only
def test_the_compilers_freed_heap_goes_back_to_the_system_after_a_long_compilation():
    done = subprocess.run([sys.executable, "-c", TRIM_CHILD], env=without_tunables(), capture_output=True, text=True,
                          timeout=120)
    assert done.returncode == 0, done.stderr
    out = json.loads(done.stdout.strip().splitlines()[-1])
    rss = out["rss"]
    assert out["installed"] and out["compile_event_fired"], out  # JAX still names its event so
    assert abs(rss["short compile"] - rss["freed"]) < 30, rss  # a short compilation is not worth a trim
    assert rss["short compile"] - rss["long compile"] > 250, rss  # the 300 MiB freed below the live block

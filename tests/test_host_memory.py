"""`host_memory.reuse_freed_memory`: after its first call a compiled program's temporaries mostly reuse pages
instead of faulting in fresh ones with `DCLING_REUSE_MEMORY=on`, and glibc's defaults stay without it. Each case is its own
process (the setting is process-wide); page faults are the kernel's count (`ru_minflt`)."""

from __future__ import annotations

import json
import os
import platform
import subprocess
import sys

import pytest

from dcling_jax.host_memory import ENV_VAR

# A program with 132 MiB of temporaries, two 64 MiB running sums (glibc mmaps anything above 32 MiB by default).
CHILD = """
import json, resource
from dcling_jax.host_memory import reuse_freed_memory
applied = reuse_freed_memory()
import jax, jax.numpy as jnp
x, w = jnp.ones((65536, 256)), jnp.full((256, 256), 1e-3)
f = jax.jit(lambda x, w: jnp.cumsum(jnp.cumsum(x @ w, axis=0)[::-1], axis=0).sum())
faults = []
for _ in range(24):
    before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    f(x, w).block_until_ready()
    faults.append(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)
print(json.dumps({"applied": applied, "faults": faults}))
"""
TEMP_PAGES = 2 * 64 * 2**20 // os.sysconf("SC_PAGE_SIZE")

glibc_only = pytest.mark.skipif(
    not (sys.platform.startswith("linux") and platform.libc_ver()[0] == "glibc"), reason="glibc's malloc only"
)


def run_child(**env) -> dict:
    done = subprocess.run(
        [sys.executable, "-c", CHILD], env={**os.environ, **env}, capture_output=True, text=True, timeout=300
    )
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout.strip().splitlines()[-1])


@glibc_only
def test_a_programs_temporaries_reuse_the_pages_of_its_first_call():
    default = run_child(**{ENV_VAR: ""})
    assert not default["applied"]
    assert min(default["faults"][1:]) > TEMP_PAGES / 2, default  # fresh pages for every call

    kept = run_child(**{ENV_VAR: "on"})
    assert kept["applied"]
    # Most calls touch no new page; now and then a small allocation splits a freed temporary and the heap grows
    # by one more (measured: 1 to 9 of 29 calls, most of them among the first 10).
    assert sum(kept["faults"][1:]) < sum(default["faults"][1:]) / 3, (kept, default)

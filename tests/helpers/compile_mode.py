"""How the tests compile: with full XLA optimisation, or with most optimisation passes off (`fast_compile`).

Tests that check plumbing, not numerics (training runs, the CLI, resume, checkpoints, export, simulator runs) carry
the `fast_compile` marker; tests/conftest.py switches before each test with `set_fast_compile`. Optimisation off
compiles the tests' tiny nomad_ft train step in 25 s instead of 44 s on 2 cores (35 instead of 57 CPU-seconds) and
changes no result these tests check. Parity and kernel tests keep full optimisation: their tolerances were set
with it.

The setting reaches this process through `jax_disable_most_optimizations` and child processes through
JAX_DISABLE_MOST_OPTIMIZATIONS. It is part of XLA's compile options, so the persistent compilation cache keeps the
two kinds of program apart; jax's in-memory caches do not, so they are emptied when the setting goes back to
optimised, and no program compiled without optimisation serves an optimised test.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator

import jax

FLAG = "jax_disable_most_optimizations"
ENV_VAR = FLAG.upper()

_fast = False


def is_fast_compile() -> bool:
    return _fast


def set_fast_compile(fast: bool) -> None:
    """Optimisation off (`fast`) or on for what compiles from now on, here and in child processes."""
    global _fast
    if _fast and not fast:
        jax.clear_caches()
    jax.config.update(FLAG, fast)
    os.environ[ENV_VAR] = "1" if fast else "0"
    _fast = fast


@contextlib.contextmanager
def fast_compile() -> Iterator[None]:
    """Optimisation off inside the block: for a program whose exact values no assertion depends on, compiled inside
    an optimised test (a model's `init`, the same program a plumbing test compiles)."""
    previous = _fast
    set_fast_compile(True)
    try:
        yield
    finally:
        set_fast_compile(previous)

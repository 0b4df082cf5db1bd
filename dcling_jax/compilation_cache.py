"""XLA's persistent compilation cache for the `dcling` commands and the experiments.

`enable()` points JAX at a user cache folder, so that a rerun, a resumed run or the next run of the same model
loads its compiled train, eval and sampling steps instead of compiling them again (minutes on a CPU):

- `DCLING_COMPILATION_CACHE`: a folder to use, or `off` for no cache;
- otherwise `$XDG_CACHE_HOME/dcling-jax/xla`, or `~/.cache/dcling-jax/xla` without XDG_CACHE_HOME.

A cache the user chose for JAX itself (`JAX_COMPILATION_CACHE_DIR`, or `jax_compilation_cache_dir` already set in
this process) is left as it is. Programs that compile in under `MIN_COMPILE_TIME_S` are not stored. Call it
before the first compilation.
"""

from __future__ import annotations

import os
from pathlib import Path

ENV_VAR = "DCLING_COMPILATION_CACHE"
MIN_COMPILE_TIME_S = 1.0


def cache_dir() -> Path | None:
    """The folder `enable` uses, or None when `DCLING_COMPILATION_CACHE=off`."""
    chosen = os.environ.get(ENV_VAR, "").strip()
    if chosen.lower() == "off":
        return None
    if chosen:
        return Path(chosen).expanduser()
    base = os.environ.get("XDG_CACHE_HOME", "").strip()
    return (Path(base).expanduser() if base else Path.home() / ".cache") / "dcling-jax" / "xla"


def enable() -> Path | None:
    """Turn the persistent compilation cache on (see the module docstring) -> the folder in use, or None when
    it is off or JAX's own setting is kept."""
    import jax

    if os.environ.get("JAX_COMPILATION_CACHE_DIR") or jax.config.jax_compilation_cache_dir:
        return None
    folder = cache_dir()
    if folder is None:
        return None
    jax.config.update("jax_compilation_cache_dir", str(folder))
    if "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS" not in os.environ:
        jax.config.update("jax_persistent_cache_min_compile_time_secs", MIN_COMPILE_TIME_S)
    return folder

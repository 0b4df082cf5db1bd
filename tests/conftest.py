"""Shared fixtures: the reference vectors and a real torch file of the seed-0 reference weights.

Every compiled XLA program is kept in a persistent compilation cache (pytest's cache folder,
`.pytest_cache/d/jax_compilation_cache`, also handed to child processes through JAX_* variables): the same
program compiled again in another test or process (tiny train steps, the full-size encoder) loads instead.

Tests marked `fast_compile` check plumbing, not numerics: they, and their child processes, compile with XLA's
optimisation passes off (tests/helpers/compile_mode.py); every other test, and a `full_optimisation` test in a
`fast_compile` module, compiles with full optimisation.

The seed-0 weights follow the public rule (tests/reference/README in spirit: `default_rng([seed, index])`
per state_dict entry, scaled by role) and are written with `torch.save`, then converted through the same
code path as `dcling convert`.
"""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path

import jax
import numpy as np
import pytest

from tests.helpers import compile_mode

REFERENCE = Path(__file__).parent / "reference"

CACHE_SETTINGS = {
    "jax_compilation_cache_dir": None,
    "jax_persistent_cache_min_compile_time_secs": 0.0,
    "jax_persistent_cache_min_entry_size_bytes": -1,
}


def pytest_configure(config):
    folder = _compilation_cache_folder(config)
    for name, value in {**CACHE_SETTINGS, "jax_compilation_cache_dir": str(folder)}.items():
        jax.config.update(name, value)
        os.environ[name.upper()] = str(value)
    compile_mode.set_fast_compile(False)


def _compilation_cache_folder(config) -> Path:
    """pytest's cache folder; without it (-p no:cacheprovider) a new temporary folder, one per run (the workers
    of a pytest-xdist run share it)."""
    cache = getattr(config, "cache", None)
    if cache is not None:
        return cache.mkdir("jax_compilation_cache")
    run = os.environ.get("PYTEST_XDIST_TESTRUNUID")
    if run is None:
        return Path(tempfile.mkdtemp(prefix="jax_cache_"))
    folder = Path(tempfile.gettempdir()) / f"jax_cache_{run}"
    folder.mkdir(exist_ok=True)
    return folder


@pytest.hookimpl(tryfirst=True)
def pytest_runtest_setup(item):
    """Optimisation off for a `fast_compile` test, before its fixtures are set up (they may compile)."""
    fast = item.get_closest_marker("fast_compile") is not None and item.get_closest_marker("full_optimisation") is None
    if fast != compile_mode.is_fast_compile():
        compile_mode.set_fast_compile(fast)


def reference_state_dict(seed: int = 0, model: str = "nomad", bnstats: bool = False) -> dict[str, np.ndarray]:
    """The synthetic reference weights of `model` (nomad, gnm), entry by entry in manifest order (the rule of the
    reference READMEs). Buffers: NoMaD's pos_enc as the reference computed it; BatchNorm running statistics as
    constructed (mean 0, var 1, 0 batches), or with `bnstats` the READMEs' variant (mean 0.1 z, var exp(0.2 z))."""
    manifest = json.loads((REFERENCE / f"{model}_manifest.json").read_text())["entries"]
    vectors = np.load(REFERENCE / f"{model}_vectors_seed0.npz")
    state = {}
    for e in manifest:
        shape = tuple(e["shape"])
        z = np.random.default_rng([seed, e["index"]]).standard_normal(shape)
        if e["role"] == "buffer":
            init = e.get("buffer_init")
            if init is None:  # NoMaD's pos_enc
                state[e["key"]] = vectors["dbg_pos_enc"].reshape(shape)
            elif init == "zero_int64":
                state[e["key"]] = np.zeros(shape, np.int64)
            elif bnstats:
                state[e["key"]] = (0.1 * z if init == "zeros" else np.exp(0.2 * z)).astype(np.float32)
            else:
                state[e["key"]] = np.full(shape, 0.0 if init == "zeros" else 1.0, np.float32)
            continue
        scale = {
            "weight": lambda z: z / np.sqrt(int(np.prod(shape[1:]))),
            "bias": lambda z: 0.1 * z,
            "norm_weight": lambda z: 1.0 + 0.1 * z,
            "norm_bias": lambda z: 0.1 * z,
        }[e["role"]]
        state[e["key"]] = scale(z).astype(np.float32)
    return state


@pytest.fixture(scope="session")
def ref():
    """The reference vectors (nomad_vectors_seed0.npz)."""
    return np.load(REFERENCE / "nomad_vectors_seed0.npz")


@pytest.fixture(scope="session")
def manifest():
    return json.loads((REFERENCE / "nomad_manifest.json").read_text())["entries"]


@pytest.fixture(scope="session")
def seed0_pth(tmp_path_factory) -> Path:
    """A real torch file (`torch.save` of an OrderedDict of tensors) holding the seed-0 reference weights."""
    import collections

    import torch

    path = tmp_path_factory.mktemp("pth") / "nomad_seed0.pth"
    state = collections.OrderedDict((k, torch.from_numpy(v)) for k, v in reference_state_dict().items())
    torch.save(state, path)
    return path


@pytest.fixture(scope="session")
def seed0_checkpoint(seed0_pth, tmp_path_factory) -> Path:
    """The seed-0 weights converted into a model checkpoint by the `dcling convert` code path."""
    from convert.files import convert_file

    out = tmp_path_factory.mktemp("ckpt") / "nomad_seed0"
    convert_file(seed0_pth, out)
    return out


@pytest.fixture(scope="session")
def seed0_params(seed0_checkpoint):
    from dcling_jax.models.store import load_model

    params, meta = load_model(seed0_checkpoint)
    return params

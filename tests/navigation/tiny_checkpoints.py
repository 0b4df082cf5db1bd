"""The tiny model config and a writer of random model checkpoints, shared by the navigation tests."""

from __future__ import annotations

import jax
import numpy as np
from flax import traverse_util

from dcling_jax.actions import NOMAD_ACTION_STATS
from dcling_jax.methods import get_method
from dcling_jax.models.config import NomadConfig
from dcling_jax.models.store import ModelMeta, save_model

TINY = NomadConfig(
    encoding_size=64,
    width_mult=0.25,
    depth_mult=0.25,
    mha_num_attention_layers=1,
    down_dims=(16, 32, 64),
    diffusion_step_embed_dim=32,
    image_size=(32, 32),
)


def write_tiny_checkpoint(path, method_name: str, seed: int = 0, extra: dict | None = None):
    """A randomly initialised model of `method_name` with the TINY config, saved as a model checkpoint.

    The zero projections of a D-CLING model are set to random values, as after training, so that depth
    changes the output."""
    params = get_method(method_name).init(TINY, jax.random.key(seed))
    flat = traverse_util.flatten_dict(params, sep="/")
    rng = np.random.default_rng(seed)
    for name, value in flat.items():
        if "zero_proj" in name:
            flat[name] = (0.3 * rng.standard_normal(value.shape)).astype(np.float32)
    params = traverse_util.unflatten_dict(flat, sep="/")
    meta = ModelMeta(method_name, TINY, NOMAD_ACTION_STATS.to_dict(), extra or {})
    return save_model(path, params, meta)

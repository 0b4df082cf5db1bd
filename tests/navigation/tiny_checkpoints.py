"""The tiny model config and a writer of random model checkpoints, shared by the navigation tests.

Parameters are drawn with numpy into the shapes of `jax.eval_shape(model.init)`, which costs no compilation."""

from __future__ import annotations

import jax
import numpy as np
from flax import traverse_util

from dcling_jax.actions import NOMAD_ACTION_STATS
from dcling_jax.methods import get_method
from dcling_jax.models.config import NomadConfig
from dcling_jax.models.nomad import example_inputs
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


def random_params(method_name: str, config: NomadConfig, seed: int) -> dict:
    """Kernels N(0, 1 / fan_in), biases N(0, 0.01), norm scales 1 + N(0, 0.01); D-CLING's zero projections
    random too (as after training), so that depth changes the output."""
    method = get_method(method_name)
    obs, goal, mask, actions, step = example_inputs(config)
    depth = obs[..., 0] if method.needs_depth else None
    shapes = jax.eval_shape(method.model(config).init, jax.random.key(0), obs, goal, mask, actions, step, depth)
    rng = np.random.default_rng(seed)
    flat = {}
    for name, leaf in traverse_util.flatten_dict(shapes["params"], sep="/").items():
        z = rng.standard_normal(leaf.shape)
        if name.endswith("scale"):
            value = 1.0 + 0.1 * z
        elif name.endswith("bias"):
            value = 0.1 * z
        else:
            value = z / np.sqrt(max(int(np.prod(leaf.shape[:-1])), 1))
        flat[name] = value.astype(np.float32)
    return traverse_util.unflatten_dict(flat, sep="/")


def write_tiny_checkpoint(path, method_name: str, seed: int = 0, extra: dict | None = None):
    """A random model of `method_name` with the TINY config, saved as a model checkpoint at `path`."""
    meta = ModelMeta(method_name, TINY, NOMAD_ACTION_STATS.to_dict(), extra or {})
    return save_model(path, random_params(method_name, TINY, seed), meta)

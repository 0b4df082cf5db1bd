"""A tiny NoMaD config and random weights in its shapes, for the offline and diversity tests.

The weights are drawn with numpy into the shapes of `jax.eval_shape(model.init)`, which compiles nothing."""

import jax
import numpy as np
from flax import traverse_util

from dcling_jax.methods import get_method
from dcling_jax.models.config import NomadConfig
from dcling_jax.models.nomad import example_inputs

TINY = NomadConfig(
    encoding_size=32, width_mult=0.25, depth_mult=0.25, mha_num_attention_heads=2, mha_num_attention_layers=1,
    mha_ff_dim_factor=2, down_dims=(16, 32), diffusion_step_embed_dim=32, image_size=(32, 32),
)


def random_nomad_params(config: NomadConfig, seed: int = 0) -> dict:
    """Kernels N(0, 1 / fan_in), biases N(0, 0.01), norm scales 1 + N(0, 0.01), in the model's shapes."""
    shapes = jax.eval_shape(get_method("nomad").model(config).init, jax.random.key(0), *example_inputs(config))
    rng = np.random.default_rng(seed)
    flat = {}
    for name, leaf in traverse_util.flatten_dict(shapes["params"], sep="/").items():
        z = rng.standard_normal(leaf.shape)
        if name.endswith("scale"):
            flat[name] = 1.0 + 0.1 * z
        elif name.endswith("bias"):
            flat[name] = 0.1 * z
        else:
            flat[name] = z / np.sqrt(max(int(np.prod(leaf.shape[:-1])), 1))
    return traverse_util.unflatten_dict({k: v.astype(np.float32) for k, v in flat.items()}, sep="/")

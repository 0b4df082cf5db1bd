"""The tiny model config and a writer of random model checkpoints, shared by the navigation tests.

Parameters are drawn with numpy into the shapes of `jax.eval_shape(model.init)`, which costs no compilation."""

from __future__ import annotations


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


def random_params(method_name: str, config: NomadConfig, seed: int) -> dict:
    """Random parameters; D-CLING's zero projections random too (as after training), so depth changes the output."""
    return get_method(method_name).random_params(config, seed)


def write_tiny_checkpoint(path, method_name: str, seed: int = 0, extra: dict | None = None):
    """A random model of `method_name` with the TINY config, saved as a model checkpoint at `path`."""
    meta = ModelMeta(method_name, TINY, NOMAD_ACTION_STATS.to_dict(), extra or {})
    return save_model(path, random_params(method_name, TINY, seed), meta)

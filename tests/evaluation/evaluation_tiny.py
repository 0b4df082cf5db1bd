"""A tiny NoMaD config and random weights in its shapes, for the offline and diversity tests.

The weights are drawn with numpy into the shapes of `jax.eval_shape(model.init)`, which compiles nothing."""


from dcling_jax.methods import get_method
from dcling_jax.models.config import NomadConfig

TINY = NomadConfig(
    encoding_size=32, width_mult=0.25, depth_mult=0.25, mha_num_attention_heads=2, mha_num_attention_layers=1,
    mha_ff_dim_factor=2, down_dims=(16, 32), diffusion_step_embed_dim=32, image_size=(32, 32),
)


def random_nomad_params(config: NomadConfig, seed: int = 0) -> dict:
    return get_method("nomad").random_params(config, seed)

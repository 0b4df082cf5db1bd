"""NoMaD in Flax: the vision encoder (NoMaD_ViNT), the diffusion U-Net and the distance head.

Three entry points mirror the reference's `forward(func_name, ...)`:
- `encode(obs_frames, goal_image, goal_mask, obs_depth=None)`: obs_frames (B, T, H, W, 3) with T = context_size + 1 frames,
  oldest first; goal_image (B, H, W, 3); both ImageNet-normalised. B may be 1 for the observation against B
  goals (the observation is then encoded once). goal_mask (B,), 1 = goal hidden (bool, int or
  float 0/1). -> (B, encoding_size) context ("obsgoal_cond").
- `predict_noise(noisy_actions, timestep, context)`: (B, len_traj_pred, 2), a scalar or (B,) step, (B, 256)
  -> (B, len_traj_pred, 2) noise prediction.
- `predict_distance(context)`: (B, 256) -> (B, 1) temporal distance in frames.

Parameter names follow the public state_dict (`vision_encoder/obs_encoder/blocks_0/...`,
`noise_pred_net/down_modules_0_0/...`, `dist_pred_net/network_0`): see `convert/` for the exact mapping.
"""

from __future__ import annotations

import flax.linen as nn
import jax
import jax.numpy as jnp

from dcling_jax.models.config import NomadConfig
from dcling_jax.nn.efficientnet import EfficientNet
from dcling_jax.nn.transformer import TransformerEncoder, sinusoid_table
from dcling_jax.nn.unet1d import ConditionalUnet1D, block_widths


class VisionEncoder(nn.Module):
    """NoMaD_ViNT: per-frame EfficientNet tokens + an (obs, goal) EfficientNet token -> transformer -> mean.

    `obs_channels` is 3 for NoMaD; variants feed other per-frame inputs (the D-CLING depth copy) through
    their own first layers before this module.
    """

    config: NomadConfig

    def setup(self):
        c = self.config
        self.obs_encoder = EfficientNet(c.width_mult, c.depth_mult)
        self.goal_encoder = EfficientNet(c.width_mult, c.depth_mult)
        self.compress_obs_enc = nn.Dense(c.encoding_size)
        self.compress_goal_enc = nn.Dense(c.encoding_size)
        self.sa_encoder = TransformerEncoder(
            c.mha_num_attention_layers,
            c.mha_num_attention_heads,
            c.mha_ff_dim_factor * c.encoding_size,
        )

    def tokens(self, obs_frames: jax.Array, goal_image: jax.Array, train: bool = False) -> jax.Array:
        """(B, T, H, W, 3), (B, H, W, 3) -> (B, T + 1, encoding_size): obs tokens, then the goal token.

        One observation against several goals (obs batch 1, goal batch G, as a robot localising against its
        topological map) runs the observation encoder once and broadcasts its tokens to the G goals.
        """
        b, t = obs_frames.shape[:2]
        g = goal_image.shape[0]
        current = jnp.broadcast_to(obs_frames[:, -1], (g,) + obs_frames.shape[2:])
        goal_token = self.compress_goal_enc(self.goal_encoder(jnp.concatenate([current, goal_image], axis=-1), train))
        frames = obs_frames.reshape(b * t, *obs_frames.shape[2:])
        obs_tokens = self.compress_obs_enc(self.obs_encoder(frames, train)).reshape(b, t, -1)
        obs_tokens = jnp.broadcast_to(obs_tokens, (g,) + obs_tokens.shape[1:])
        return jnp.concatenate([obs_tokens, goal_token[:, None]], axis=1)

    def pool(self, tokens: jax.Array, goal_mask: jax.Array, train: bool = False) -> jax.Array:
        """Positional encoding, transformer and the reference's masked mean. -> (B, encoding_size)."""
        n = tokens.shape[1]
        hidden = jnp.asarray(goal_mask).astype(jnp.int32) == 1
        tokens = tokens + sinusoid_table(n, tokens.shape[-1])
        key_padding = jnp.zeros(tokens.shape[:2], bool).at[:, -1].set(hidden)
        out = self.sa_encoder(tokens, key_padding, train)
        self.sow("intermediates", "sa_out", out)
        # The reference scales the obs tokens by (T + 1) / T and zeroes the goal token, then averages all T + 1.
        masked_weights = jnp.array([n / (n - 1)] * (n - 1) + [0.0], tokens.dtype)
        weights = jnp.where(hidden[:, None], masked_weights[None], jnp.ones((1, n), tokens.dtype))
        return jnp.mean(out * weights[..., None], axis=1)

    def __call__(
        self, obs_frames: jax.Array, goal_image: jax.Array, goal_mask: jax.Array, train: bool = False
    ) -> jax.Array:
        return self.pool(self.tokens(obs_frames, goal_image, train), goal_mask, train)


class DistanceHead(nn.Module):
    """DenseNetwork: 256 -> 64 -> ReLU -> 16 -> ReLU -> 1. (B, 256) -> (B, 1) frames."""

    @nn.compact
    def __call__(self, context: jax.Array) -> jax.Array:
        d = context.shape[-1]
        x = nn.relu(nn.Dense(d // 4, name="network_0")(context))
        x = nn.relu(nn.Dense(d // 16, name="network_2")(x))
        return nn.Dense(1, name="network_4")(x)


class NoMaD(nn.Module):
    """The whole model. `__call__` runs all three parts (used for `init`)."""

    config: NomadConfig = NomadConfig()

    def setup(self):
        c = self.config
        self.vision_encoder = VisionEncoder(c)
        self.noise_pred_net = ConditionalUnet1D(
            input_dim=2,
            down_dims=c.down_dims,
            diffusion_step_embed_dim=c.diffusion_step_embed_dim,
            num_timesteps=c.num_diffusion_iters,
        )
        self.dist_pred_net = DistanceHead()

    @staticmethod
    def control_widths(config: NomadConfig) -> tuple[int, tuple[int, ...]]:
        """(the context's width, each U-Net block output's): where D-CLING's zero projections sit."""
        return config.encoding_size, tuple(block_widths(config.down_dims))

    def encode(self, obs_frames, goal_image, goal_mask, obs_depth=None, train: bool = False) -> jax.Array:
        """NoMaD sees RGB only; `obs_depth` is accepted (and ignored) so every method shares this signature."""
        return self.vision_encoder(obs_frames, goal_image, goal_mask, train)

    def predict_noise(self, noisy_actions, timestep, context, block_residuals=None, return_block_outputs=False):
        return self.noise_pred_net(
            noisy_actions, timestep, context, block_residuals, return_block_outputs
        )

    def predict_distance(self, context) -> jax.Array:
        return self.dist_pred_net(context)

    def __call__(self, obs_frames, goal_image, goal_mask, noisy_actions, timestep, obs_depth=None, train: bool = False):
        context = self.encode(obs_frames, goal_image, goal_mask, obs_depth, train)
        return self.predict_noise(noisy_actions, timestep, context), self.predict_distance(context)


def example_inputs(config: NomadConfig, batch: int = 1) -> tuple[jax.Array, ...]:
    """Zero inputs of the right shapes for `NoMaD.init`: obs, goal, mask, noisy actions, timestep."""
    w, h = config.image_size
    return (
        jnp.zeros((batch, config.num_obs_frames, h, w, 3), jnp.float32),
        jnp.zeros((batch, h, w, 3), jnp.float32),
        jnp.zeros((batch,), jnp.int32),
        jnp.zeros((batch, config.len_traj_pred, 2), jnp.float32),
        jnp.zeros((batch,), jnp.int32),
    )


def init_params(config: NomadConfig, key: jax.Array) -> dict:
    """Randomly initialised NoMaD parameters (the `params` collection)."""
    return jax.jit(NoMaD(config).init)(key, *example_inputs(config))["params"]

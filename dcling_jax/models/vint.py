"""ViNT (the Visual Navigation Transformer, Shah et al. 2023) as the public `vint_train.models.vint.vint.ViNT`
builds it, with `late_fusion: False` (the public config).

Two EfficientNet-B0 encoders that keep their BatchNorm (`nn.efficientnet`, `batch_norm=True`): the observation
encoder sees each of the context_size + 1 frames alone, the goal encoder the current frame and the goal stacked
on channels (6). Each is pooled (dropout 0.2 in training), then projected to `obs_encoding_size`; the tokens,
observations oldest first and then the goal, get the sinusoid position table and go through a pre-norm
transformer (`nn.transformer`: GELU, dropout 0.1, no final norm). The output is flattened ((context_size + 2) x
512) and an MLP (-> 512 -> 256 -> 128 -> 64 -> 32, a ReLU after every layer, the last included) feeds the linear
distance and action heads. Actions as GNM's: deltas summed into waypoints and the (cos, sin) heading made a unit
vector (`actions.regressed_actions`).

Shapes: obs_frames (B, context_size + 1, H, W, 3) oldest first and goal_image (B, H, W, 3), ImageNet-normalised
float32 at `image_size` (width, height; the public 85 x 64). -> distance (B, 1) frames, actions (B,
len_traj_pred, 4). Parameter names follow the public state_dict as NoMaD's do (`obs_encoder._blocks.3._bn1` ->
`obs_encoder/blocks_3/bn1`, `decoder.output_layers.2` -> `decoder/output_layers_2`), the BatchNorms' running
statistics in `batch_stats`; the converter reuses NoMaD's mapping (`convert.layout.to_flax`).
"""

from __future__ import annotations

import flax.linen as nn
import jax
import jax.numpy as jnp

from dcling_jax.models.config import ViNTConfig
from dcling_jax.models.regression import RegressionModel
from dcling_jax.nn.efficientnet import EfficientNet
from dcling_jax.nn.transformer import TransformerEncoder, sinusoid_table

MLP_WIDTHS = (256, 128, 64, 32)  # the decoder's output_layers after the first (which keeps obs_encoding_size)


class MultiLayerDecoder(nn.Module):
    """Tokens (B, L, D) -> the final representation (B, 32): positions, transformer, flatten, ReLU MLP. -> (the
    representation, every layer's output: the transformer's (B, L, D), then each MLP layer's after its ReLU).
    `residuals`, one per layer output, are added to them before the next layer reads them (D-CLING's control,
    `models/dcling.py`)."""

    config: ViNTConfig

    @nn.compact
    def __call__(self, tokens: jax.Array, residuals=None, train: bool = False) -> tuple[jax.Array, list[jax.Array]]:
        cfg = self.config
        b, length, d = tokens.shape
        widths = layer_widths(cfg)
        residuals = [0.0] * len(widths) if residuals is None else residuals
        x = tokens + sinusoid_table(length, d)
        self.sow("intermediates", "tokens_pe", x)
        x = TransformerEncoder(cfg.mha_num_attention_layers, cfg.mha_num_attention_heads, cfg.mha_ff_dim_factor * d,
                               name="sa_decoder")(x, jnp.zeros((b, length), bool), train)
        self.sow("intermediates", "sa_out", x)
        outputs = [x]
        x = (x + residuals[0]).reshape(b, length * d)
        for i, width in enumerate(widths[1:]):
            x = nn.Dense(width, name=f"output_layers_{i}")(x)
            self.sow("intermediates", f"lin{i}_pre_relu", x)
            x = nn.relu(x)
            outputs.append(x)
            x = x + residuals[i + 1]
        return x, outputs


def layer_widths(config: ViNTConfig) -> tuple[int, ...]:
    """The width of each decoder layer's output: the transformer's (per token), then the MLP's."""
    return (config.obs_encoding_size, config.obs_encoding_size) + MLP_WIDTHS


class ViNT(RegressionModel):
    """`encode` (the tokens: observations oldest first, then the goal), `decode` (the decoder, with D-CLING's
    residuals), `heads` (distance and actions, `models/regression.py`); `__call__` is the three in turn."""

    config: ViNTConfig = ViNTConfig()

    @staticmethod
    def control_widths(config: ViNTConfig) -> tuple[int, tuple[int, ...]]:
        """(the context's width, each decoder layer output's): where D-CLING's zero projections sit."""
        return config.obs_encoding_size, layer_widths(config)

    def setup(self):
        cfg = self.config
        self.goal_encoder = EfficientNet(cfg.width_mult, cfg.depth_mult, batch_norm=True)
        self.compress_goal_enc = nn.Dense(cfg.obs_encoding_size)
        self.obs_encoder = EfficientNet(cfg.width_mult, cfg.depth_mult, batch_norm=True)
        self.compress_obs_enc = nn.Dense(cfg.obs_encoding_size)
        self.decoder = MultiLayerDecoder(cfg)
        self.dist_predictor_0 = nn.Dense(1)
        self.action_predictor_0 = nn.Dense(cfg.len_traj_pred * cfg.num_action_params)

    def encode(self, obs_frames: jax.Array, goal_image: jax.Array, train: bool = False) -> jax.Array:
        """One window against several goals (obs batch 1, goal batch G: a robot localising against its map)
        encodes the window once and broadcasts its tokens to the G goals."""
        b, t = obs_frames.shape[:2]
        g = goal_image.shape[0]
        current = jnp.broadcast_to(obs_frames[:, -1], goal_image.shape)
        goal_token = self.compress_goal_enc(self.goal_encoder(jnp.concatenate([current, goal_image], axis=-1), train))
        obs_pooled = self.obs_encoder(obs_frames.reshape(b * t, *obs_frames.shape[2:]), train)
        obs_tokens = self.compress_obs_enc(obs_pooled).reshape(b, t, -1)
        obs_tokens = jnp.broadcast_to(obs_tokens, (g,) + obs_tokens.shape[1:])
        tokens = jnp.concatenate([obs_tokens, goal_token[:, None]], axis=1)
        self.sow("intermediates", "tokens", tokens)
        return tokens

    def decode(self, tokens: jax.Array, residuals=None, train: bool = False) -> tuple[jax.Array, list[jax.Array]]:
        return self.decoder(tokens, residuals, train)

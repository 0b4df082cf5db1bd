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

import dataclasses

import flax.linen as nn
import jax
import jax.numpy as jnp

from dcling_jax.actions import regressed_actions
from dcling_jax.models.config import RegressionModelConfig
from dcling_jax.nn.efficientnet import EfficientNet
from dcling_jax.nn.transformer import TransformerEncoder, sinusoid_table

MLP_WIDTHS = (256, 128, 64, 32)  # the decoder's output_layers after the first (which keeps obs_encoding_size)


@dataclasses.dataclass(frozen=True)
class ViNTConfig(RegressionModelConfig):
    """ViNT's architecture; the defaults are the public model (`train/config/vint.yaml`)."""

    obs_encoding_size: int = 512
    mha_num_attention_heads: int = 4
    mha_num_attention_layers: int = 4
    mha_ff_dim_factor: int = 4


class MultiLayerDecoder(nn.Module):
    """Tokens (B, L, D) -> the final representation (B, 32): positions, transformer, flatten, ReLU MLP."""

    config: ViNTConfig

    @nn.compact
    def __call__(self, tokens: jax.Array, train: bool = False) -> jax.Array:
        cfg = self.config
        b, length, d = tokens.shape
        x = tokens + sinusoid_table(length, d)
        self.sow("intermediates", "tokens_pe", x)
        x = TransformerEncoder(cfg.mha_num_attention_layers, cfg.mha_num_attention_heads, cfg.mha_ff_dim_factor * d,
                               name="sa_decoder")(x, jnp.zeros((b, length), bool), train)
        self.sow("intermediates", "sa_out", x)
        x = x.reshape(b, length * d)
        for i, width in enumerate((d,) + MLP_WIDTHS):
            x = nn.Dense(width, name=f"output_layers_{i}")(x)
            self.sow("intermediates", f"lin{i}_pre_relu", x)
            x = nn.relu(x)
        return x


class ViNT(nn.Module):
    config: ViNTConfig = ViNTConfig()

    @nn.compact
    def __call__(self, obs_frames: jax.Array, goal_image: jax.Array, train: bool = False) -> tuple[jax.Array, jax.Array]:
        cfg = self.config
        b, t = obs_frames.shape[:2]
        d = cfg.obs_encoding_size
        obs_goal = jnp.concatenate([obs_frames[:, -1], goal_image], axis=-1)
        goal_pooled = EfficientNet(batch_norm=True, name="goal_encoder")(obs_goal, train)
        goal_token = nn.Dense(d, name="compress_goal_enc")(goal_pooled)
        obs_pooled = EfficientNet(batch_norm=True, name="obs_encoder")(obs_frames.reshape(b * t, *obs_frames.shape[2:]), train)
        obs_tokens = nn.Dense(d, name="compress_obs_enc")(obs_pooled).reshape(b, t, d)
        tokens = jnp.concatenate([obs_tokens, goal_token[:, None]], axis=1)
        self.sow("intermediates", "tokens", tokens)
        final = MultiLayerDecoder(cfg, name="decoder")(tokens, train)
        distance = nn.Dense(1, name="dist_predictor_0")(final)
        raw = nn.Dense(cfg.len_traj_pred * cfg.num_action_params, name="action_predictor_0")(final)
        raw = raw.reshape(b, cfg.len_traj_pred, cfg.num_action_params)
        self.sow("intermediates", "action_raw", raw)
        return distance, regressed_actions(raw, cfg.learn_angle)

"""Early fusion, the RGB-D baseline: NoMaD-EF (`EarlyFusionNoMaD`) and the same for ViNT and GNM
(`ViNTEarlyFusion`, `GNMEarlyFusion`).

The pre-trained NoMaD plus a randomly initialised EfficientNet (`depth_encoder`, same size as NoMaD's, one
input channel) on the depth map of each observation frame. Per frame the RGB token (NoMaD's compressed obs
token) and the depth token (`compress_depth_enc` of the pooled depth features) are concatenated on channels
and projected back to `encoding_size` by `fusion_proj` (a 1x1 projection; no residual path). The goal token,
transformer, U-Net and distance head are NoMaD's. Everything is trainable.

Inputs as NoMaD (`models/nomad.py`) plus obs_depth (B, T, H, W) in [0, 1]. The context is (B, encoding_size).

At full size (B0 encoders, encoding_size 256) the model has 20,164,151 parameters: NoMaD's 15,697,915, the
depth EfficientNet-B0 with a 1-channel stem 4,006,972, compress_depth_enc 1280 -> 256 (327,936) and fusion_proj
512 -> 256 (131,328).

ViNT-EF: the pre-trained ViNT (`vint`) plus a fresh EfficientNet with BatchNorm (ViNT's encoders', one input
channel) per observation frame's depth; each RGB observation token and its depth token are concatenated and
projected back to `obs_encoding_size`; the goal token, decoder and heads are ViNT's. GNM-EF: GNM stacks its frames
on channels, so a fresh MobileNetV2 (`depth_mobilenet`, T input channels) sees the T depth maps stacked, is
pooled and compressed (Linear + ReLU to `obs_encoding_size`, as GNM's observation encoder), and
`fusion_proj` maps the concatenated RGB and depth observation encodings back to `obs_encoding_size` before GNM's
MLP. Everything trains; the fresh encoders' BatchNorms start at the constructor's statistics. Inputs and outputs
as ViNT / GNM (`models/regression.py`) plus obs_depth (B, T, H, W) in [0, 1].
"""

from __future__ import annotations

import flax.linen as nn
import jax
import jax.numpy as jnp

from dcling_jax.models.config import GNMConfig, NomadConfig, ViNTConfig
from dcling_jax.models.gnm import GNM
from dcling_jax.models.nomad import NoMaD
from dcling_jax.models.vint import ViNT
from dcling_jax.nn.efficientnet import EfficientNet
from dcling_jax.nn.mobilenet import MobileNetV2Features


class EarlyFusionNoMaD(nn.Module):
    config: NomadConfig = NomadConfig()

    def setup(self):
        c = self.config
        self.nomad = NoMaD(c)
        self.depth_encoder = EfficientNet(c.width_mult, c.depth_mult)
        self.compress_depth_enc = nn.Dense(c.encoding_size)
        self.fusion_proj = nn.Dense(c.encoding_size)

    def encode(self, obs_frames, goal_image, goal_mask, obs_depth=None, train: bool = False) -> jax.Array:
        if obs_depth is None:
            raise ValueError("NoMaD-EF needs obs_depth (B, T, H, W)")
        vision = self.nomad.vision_encoder
        tokens = vision.tokens(obs_frames, goal_image, train)
        b, t = obs_depth.shape[:2]
        depth = obs_depth.reshape(b * t, *obs_depth.shape[2:], 1).astype(obs_frames.dtype)
        depth_tokens = self.compress_depth_enc(self.depth_encoder(depth, train)).reshape(b, t, -1)
        depth_tokens = jnp.broadcast_to(depth_tokens, tokens[:, :t].shape)
        fused = self.fusion_proj(jnp.concatenate([tokens[:, :t], depth_tokens], axis=-1))
        return vision.pool(jnp.concatenate([fused, tokens[:, t:]], axis=1), goal_mask, train)

    def predict_noise(self, noisy_actions, timestep, context) -> jax.Array:
        return self.nomad.predict_noise(noisy_actions, timestep, context)

    def predict_distance(self, context) -> jax.Array:
        return self.nomad.predict_distance(context)

    def __call__(self, obs_frames, goal_image, goal_mask, noisy_actions, timestep, obs_depth=None, train: bool = False):
        context = self.encode(obs_frames, goal_image, goal_mask, obs_depth, train)
        return self.predict_noise(noisy_actions, timestep, context), self.predict_distance(context)


def _require_depth(name: str, obs_depth) -> jax.Array:
    if obs_depth is None:
        raise ValueError(f"{name} needs obs_depth (B, T, H, W)")
    return obs_depth


class ViNTEarlyFusion(nn.Module):
    config: ViNTConfig = ViNTConfig()

    def setup(self):
        c = self.config
        self.vint = ViNT(c)
        self.depth_encoder = EfficientNet(c.width_mult, c.depth_mult, batch_norm=True)
        self.compress_depth_enc = nn.Dense(c.obs_encoding_size)
        self.fusion_proj = nn.Dense(c.obs_encoding_size)

    def __call__(self, obs_frames, goal_image, obs_depth=None, train: bool = False) -> tuple[jax.Array, jax.Array]:
        depth = _require_depth("ViNT-EF", obs_depth)
        tokens = self.vint.encode(obs_frames, goal_image, train)
        b, t = depth.shape[:2]
        pooled = self.depth_encoder(depth.reshape(b * t, *depth.shape[2:], 1).astype(obs_frames.dtype), train)
        depth_tokens = jnp.broadcast_to(self.compress_depth_enc(pooled).reshape(b, t, -1), tokens[:, :t].shape)
        fused = self.fusion_proj(jnp.concatenate([tokens[:, :t], depth_tokens], axis=-1))
        tokens = jnp.concatenate([fused, tokens[:, t:]], axis=1)
        return self.vint.heads(self.vint.decode(tokens, train=train)[0])


class GNMEarlyFusion(nn.Module):
    config: GNMConfig = GNMConfig()

    def setup(self):
        c = self.config
        self.gnm = GNM(c)
        self.depth_mobilenet = MobileNetV2Features()
        self.compress_depth_0 = nn.Dense(c.obs_encoding_size)
        self.fusion_proj = nn.Dense(c.obs_encoding_size)

    def __call__(self, obs_frames, goal_image, obs_depth=None, train: bool = False) -> tuple[jax.Array, jax.Array]:
        depth = _require_depth("GNM-EF", obs_depth).astype(obs_frames.dtype)
        z_in = self.gnm.encode(obs_frames, goal_image, train)
        width = self.config.obs_encoding_size
        stacked = depth.transpose(0, 2, 3, 1)  # (B, H, W, T): the frames on channels, as GNM stacks them
        depth_encoding = nn.relu(self.compress_depth_0(jnp.mean(self.depth_mobilenet(stacked, train), axis=(1, 2))))
        depth_encoding = jnp.broadcast_to(depth_encoding, (len(z_in), width))
        fused = self.fusion_proj(jnp.concatenate([z_in[:, :width], depth_encoding], axis=-1))
        return self.gnm.heads(self.gnm.decode(jnp.concatenate([fused, z_in[:, width:]], axis=-1), train=train)[0])

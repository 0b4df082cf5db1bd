"""NoMaD-EF, the early-fusion RGB-D baseline.

The pre-trained NoMaD plus a randomly initialised EfficientNet (`depth_encoder`, same size as NoMaD's, one
input channel) on the depth map of each observation frame. Per frame the RGB token (NoMaD's compressed obs
token) and the depth token (`compress_depth_enc` of the pooled depth features) are concatenated on channels
and projected back to `encoding_size` by `fusion_proj` (a 1x1 projection; no residual path). The goal token,
transformer, U-Net and distance head are NoMaD's. Everything is trainable.

Inputs as NoMaD (`models/nomad.py`) plus obs_depth (B, T, H, W) in [0, 1]. The context is (B, encoding_size).

At full size (B0 encoders, encoding_size 256) the model has 20,164,151 parameters: NoMaD's 15,697,915, the
depth EfficientNet-B0 with a 1-channel stem 4,006,972, compress_depth_enc 1280 -> 256 (327,936) and fusion_proj
512 -> 256 (131,328).
"""

from __future__ import annotations

import flax.linen as nn
import jax
import jax.numpy as jnp

from dcling_jax.models.config import NomadConfig
from dcling_jax.models.nomad import NoMaD
from dcling_jax.nn.efficientnet import EfficientNet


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

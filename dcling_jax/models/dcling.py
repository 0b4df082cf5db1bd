"""D-CLING: a frozen NoMaD steered by a trainable, depth-conditioned copy of itself through zero projections.

`rgb` is the pre-trained NoMaD (frozen by the method). `depth` is a NoMaD of the same architecture,
initialised from the same weights, whose observation frames first pass `rgbd_input`, a 1x1 conv from
`in_channels` (4: RGB + depth; 3 for the RGB-only ablation) to 3 channels initialised as the identity on RGB
and zero on depth. With c = E_rgb(o, g) and c' = E_depth(o~, g):
- the depth U-Net gets the same noisy actions and step as the RGB U-Net and the condition c + Z_0(c');
- after every residual block l of the RGB U-Net (down, mid and up paths) the stream continues with
  y'_l = y_l + Z_l(u_l), u_l the depth U-Net's output of block l;
- the distance head is the frozen NoMaD's. The paper puts zero projections only before the U-Net and after each
  U-Net block and never mentions the distance head, so by default (`depth_distance=False`, the paper's literal
  reading) the head reads c alone and D-CLING's temporal distance stays the pre-trained NoMaD's. With
  `depth_distance=True` (method `dcling_zd`) it reads c + Z_d(c'), so that depth can also correct the distance.
Every Z (`zero_proj_*`) has zero weight and bias, so at initialisation the output is NoMaD's for every input.

The frozen `rgb` branch always runs in inference mode (no dropout or drop-connect); only the depth copy
trains with them. Inputs as NoMaD (`models/nomad.py`) plus obs_depth (B, T, H, W) in [0, 1] (metres over the
configured maximum range, 0 = no reading). The context is a dict {"rgb": c, "depth": c'}.

At full size (B0 encoders, encoding_size 256) `rgb` holds 15,697,915 frozen parameters and the rest 16,092,073
trainable ones: the depth copy 15,680,410 (NoMaD without the distance head, which the copy never runs),
`rgbd_input` 15 (12 for the RGB-only copy) and the zero projections 411,648 (Z_0 65,792, the twelve Z_l
345,856); `depth_distance` adds Z_d, 65,792 more.
"""

from __future__ import annotations

import flax.linen as nn
import jax
import jax.numpy as jnp

from dcling_jax.models.config import NomadConfig
from dcling_jax.models.nomad import NoMaD
from dcling_jax.nn.unet1d import block_widths


def _identity_on_rgb(key, shape, dtype=jnp.float32):
    """(in_channels, 3) kernel: identity on the first three (RGB) channels, zero on the rest."""
    return jnp.eye(shape[0], shape[1], dtype=dtype)


def _zero_proj(name: str, features: int) -> nn.Dense:
    return nn.Dense(features, kernel_init=nn.initializers.zeros, bias_init=nn.initializers.zeros, name=name)


class DCLING(nn.Module):
    config: NomadConfig = NomadConfig()
    in_channels: int = 4
    depth_distance: bool = False

    def setup(self):
        c = self.config
        self.rgb = NoMaD(c)
        self.depth = NoMaD(c)
        self.rgbd_input = nn.Dense(3, kernel_init=_identity_on_rgb)
        self.zero_proj_cond = _zero_proj("zero_proj_cond", c.encoding_size)
        self.zero_proj_blocks = [
            _zero_proj(f"zero_proj_block_{i}", w) for i, w in enumerate(block_widths(c.down_dims))
        ]
        if self.depth_distance:
            self.zero_proj_dist = _zero_proj("zero_proj_dist", c.encoding_size)

    def _depth_frames(self, obs_frames: jax.Array, obs_depth: jax.Array | None) -> jax.Array:
        if self.in_channels == 4:
            if obs_depth is None:
                raise ValueError("D-CLING needs obs_depth (B, T, H, W); this method was built for RGB-D input")
            obs_frames = jnp.concatenate([obs_frames, obs_depth[..., None].astype(obs_frames.dtype)], axis=-1)
        return self.rgbd_input(obs_frames)

    def encode(self, obs_frames, goal_image, goal_mask, obs_depth=None, train: bool = False) -> dict:
        rgb = self.rgb.encode(obs_frames, goal_image, goal_mask, train=False)
        depth = self.depth.encode(self._depth_frames(obs_frames, obs_depth), goal_image, goal_mask, train=train)
        return {"rgb": rgb, "depth": depth}

    def predict_noise(self, noisy_actions, timestep, context: dict) -> jax.Array:
        cond = context["rgb"] + self.zero_proj_cond(context["depth"])
        _, control = self.depth.predict_noise(noisy_actions, timestep, cond, return_block_outputs=True)
        residuals = [z(u) for z, u in zip(self.zero_proj_blocks, control)]
        return self.rgb.predict_noise(noisy_actions, timestep, context["rgb"], block_residuals=residuals)

    def predict_distance(self, context: dict) -> jax.Array:
        if not self.depth_distance:
            return self.rgb.predict_distance(context["rgb"])
        return self.rgb.predict_distance(context["rgb"] + self.zero_proj_dist(context["depth"]))

    def __call__(self, obs_frames, goal_image, goal_mask, noisy_actions, timestep, obs_depth=None, train: bool = False):
        context = self.encode(obs_frames, goal_image, goal_mask, obs_depth, train)
        return self.predict_noise(noisy_actions, timestep, context), self.predict_distance(context)

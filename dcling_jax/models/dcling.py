"""D-CLING: a frozen pre-trained model steered by a trainable, depth-conditioned copy of itself through zero
projections, written once (`DepthControl`) for NoMaD (`DCLING`), ViNT and GNM (`RegressionDCLING`).

`rgb` is the pre-trained model (frozen by the method). `depth` is a model of the same architecture, initialised
from the same weights, whose observation frames first pass `rgbd_input`, a 1x1 conv from `in_channels` (4: RGB +
depth; 3 for the RGB-only ablation) to 3 channels initialised as the identity on RGB and zero on depth. With
c = E_rgb(o, g) and c' = E_depth(o~, g) (each model's `encode`):
- the depth copy's decoder runs on c + Z_0(c');
- after every layer l of the frozen decoder the stream continues with y'_l = y_l + Z_l(u_l), u_l the copy's
  output of layer l.
Every Z (`zero_proj_*`) has zero weight and bias, so at initialisation the output is the frozen model's for every
input. Where each architecture offers the context and the layers (`control_widths`):
- NoMaD: c is the pooled observation-goal context (`encoding_size`); the layers are the conditional U-Net's
  residual blocks (down, mid and up paths), the decoder of the diffusion head, as the paper places them.
- ViNT: c is the token sequence (the observations' and the goal's, `obs_encoding_size` each; Z_0 acts per
  token); the layers are the decoder's transformer (its output, per token) and each layer of its MLP.
- GNM: c is the concatenated observation and goal encodings; the layers are the two layers of its MLP.
The distance head is the frozen model's on the frozen model's own path, so D-CLING's temporal distance stays the
pre-trained one: the paper puts zero projections only before the action decoder and after its layers and never
mentions the distance head. For NoMaD, whose distance head reads c, `depth_distance=True` (method `dcling_zd`)
makes it read c + Z_d(c'); for ViNT and GNM, whose heads share the decoder, it makes the distance come from the
steered decoder, as the actions do (no Z_d: the projections already reach it).

The frozen `rgb` branch always runs in inference mode (no dropout or drop-connect; ViNT's and GNM's BatchNorm on
their running statistics); only the depth copy trains with them (and with batch statistics, updating its own
running ones). Inputs as the base model plus obs_depth (B, T, H, W) in [0, 1] (metres over the configured maximum
range, 0 = no reading). The context is a dict {"rgb": c, "depth": c'}.

At full size (B0 encoders, encoding_size 256) NoMaD's D-CLING `rgb` holds 15,697,915 frozen parameters and the
rest 16,092,073 trainable ones: the depth copy 15,680,410 (NoMaD without the distance head, which the copy never
runs), `rgbd_input` 15 (12 for the RGB-only copy) and the zero projections 411,648 (Z_0 65,792, the twelve Z_l
345,856); `depth_distance` adds Z_d, 65,792 more. ViNT's (the public config): 23,948,013 frozen; the copy
23,947,320 (without the two heads), `rgbd_input` 15, Z_0 262,656 and the six Z_l 612,832. GNM's: 8,663,797
frozen; the copy 8,663,104, `rgbd_input` 15, Z_0 4,196,352 (its context is 2,048 wide) and the two Z_l 66,848.
"""

from __future__ import annotations

from typing import Callable, ClassVar

import flax.linen as nn
import jax
import jax.numpy as jnp

from dcling_jax.models.gnm import GNM
from dcling_jax.models.nomad import NoMaD
from dcling_jax.models.vint import ViNT


def _identity_on_rgb(key, shape, dtype=jnp.float32):
    """(in_channels, 3) kernel: identity on the first three (RGB) channels, zero on the rest."""
    return jnp.eye(shape[0], shape[1], dtype=dtype)


def _zero_proj(name: str, features: int) -> nn.Dense:
    return nn.Dense(features, kernel_init=nn.initializers.zeros, bias_init=nn.initializers.zeros, name=name)


class DepthControl(nn.Module):
    """The construction for any base model class (`base`) with `control_widths(config)` -> (the context's width,
    each decoder layer output's) and an encoder `encode(obs_frames, goal_image, ...)`; `steer` runs its decoder."""

    config: object
    in_channels: int = 4
    depth_distance: bool = False
    base: ClassVar[type]

    def setup(self):
        context_width, layer_widths = self.base.control_widths(self.config)
        self.rgb = self.base(self.config)
        self.depth = self.base(self.config)
        self.rgbd_input = nn.Dense(3, kernel_init=_identity_on_rgb)
        self.zero_proj_cond = _zero_proj("zero_proj_cond", context_width)
        self.zero_proj_blocks = [_zero_proj(f"zero_proj_block_{i}", w) for i, w in enumerate(layer_widths)]

    def depth_frames(self, obs_frames: jax.Array, obs_depth: jax.Array | None) -> jax.Array:
        """The copy's observation frames: RGB (and depth) through `rgbd_input`."""
        if self.in_channels == 4:
            if obs_depth is None:
                raise ValueError("D-CLING needs obs_depth (B, T, H, W); this method was built for RGB-D input")
            obs_frames = jnp.concatenate([obs_frames, obs_depth[..., None].astype(obs_frames.dtype)], axis=-1)
        return self.rgbd_input(obs_frames)

    def steer(self, context: dict, run: Callable, train: bool = False):
        """The frozen decoder's output under the copy's control. `run(model, condition, residuals, train)` runs a
        model's decoder -> (output, each layer's output)."""
        _, control = run(self.depth, context["rgb"] + self.zero_proj_cond(context["depth"]), None, train)
        residuals = [z(u) for z, u in zip(self.zero_proj_blocks, control)]
        return run(self.rgb, context["rgb"], residuals, False)[0]


class DCLING(DepthControl):
    """D-CLING for NoMaD (`config` a NomadConfig)."""

    base = NoMaD

    def setup(self):
        super().setup()
        if self.depth_distance:
            self.zero_proj_dist = _zero_proj("zero_proj_dist", self.config.encoding_size)

    def encode(self, obs_frames, goal_image, goal_mask, obs_depth=None, train: bool = False) -> dict:
        rgb = self.rgb.encode(obs_frames, goal_image, goal_mask, train=False)
        depth = self.depth.encode(self.depth_frames(obs_frames, obs_depth), goal_image, goal_mask, train=train)
        return {"rgb": rgb, "depth": depth}

    def predict_noise(self, noisy_actions, timestep, context: dict) -> jax.Array:
        def unet(model, condition, residuals, train):
            return model.predict_noise(noisy_actions, timestep, condition, residuals, return_block_outputs=True)

        return self.steer(context, unet)

    def predict_distance(self, context: dict) -> jax.Array:
        if not self.depth_distance:
            return self.rgb.predict_distance(context["rgb"])
        return self.rgb.predict_distance(context["rgb"] + self.zero_proj_dist(context["depth"]))

    def __call__(self, obs_frames, goal_image, goal_mask, noisy_actions, timestep, obs_depth=None, train: bool = False):
        context = self.encode(obs_frames, goal_image, goal_mask, obs_depth, train)
        return self.predict_noise(noisy_actions, timestep, context), self.predict_distance(context)


class RegressionDCLING(DepthControl):
    """D-CLING for a model that regresses its actions (ViNT, GNM: `ViNTDCLING`, `GNMDCLING`). -> (distance (B, 1),
    actions (B, len_traj_pred, 4)) as the base model's."""

    def __call__(self, obs_frames, goal_image, obs_depth=None, train: bool = False) -> tuple[jax.Array, jax.Array]:
        context = {"rgb": self.rgb.encode(obs_frames, goal_image, train=False),
                   "depth": self.depth.encode(self.depth_frames(obs_frames, obs_depth), goal_image, train=train)}
        def decoder(model, condition, residuals, train):
            return model.decode(condition, residuals, train)

        steered = self.steer(context, decoder, train)
        distance, actions = self.rgb.heads(steered)
        if not self.depth_distance:
            distance = self.rgb.heads(self.rgb.decode(context["rgb"])[0])[0]
        return distance, actions


class ViNTDCLING(RegressionDCLING):
    base = ViNT


class GNMDCLING(RegressionDCLING):
    base = GNM

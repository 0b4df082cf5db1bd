"""MobileNetV2's feature extractor (`torchvision.models.mobilenet_v2(...).features`) with BatchNorm, as GNM uses it.

The public GNM keeps only `features` of a MobileNetV2 at width 1.0 whose first convolution takes every stacked
frame on its channels (18 = 6 RGB frames for the observation encoder, 21 for the goal encoder): a 3x3 stride-2
stem (conv, BatchNorm, ReLU6), the 17 inverted-residual blocks of `INVERTED_RESIDUAL_SETTING`, and a 1x1
convolution to 1280 channels (conv, BatchNorm, ReLU6). Convolutions have no bias; padding is symmetric, (k - 1) // 2.
A block is: a 1x1 expansion (when its ratio is not 1), a 3x3 depthwise convolution, a 1x1 linear projection
(conv and BatchNorm, no activation), plus the input when the stride is 1 and the channels agree.

BatchNorm is torchvision's: eps 1e-5, momentum 0.1. With `train=False` it normalises with the running statistics
(the `batch_stats` collection: `mean`, `var`); with `train=True` with the batch's mean and biased variance, and
the running statistics are updated as torch does (`momentum` towards the batch mean and the *unbiased* variance).

Input (N, H, W, C) ImageNet-normalised images -> (N, ceil(H/32), ceil(W/32), 1280) (64x85 -> 2x3).
Parameter names: `features_<i>` as torchvision's `features[i]`; inside, `conv`/`bn` (stem and head) or
`expand`, `depthwise`, `project` (each with `conv` and `bn`) in a block.
"""

from __future__ import annotations

import flax.linen as nn
import jax
import jax.numpy as jnp

from dcling_jax.nn.layers import BatchNorm, Conv2d, DepthwiseConv2d

# (expansion ratio t, output channels c, repeats n, first stride s), torchvision's MobileNetV2 at width 1.0
INVERTED_RESIDUAL_SETTING = ((1, 16, 1, 1), (6, 24, 2, 2), (6, 32, 3, 2), (6, 64, 4, 2), (6, 96, 3, 1), (6, 160, 3, 2),
                             (6, 320, 1, 1))
STEM_CHANNELS = 32
HEAD_CHANNELS = 1280
BN_EPSILON = 1e-5  # torchvision's BatchNorm2d defaults
BN_MOMENTUM = 0.1


def block_settings() -> list[tuple[int, int, int, int]]:
    """(input channels, output channels, stride, expansion ratio) of each inverted-residual block."""
    out, channels = [], STEM_CHANNELS
    for t, c, n, s in INVERTED_RESIDUAL_SETTING:
        for i in range(n):
            out.append((channels, c, s if i == 0 else 1, t))
            channels = c
    return out


class ConvBN(nn.Module):
    """Conv (no bias), BatchNorm, optionally ReLU6: torchvision's Conv2dNormActivation, or a projection."""

    features: int
    kernel_size: int = 1
    stride: int = 1
    depthwise: bool = False
    relu6: bool = True

    @nn.compact
    def __call__(self, x: jax.Array, train: bool) -> jax.Array:
        p = (self.kernel_size - 1) // 2
        padding = ((p, p), (p, p))
        if self.depthwise:
            x = DepthwiseConv2d(self.kernel_size, self.stride, padding, name="conv")(x)
        else:
            x = Conv2d(self.features, self.kernel_size, self.stride, padding, name="conv")(x)
        x = BatchNorm(BN_EPSILON, BN_MOMENTUM, name="bn")(x, train)
        return jnp.clip(x, 0.0, 6.0) if self.relu6 else x


class InvertedResidual(nn.Module):
    in_channels: int
    out_channels: int
    stride: int
    expand_ratio: int

    @nn.compact
    def __call__(self, x: jax.Array, train: bool) -> jax.Array:
        hidden = self.in_channels * self.expand_ratio
        y = x
        if self.expand_ratio != 1:
            y = ConvBN(hidden, name="expand")(y, train)
        y = ConvBN(hidden, 3, self.stride, depthwise=True, name="depthwise")(y, train)
        y = ConvBN(self.out_channels, relu6=False, name="project")(y, train)
        return x + y if self.stride == 1 and self.in_channels == self.out_channels else y


class MobileNetV2Features(nn.Module):
    """(N, H, W, C) -> (N, H/32, W/32, 1280); `features_<i>` as torchvision's `features[i]`. Every feature's
    output is sown into the `intermediates` collection as `feat<i>` (i = 0..18) for the parity tests."""

    @nn.compact
    def __call__(self, x: jax.Array, train: bool = False) -> jax.Array:
        layers = [ConvBN(STEM_CHANNELS, 3, 2, name="features_0")]
        layers += [InvertedResidual(*s, name=f"features_{i + 1}") for i, s in enumerate(block_settings())]
        layers.append(ConvBN(HEAD_CHANNELS, name=f"features_{len(layers)}"))
        for i, layer in enumerate(layers):
            x = layer(x, train)
            self.sow("intermediates", f"feat{i:02d}", x)
        return x

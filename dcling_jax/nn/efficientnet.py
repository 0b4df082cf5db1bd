"""EfficientNet-B0 (and width/depth-scaled variants) as the public NoMaD builds it.

The reference is efficientnet-pytorch 0.7.1 `EfficientNet.from_name("efficientnet-b0", in_channels=C)` with every
BatchNorm replaced by GroupNorm(C // 16, C, eps=1e-5), as NoMaD does; with `batch_norm=True` its own BatchNorm
(eps 1e-3, momentum 0.01, running statistics in `batch_stats`), as ViNT keeps it. Swish activations,
squeeze-excitation, drop-connect on residual blocks and dropout 0.2 on the pooled features in training mode only.

Padding is TensorFlow-style "same" computed once for a 224 x 224 input, as the reference's
`Conv2dStaticSamePadding` does, and then applied to whatever size comes in. At 96 x 96 this equals XLA's 'SAME';
at odd sizes (for example 97) it does not, and the reference's fixed padding is what is reproduced here.

Input: (N, H, W, C) ImageNet-normalised images. `extract_features` -> (N, H/32, W/32, head width);
`__call__` -> pooled (N, head width) features (the reference never applies its `_fc` head).
Parameter names follow the reference's state_dict with leading underscores dropped and list indices joined
(`_blocks.3._bn1` -> `blocks_3/bn1`), so the converter is a mechanical mapping.
"""

from __future__ import annotations

import dataclasses
import math

import flax.linen as nn
import jax
import jax.numpy as jnp

from dcling_jax.nn.layers import BatchNorm, Conv2d, DepthwiseConv2d, GroupNorm

REFERENCE_IMAGE_SIZE = 224
"""The input size the reference's static padding is computed for (efficientnet-pytorch's B0 default)."""
BN_EPSILON = 1e-3  # efficientnet-pytorch's batch_norm_epsilon
BN_MOMENTUM = 0.01  # 1 - its batch_norm_momentum 0.99, in torch's convention


@dataclasses.dataclass(frozen=True)
class StageArgs:
    """One stage of MBConv blocks (efficientnet-pytorch's block string r*_k*_s**_e*_i*_o*_se0.25)."""

    num_repeat: int
    kernel_size: int
    stride: int
    expand_ratio: int
    input_filters: int
    output_filters: int
    se_ratio: float = 0.25


B0_STAGES = (
    StageArgs(1, 3, 1, 1, 32, 16),
    StageArgs(2, 3, 2, 6, 16, 24),
    StageArgs(2, 5, 2, 6, 24, 40),
    StageArgs(3, 3, 2, 6, 40, 80),
    StageArgs(3, 5, 1, 6, 80, 112),
    StageArgs(4, 5, 2, 6, 112, 192),
    StageArgs(1, 3, 1, 6, 192, 320),
)
DEPTH_DIVISOR = 8


def round_filters(filters: int, width_mult: float) -> int:
    """Channel count scaled by the width multiplier, rounded to a multiple of 8 as efficientnet-pytorch does."""
    if width_mult == 1.0:
        return filters
    scaled = filters * width_mult
    rounded = max(DEPTH_DIVISOR, int(scaled + DEPTH_DIVISOR / 2) // DEPTH_DIVISOR * DEPTH_DIVISOR)
    if rounded < 0.9 * scaled:
        rounded += DEPTH_DIVISOR
    return int(rounded)


def round_repeats(repeats: int, depth_mult: float) -> int:
    """Blocks per stage scaled by the depth multiplier (ceil), as efficientnet-pytorch does."""
    return int(math.ceil(depth_mult * repeats))


def num_groups(channels: int) -> int:
    """GroupNorm groups: C // 16 as NoMaD's `replace_bn_with_gn`.

    For the reduced-width variants (never for B0) C // 16 may be 0 or not divide C; the largest divisor of C
    not above max(1, C // 16) is used instead.
    """
    groups = max(1, channels // 16)
    while channels % groups:
        groups -= 1
    return groups


def _norm(channels: int, batch_norm: bool, name: str | None = None) -> nn.Module:
    """GroupNorm (NoMaD) or the reference's own BatchNorm (ViNT)."""
    return BatchNorm(BN_EPSILON, BN_MOMENTUM, name=name) if batch_norm else GroupNorm(num_groups(channels), name=name)


def _normed(norm: nn.Module, x: jax.Array, train: bool, silu: bool = False) -> jax.Array:
    """The norm's output, through SiLU when `silu` (GroupNorm applies it in its own kernel)."""
    if isinstance(norm, BatchNorm):
        x = norm(x, train)
        return nn.silu(x) if silu else x
    return norm(x, silu=silu)


def static_same_padding(kernel_size: int, stride: int, size: int) -> tuple[int, int]:
    """TF 'same' padding (before, after) for an input of `size` along one axis."""
    total = max((math.ceil(size / stride) - 1) * stride + kernel_size - size, 0)
    return total // 2, total - total // 2


def _pad2d(kernel_size: int, stride: int, size: int) -> tuple[tuple[int, int], tuple[int, int]]:
    pad = static_same_padding(kernel_size, stride, size)
    return pad, pad


@dataclasses.dataclass(frozen=True)
class BlockSpec:
    """One MBConv block with everything its construction needs, derived from the stages."""

    kernel_size: int
    stride: int
    expand_ratio: int
    input_filters: int
    output_filters: int
    se_filters: int
    reference_size: int
    drop_connect_rate: float
    has_skip: bool


def block_specs(width_mult: float, depth_mult: float, drop_connect_rate: float = 0.2) -> list[BlockSpec]:
    """The MBConv blocks of the scaled network, in order, with their reference-chain sizes."""
    staged = []
    for stage in B0_STAGES:
        inp = round_filters(stage.input_filters, width_mult)
        out = round_filters(stage.output_filters, width_mult)
        for i in range(round_repeats(stage.num_repeat, depth_mult)):
            staged.append((stage, inp if i == 0 else out, out, stage.stride if i == 0 else 1, i == 0))
    size = math.ceil(REFERENCE_IMAGE_SIZE / 2)
    specs = []
    for idx, (stage, inp, out, stride, first_of_stage) in enumerate(staged):
        specs.append(
            BlockSpec(
                kernel_size=stage.kernel_size,
                stride=stride,
                expand_ratio=stage.expand_ratio,
                input_filters=inp,
                output_filters=out,
                se_filters=max(1, int(inp * stage.se_ratio)),
                reference_size=size,
                drop_connect_rate=drop_connect_rate * idx / len(staged),
                # The reference's first block of a stage keeps its stride as a list, so its
                # `stride == 1` test fails and it never has the residual.
                has_skip=(not first_of_stage) and inp == out,
            )
        )
        size = math.ceil(size / stride)
    return specs


class MBConvBlock(nn.Module):
    """Mobile inverted bottleneck with squeeze-excitation. (N, H, W, in) -> (N, H/stride, W/stride, out)."""

    spec: BlockSpec
    batch_norm: bool = False

    @nn.compact
    def __call__(self, x: jax.Array, train: bool = False) -> jax.Array:
        s = self.spec
        inputs = x
        expanded = s.input_filters * s.expand_ratio
        if s.expand_ratio != 1:
            x = Conv2d(expanded, 1, name="expand_conv")(x)
            x = _normed(_norm(expanded, self.batch_norm, "bn0"), x, train, silu=True)
        pad = _pad2d(s.kernel_size, s.stride, s.reference_size)
        x = DepthwiseConv2d(s.kernel_size, s.stride, pad, name="depthwise_conv")(x)
        x = _normed(_norm(expanded, self.batch_norm, "bn1"), x, train, silu=True)
        squeezed = jnp.mean(x, axis=(1, 2), keepdims=True)
        squeezed = nn.silu(Conv2d(s.se_filters, 1, use_bias=True, name="se_reduce")(squeezed))
        squeezed = Conv2d(expanded, 1, use_bias=True, name="se_expand")(squeezed)
        x = jax.nn.sigmoid(squeezed) * x
        x = Conv2d(s.output_filters, 1, name="project_conv")(x)
        x = _normed(_norm(s.output_filters, self.batch_norm, "bn2"), x, train)
        if s.has_skip:
            if train and s.drop_connect_rate > 0:
                keep = 1.0 - s.drop_connect_rate
                u = jax.random.uniform(self.make_rng("dropout"), (x.shape[0], 1, 1, 1), x.dtype)
                x = x / keep * jnp.floor(keep + u)
            x = x + inputs
        return x


class EfficientNet(nn.Module):
    """EfficientNet feature extractor + average pool (+ dropout in training). (N, H, W, C) -> (N, head width).

    The stem and every block's output are sown into the `intermediates` collection (`stem`, `block_NN`) for
    debugging a port against the reference's activations.
    """

    width_mult: float = 1.0
    depth_mult: float = 1.0
    dropout_rate: float = 0.2
    drop_connect_rate: float = 0.2
    batch_norm: bool = False  # False: NoMaD's GroupNorm; True: the reference's BatchNorm (ViNT)

    def setup(self):
        stem = round_filters(32, self.width_mult)
        self.conv_stem = Conv2d(stem, 3, 2, _pad2d(3, 2, REFERENCE_IMAGE_SIZE))
        self.bn0 = _norm(stem, self.batch_norm)
        specs = block_specs(self.width_mult, self.depth_mult, self.drop_connect_rate)
        self.blocks = [MBConvBlock(spec, self.batch_norm) for spec in specs]
        head = round_filters(1280, self.width_mult)
        self.conv_head = Conv2d(head, 1)
        self.bn1 = _norm(head, self.batch_norm)
        self.dropout = nn.Dropout(self.dropout_rate)

    def extract_features(self, x: jax.Array, train: bool = False) -> jax.Array:
        """(N, H, W, C) -> (N, H', W', head width), after the head's norm and swish."""
        x = _normed(self.bn0, self.conv_stem(x), train, silu=True)
        self.sow("intermediates", "stem", x)
        for i, block in enumerate(self.blocks):
            x = block(x, train)
            self.sow("intermediates", f"block_{i:02d}", x)
        return _normed(self.bn1, self.conv_head(x), train, silu=True)

    def __call__(self, x: jax.Array, train: bool = False) -> jax.Array:
        pooled = jnp.mean(self.extract_features(x, train), axis=(1, 2))
        return self.dropout(pooled, deterministic=not train)

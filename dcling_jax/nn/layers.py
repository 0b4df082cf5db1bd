"""Parameter-holding layers over `nn.ops`: 2-D / depthwise / 1-D convolutions, GroupNorm and BatchNorm.

Parameters use Flax's layouts: conv kernels (kh, kw, in, out), depthwise kernels (kh, kw, 1, C), 1-D kernels
(k, in, out), norm `scale` and `bias` (C,) (BatchNorm's running `mean` and `var` in `batch_stats`). Every
convolution goes through `nn.ops`, where the CPU fast path is chosen.
"""

from __future__ import annotations

from collections.abc import Callable

import flax.linen as nn
import jax
import jax.numpy as jnp

from dcling_jax.nn import ops

Initializer = Callable[..., jax.Array]
DEFAULT_KERNEL_INIT = nn.initializers.lecun_normal()


class Conv2d(nn.Module):
    """k x k convolution with explicit padding. (N, H, W, Cin) -> (N, H', W', features)."""

    features: int
    kernel_size: int
    stride: int = 1
    padding: ops.Padding = ((0, 0), (0, 0))
    use_bias: bool = False
    kernel_init: Initializer = DEFAULT_KERNEL_INIT

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        k = self.kernel_size
        kernel = self.param("kernel", self.kernel_init, (k, k, x.shape[-1], self.features))
        if k == 1 and self.stride == 1:
            y = ops.pointwise(x, kernel[0, 0])
        else:
            y = ops.conv2d(x, kernel, self.stride, self.padding)
        if self.use_bias:
            y = y + self.param("bias", nn.initializers.zeros, (self.features,))
        return y


class DepthwiseConv2d(nn.Module):
    """Depthwise k x k convolution, no bias. (N, H, W, C) -> (N, H', W', C)."""

    kernel_size: int
    stride: int = 1
    padding: ops.Padding = ((0, 0), (0, 0))

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        k = self.kernel_size
        kernel = self.param("kernel", DEFAULT_KERNEL_INIT, (k, k, 1, x.shape[-1]))
        return ops.depthwise_conv2d(x, kernel, self.stride, self.padding)


class Conv1d(nn.Module):
    """1-D convolution with bias. (N, L, Cin) -> (N, L', features)."""

    features: int
    kernel_size: int
    stride: int = 1
    padding: tuple[int, int] = (0, 0)

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        kernel = self.param(
            "kernel", DEFAULT_KERNEL_INIT, (self.kernel_size, x.shape[-1], self.features)
        )
        bias = self.param("bias", nn.initializers.zeros, (self.features,))
        if self.kernel_size == 1 and self.stride == 1:
            return ops.pointwise(x, kernel[0]) + bias
        return ops.conv1d(x, kernel, self.stride, self.padding) + bias


class ConvTranspose1d(nn.Module):
    """PyTorch-style ConvTranspose1d with bias. (N, L, C) -> (N, (L-1)*stride - 2*padding + k, features).

    The kernel is stored (k, Cin, Cout) flipped along k relative to PyTorch's (Cin, Cout, k).
    """

    features: int
    kernel_size: int
    stride: int
    padding: int

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        kernel = self.param(
            "kernel", DEFAULT_KERNEL_INIT, (self.kernel_size, x.shape[-1], self.features)
        )
        bias = self.param("bias", nn.initializers.zeros, (self.features,))
        return ops.conv_transpose1d(x, kernel, self.stride, self.padding) + bias


class GroupNorm(nn.Module):
    """torch.nn.GroupNorm over the last axis: contiguous channel groups, affine, two-pass variance; `silu=True`
    applies SiLU to the result in the same kernel (`ops.group_norm_silu`)."""

    num_groups: int
    epsilon: float = 1e-5

    @nn.compact
    def __call__(self, x: jax.Array, silu: bool = False) -> jax.Array:
        c = x.shape[-1]
        scale = self.param("scale", nn.initializers.ones, (c,))
        bias = self.param("bias", nn.initializers.zeros, (c,))
        norm = ops.group_norm_silu if silu else ops.group_norm
        return norm(x, scale, bias, self.num_groups, self.epsilon)


class BatchNorm(nn.Module):
    """torch.nn.BatchNorm2d over the last axis (ViNT's EfficientNet, GNM's MobileNetV2). Running statistics in the
    `batch_stats` collection (`mean`, `var`). `train=False` normalises with them; `train=True` with the batch's
    mean and biased variance, and moves the running statistics towards the batch mean and the *unbiased*
    variance by `momentum` (torch's convention: the weight of the new statistic)."""

    epsilon: float
    momentum: float

    @nn.compact
    def __call__(self, x: jax.Array, train: bool) -> jax.Array:
        c = x.shape[-1]
        scale = self.param("scale", nn.initializers.ones, (c,))
        bias = self.param("bias", nn.initializers.zeros, (c,))
        mean = self.variable("batch_stats", "mean", jnp.zeros, (c,), jnp.float32)
        var = self.variable("batch_stats", "var", jnp.ones, (c,), jnp.float32)
        if train:
            axes = tuple(range(x.ndim - 1))
            m = jnp.mean(x, axes)
            v = jnp.mean(jnp.square(x - m), axes)
            if not self.is_initializing():
                count = x.size // c
                mean.value = (1 - self.momentum) * mean.value + self.momentum * m
                var.value = (1 - self.momentum) * var.value + self.momentum * v * count / (count - 1)
        else:
            m, v = mean.value, var.value
        return (x - m) * (jax.lax.rsqrt(v + self.epsilon) * scale) + bias


def mish(x: jax.Array) -> jax.Array:
    """x * tanh(softplus(x)), as torch.nn.Mish."""
    return x * jnp.tanh(jax.nn.softplus(x))

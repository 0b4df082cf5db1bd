"""The convolution and normalisation primitives every network in `nn/` calls.

This is the one place where the implementation is chosen per backend: accelerators use XLA's own
convolutions; the CPU backend may route the same calls to hand-written kernels with custom VJPs
(`nn/cpu_kernels.py`), because XLA's CPU depthwise convolution is far slower than it needs to be.
Every function here has the same value and gradients whichever implementation runs.

The choice is made at trace time by `_use_cpu_kernels`: the CPU kernels run when JAX's default backend
is the CPU, unless the environment variable DCLING_REFERENCE_KERNELS=1 is set or the code runs inside
`reference_kernels()`. A function jitted under one choice keeps it for the shapes it was traced with.

Layouts: images NHWC, sequences NLC; 2-D kernels (kh, kw, in, out), depthwise kernels (kh, kw, 1, C),
1-D kernels (k, in, out). Padding is always explicit ((before, after) per spatial axis).
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator

import jax
import jax.numpy as jnp
from jax import lax

from dcling_jax.nn import cpu_kernels

Padding = tuple[tuple[int, int], ...]

_force_reference = os.environ.get("DCLING_REFERENCE_KERNELS", "0") == "1"


@contextlib.contextmanager
def reference_kernels() -> Iterator[None]:
    """Trace with XLA's own convolutions and norms on every backend inside this block (tests, benchmarks)."""
    global _force_reference
    previous, _force_reference = _force_reference, True
    try:
        yield
    finally:
        _force_reference = previous


def _use_cpu_kernels() -> bool:
    """The single backend switch: hand-written kernels on the CPU backend, `lax` everywhere else."""
    return not _force_reference and jax.default_backend() == "cpu"


def conv2d(x: jax.Array, kernel: jax.Array, stride: int, padding: Padding) -> jax.Array:
    """Dense 2-D convolution. x (N, H, W, Cin), kernel (kh, kw, Cin, Cout) -> (N, H', W', Cout)."""
    if _use_cpu_kernels():
        kh, kw, cin, cout = kernel.shape
        patches = cpu_kernels.conv2d_patches(x, (kh, kw), stride, tuple(map(tuple, padding)))
        return pointwise(patches, kernel.reshape(kh * kw * cin, cout))
    return lax.conv_general_dilated(
        x, kernel, (stride, stride), padding, dimension_numbers=("NHWC", "HWIO", "NHWC")
    )


def depthwise_conv2d(x: jax.Array, kernel: jax.Array, stride: int, padding: Padding) -> jax.Array:
    """Depthwise 2-D convolution. x (N, H, W, C), kernel (kh, kw, 1, C) -> (N, H', W', C)."""
    if _use_cpu_kernels():
        return cpu_kernels.depthwise_conv2d(x, kernel, stride, tuple(map(tuple, padding)))
    return lax.conv_general_dilated(
        x,
        kernel,
        (stride, stride),
        padding,
        dimension_numbers=("NHWC", "HWIO", "NHWC"),
        feature_group_count=x.shape[-1],
    )


def pointwise(x: jax.Array, kernel: jax.Array) -> jax.Array:
    """1x1 convolution / dense layer on the last axis. x (..., Cin), kernel (Cin, Cout) -> (..., Cout)."""
    # A 2-D matrix product: with the leading axes kept, XLA's CPU backend transposes the output
    # gradient in memory to form the kernel gradient.
    flat = x.reshape(-1, x.shape[-1]) @ kernel
    return flat.reshape(*x.shape[:-1], kernel.shape[-1])


def conv1d(x: jax.Array, kernel: jax.Array, stride: int, padding: tuple[int, int]) -> jax.Array:
    """1-D convolution. x (N, L, Cin), kernel (k, Cin, Cout) -> (N, L', Cout)."""
    if _use_cpu_kernels():
        return _conv1d_as_matmul(x, kernel, stride, padding)
    return lax.conv_general_dilated(
        x, kernel, (stride,), (padding,), dimension_numbers=("NWC", "WIO", "NWC")
    )


def _conv1d_as_matmul(x: jax.Array, kernel: jax.Array, stride: int, padding: tuple[int, int]) -> jax.Array:
    """The same convolution as k shifted (strided) slices concatenated on channels and one matrix product.

    XLA's CPU convolution is 10-20x slower than this on the U-Net's short sequences (length 2-8).
    """
    k, cin, cout = kernel.shape
    x = jnp.pad(x, ((0, 0), padding, (0, 0)))
    out_len = (x.shape[1] - k) // stride + 1
    taps = [lax.slice_in_dim(x, i, i + (out_len - 1) * stride + 1, stride, axis=1) for i in range(k)]
    return pointwise(jnp.concatenate(taps, axis=-1), kernel.reshape(k * cin, cout))


def conv_transpose1d(x: jax.Array, kernel: jax.Array, stride: int, padding: int) -> jax.Array:
    """Transposed 1-D convolution as PyTorch's ConvTranspose1d computes it.

    x (N, L, Cin); kernel (k, Cin, Cout) already flipped along k (the converter stores it so), which
    makes this an input-dilated convolution with padding k - 1 - padding on both sides:
    output length (L - 1) * stride - 2 * padding + k.
    """
    k = kernel.shape[0]
    pad = k - 1 - padding
    if _use_cpu_kernels():
        n, length, c = x.shape
        dilated = jnp.concatenate([x[:, :, None], jnp.zeros((n, length, stride - 1, c), x.dtype)], axis=2)
        dilated = dilated.reshape(n, length * stride, c)[:, : (length - 1) * stride + 1]
        return _conv1d_as_matmul(dilated, kernel, 1, (pad, pad))
    return lax.conv_general_dilated(
        x,
        kernel,
        (1,),
        ((pad, pad),),
        lhs_dilation=(stride,),
        dimension_numbers=("NWC", "WIO", "NWC"),
    )


def group_norm(
    x: jax.Array, scale: jax.Array, bias: jax.Array, num_groups: int, eps: float
) -> jax.Array:
    """GroupNorm over the last (channel) axis and every spatial axis, as torch.nn.GroupNorm.

    x (N, ..., C) with contiguous channel groups; statistics in two passes (mean, then the mean of
    squared deviations) as torch computes them.
    """
    if _use_cpu_kernels():
        return cpu_kernels.group_norm(x, scale, bias, num_groups, eps)
    n, c = x.shape[0], x.shape[-1]
    g = x.reshape(n, -1, num_groups, c // num_groups)
    mean = jnp.mean(g, axis=(1, 3), keepdims=True)
    var = jnp.mean(jnp.square(g - mean), axis=(1, 3), keepdims=True)
    y = ((g - mean) * lax.rsqrt(var + eps)).reshape(x.shape)
    return y * scale + bias


def group_norm_silu(
    x: jax.Array, scale: jax.Array, bias: jax.Array, num_groups: int, eps: float
) -> jax.Array:
    """silu(group_norm(x, ...)); on the CPU one kernel that keeps only the norm's input for the gradients."""
    if _use_cpu_kernels():
        return cpu_kernels.group_norm_silu(x, scale, bias, num_groups, eps)
    return jax.nn.silu(group_norm(x, scale, bias, num_groups, eps))

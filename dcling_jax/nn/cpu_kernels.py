"""Convolution and normalisation kernels for XLA's CPU backend, each with a hand-written VJP (the stems' windows
for a dense convolution as a matrix product keep plain autodiff).

XLA's CPU depthwise convolution runs as a naive grouped convolution, and the gradients it derives for
shifted-slice code and for GroupNorm are chains of pads and scattered reductions. The kernels here
express the same arithmetic as fused elementwise sums of shifted slices and contiguous reductions,
which XLA's CPU fusions run at memory speed. `nn/ops.py` decides when they are used; each one has the
value and gradients of its `lax` counterpart up to float32 rounding (tests/nn/test_cpu_kernels.py).

Layouts: images (N, H, W, C); depthwise kernels (kh, kw, 1, C); padding ((top, bottom), (left, right)),
explicit, non-negative and possibly asymmetric; GroupNorm inputs (N, ..., C) with contiguous channel
groups, as torch.nn.GroupNorm.
"""

from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp
from jax import lax

Padding2D = tuple[tuple[int, int], tuple[int, int]]
MAX_INTERLEAVED_TAPS = 4  # taps a phase up to which a strided depthwise input gradient stacks its phases


def _window(xp: jax.Array, i: int, j: int, stride: int, out_h: int, out_w: int) -> jax.Array:
    """xp[:, i + stride*a, j + stride*b, :] for a < out_h, b < out_w."""
    n, _, _, c = xp.shape
    end = (n, i + stride * (out_h - 1) + 1, j + stride * (out_w - 1) + 1, c)
    return lax.slice(xp, (0, i, j, 0), end, (1, stride, stride, 1))


def _pad_hw(x: jax.Array, padding: Padding2D) -> jax.Array:
    return jnp.pad(x, ((0, 0), tuple(padding[0]), tuple(padding[1]), (0, 0)))


def _output_hw(padded_hw: tuple[int, int], kernel_hw: tuple[int, int], stride: int) -> tuple[int, int]:
    return tuple((p - k) // stride + 1 for p, k in zip(padded_hw, kernel_hw))


def conv2d_patches(x: jax.Array, kernel_hw: tuple[int, int], stride: int, padding: Padding2D) -> jax.Array:
    """The kh * kw strided windows of a dense convolution concatenated on channels: (N, H', W', kh * kw * Cin),
    which times the kernel reshaped to (kh * kw * Cin, Cout) is the convolution (`ops.conv2d`; plain autodiff).

    The dense k x k convolutions here are the networks' stems (3 to 21 input channels): XLA's CPU convolution
    computes their kernel gradient, a reduction over every output pixel into k * k * Cin * Cout numbers, at a
    small fraction of the speed of the same sum as one matrix product.
    """
    kh, kw = kernel_hw
    xp = _pad_hw(x, padding)
    out_h, out_w = _output_hw(xp.shape[1:3], kernel_hw, stride)
    return jnp.concatenate([_window(xp, i, j, stride, out_h, out_w) for i in range(kh) for j in range(kw)], axis=-1)


def _depthwise_forward(x, kernel, stride, padding):
    kh, kw = kernel.shape[:2]
    if min(min(padding[0]), min(padding[1])) < 0 or stride < 1:
        raise ValueError(
            f"depthwise_conv2d: padding {padding} and stride {stride} must be non-negative and positive; "
            "crop the input instead of padding it negatively"
        )
    if x.shape[1] + sum(padding[0]) < kh or x.shape[2] + sum(padding[1]) < kw:
        raise ValueError(f"depthwise_conv2d: kernel {kh}x{kw} is larger than the padded input {x.shape}")
    xp = _pad_hw(x, padding)
    out_h, out_w = _output_hw(xp.shape[1:3], (kh, kw), stride)
    w = kernel[:, :, 0, :]
    taps = [_window(xp, i, j, stride, out_h, out_w) * w[i, j] for i in range(kh) for j in range(kw)]
    return sum(taps[1:], taps[0])


def _depthwise_input_grad(dy, kernel, stride, padding, in_hw):
    """The transposed depthwise convolution, one stride-1 shifted sum per stride phase.

    Row a = stride*m + r of the padded input receives dy[m - t] * kernel[r + stride*t] for every t, so
    each phase (r, q) is a stride-1 correlation of dy with the sub-kernel kernel[r::s, q::s]; the
    phases are interleaved back and the padding is cropped. Interleaved by stacking, XLA fuses the phases'
    sums and the interleaving into the gradient's consumer (the norm's backward); with more than
    MAX_INTERLEAVED_TAPS taps a phase, that loop no longer vectorises, so those phases are written into
    their strided places one after the other (BENCHMARKS.md, issue 16: EfficientNet's 5x5 stride-2 blocks).
    """
    kh, kw = kernel.shape[:2]
    n, out_h, out_w, c = dy.shape
    (top, bottom), (left, right) = padding
    padded_h, padded_w = in_hw[0] + top + bottom, in_hw[1] + left + right
    rows, cols = -(-padded_h // stride), -(-padded_w // stride)
    taps_h, taps_w = -(-kh // stride), -(-kw // stride)
    dyp = jnp.pad(
        dy, ((0, 0), (taps_h - 1, rows - out_h), (taps_w - 1, cols - out_w), (0, 0))
    )
    w = kernel[:, :, 0, :]
    phases = []
    for r in range(stride):
        phase_row = []
        for q in range(stride):
            terms = [
                _window(dyp, taps_h - 1 - t, taps_w - 1 - u, 1, rows, cols) * w[r + stride * t, q + stride * u]
                for t in range(len(range(r, kh, stride)))
                for u in range(len(range(q, kw, stride)))
            ]
            phase_row.append(sum(terms[1:], terms[0]) if terms else jnp.zeros((n, rows, cols, c), dy.dtype))
        phases.append(phase_row)
    if stride == 1:
        dxp = phases[0][0]
    else:  # (n, rows, stride, cols, stride, c), then the phases' rows and columns interleaved
        if taps_h * taps_w > MAX_INTERLEAVED_TAPS:
            dxp = jnp.zeros((n, rows, stride, cols, stride, c), dy.dtype)
            for r in range(stride):
                for q in range(stride):
                    dxp = dxp.at[:, :, r, :, q, :].set(phases[r][q])
        else:
            dxp = jnp.stack([jnp.stack(row, axis=3) for row in phases], axis=2)
        dxp = dxp.reshape(n, rows * stride, cols * stride, c)
    return dxp[:, top : top + in_hw[0], left : left + in_hw[1]]


def _depthwise_kernel_grad(x, dy, kernel_hw, stride, padding):
    """dkernel[i, j, 0, c] = sum over n, a, b of dy[n, a, b, c] * xp[n, i + s*a, j + s*b, c].

    All k*k products go into one variadic reduction over (a, b), so each image's slice of dy and x
    is read once while it is in cache; the (N, C) partial sums are then added over the batch.
    """
    kh, kw = kernel_hw
    xp = _pad_hw(x, padding)
    out_h, out_w = dy.shape[1:3]
    products = [dy * _window(xp, i, j, stride, out_h, out_w) for i in range(kh) for j in range(kw)]
    zeros = [jnp.zeros((), dy.dtype)] * len(products)
    per_image = lax.reduce(products, zeros, lambda a, b: [u + v for u, v in zip(a, b)], (1, 2))
    return jnp.sum(jnp.stack(per_image), axis=1).reshape(kh, kw, 1, -1)


@partial(jax.custom_vjp, nondiff_argnums=(2, 3))
def depthwise_conv2d(x: jax.Array, kernel: jax.Array, stride: int, padding: Padding2D) -> jax.Array:
    """Depthwise 2-D convolution. x (N, H, W, C), kernel (kh, kw, 1, C) -> (N, H', W', C)."""
    return _depthwise_forward(x, kernel, stride, padding)


def _depthwise_fwd(x, kernel, stride, padding):
    return _depthwise_forward(x, kernel, stride, padding), (x, kernel)


def _depthwise_bwd(stride, padding, residuals, dy):
    x, kernel = residuals
    dx = _depthwise_input_grad(dy, kernel, stride, padding, x.shape[1:3])
    dkernel = _depthwise_kernel_grad(x, dy, kernel.shape[:2], stride, padding)
    return dx, dkernel


depthwise_conv2d.defvjp(_depthwise_fwd, _depthwise_bwd)


def _per_group(per_channel: jax.Array, num_groups: int) -> jax.Array:
    """(N, C) channel sums -> (N, C) sums over each channel's group, broadcast back to its channels."""
    n, c = per_channel.shape
    group_sums = jnp.sum(per_channel.reshape(n, num_groups, c // num_groups), axis=2)
    return jnp.repeat(group_sums, c // num_groups, axis=1)


def _group_stats(x3, num_groups, eps):
    """Per-channel (N, C) copies of each group's mean and 1/sqrt(var + eps); x3 is (N, S, C)."""
    count = x3.shape[1] * (x3.shape[2] // num_groups)
    mean = _per_group(jnp.sum(x3, axis=1), num_groups) / count
    var = _per_group(jnp.sum(jnp.square(x3 - mean[:, None]), axis=1), num_groups) / count
    return mean, lax.rsqrt(var + eps)


def _normalize(x3, scale, bias, mean, rstd):
    return (x3 - mean[:, None]) * (rstd * scale)[:, None] + bias


def _group_norm_grads(x3, scale, mean, rstd, dy3, num_groups):
    """GroupNorm's gradients from its input x3 (N, S, C) and the output's dy3 -> (dx3, dscale, dbias):
    dx = rstd * (scale*dy - mean_g(scale*dy) - xhat * mean_g(scale*dy*xhat)), xhat = (x - mean)*rstd."""
    centred = x3 - mean[:, None]
    sum_dy = jnp.sum(dy3, axis=1)
    sum_dy_xhat = jnp.sum(dy3 * centred, axis=1) * rstd
    count = x3.shape[1] * (x3.shape[2] // num_groups)
    mean_g_dy = _per_group(sum_dy * scale, num_groups) / count
    mean_g_dy_xhat = _per_group(sum_dy_xhat * scale, num_groups) / count
    dx3 = (
        dy3 * (rstd * scale)[:, None]
        - (rstd * mean_g_dy)[:, None]
        - centred * (jnp.square(rstd) * mean_g_dy_xhat)[:, None]
    )
    return dx3, jnp.sum(sum_dy_xhat, axis=0), jnp.sum(sum_dy, axis=0)


@partial(jax.custom_vjp, nondiff_argnums=(3, 4))
def group_norm(x: jax.Array, scale: jax.Array, bias: jax.Array, num_groups: int, eps: float) -> jax.Array:
    """GroupNorm of x (N, ..., C) over each sample's contiguous channel groups; scale, bias (C,)."""
    return _group_norm_fwd(x, scale, bias, num_groups, eps)[0]


def _group_norm_fwd(x, scale, bias, num_groups, eps):
    x3 = x.reshape(x.shape[0], -1, x.shape[-1])
    mean, rstd = _group_stats(x3, num_groups, eps)
    return _normalize(x3, scale, bias, mean, rstd).reshape(x.shape), (x, scale, mean, rstd)


def _group_norm_bwd(num_groups, eps, residuals, dy):
    x, scale, mean, rstd = residuals
    x3 = x.reshape(x.shape[0], -1, x.shape[-1])
    dx3, dscale, dbias = _group_norm_grads(x3, scale, mean, rstd, dy.reshape(x3.shape), num_groups)
    return dx3.reshape(x.shape), dscale, dbias


group_norm.defvjp(_group_norm_fwd, _group_norm_bwd)


@partial(jax.custom_vjp, nondiff_argnums=(3, 4))
def group_norm_silu(x: jax.Array, scale: jax.Array, bias: jax.Array, num_groups: int, eps: float) -> jax.Array:
    """silu(group_norm(x, ...)), keeping only GroupNorm's input for the gradients: the normalised values are
    recomputed in the backward pass instead of held from the forward (one activation-sized tensor less per
    call; EfficientNet's activations). The recomputation reads its inputs through an optimisation barrier:
    without it XLA merges it with the forward's identical computation and keeps that alive instead (nomad_ft's
    train step: 3.15 GiB of temporaries with the barrier, 3.51 without; BENCHMARKS.md)."""
    return _group_norm_silu_fwd(x, scale, bias, num_groups, eps)[0]


def _group_norm_silu_fwd(x, scale, bias, num_groups, eps):
    y, (_, _, mean, rstd) = _group_norm_fwd(x, scale, bias, num_groups, eps)
    return jax.nn.silu(y), (x, scale, bias, mean, rstd)


def _group_norm_silu_bwd(num_groups, eps, residuals, dout):
    x, scale, bias, mean, rstd = lax.optimization_barrier(residuals)
    x3 = x.reshape(x.shape[0], -1, x.shape[-1])
    y = _normalize(x3, scale, bias, mean, rstd)
    sig = jax.nn.sigmoid(y)
    dy3 = dout.reshape(x3.shape) * sig * (1 + y * (1 - sig))
    dx3, dscale, dbias = _group_norm_grads(x3, scale, mean, rstd, dy3, num_groups)
    return dx3.reshape(x.shape), dscale, dbias


group_norm_silu.defvjp(_group_norm_silu_fwd, _group_norm_silu_bwd)

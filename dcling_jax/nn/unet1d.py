"""ConditionalUnet1D as diffusion_policy builds it for NoMaD (FiLM bias only, no local conditioning).

Shapes: sample (B, T, input_dim) noisy actions (T = 8 waypoints for NoMaD), timestep () or (B,) integer
diffusion steps in [0, num_timesteps), global_cond (B, global_cond_dim) -> noise prediction (B, T, input_dim).

Structure (reference quirks kept): the step embedding is sinusoidal with the divisor half - 1 and all sines
before all cosines; Downsample1d is a stride-2 k3 conv with padding 1; every up level upsamples with a
ConvTranspose1d(k=4, stride=2, padding=1), including the last; the level-0 skip is pushed but never used.

Residual blocks are numbered in execution order: down path (2 per level), then the 2 mid blocks, then the up
path (2 per level); 12 for NoMaD's three levels. A caller may add `block_residuals[l]` to the output of block l
(D-CLING's zero-initialised control path) and may ask for every block's output (`return_block_outputs`).
With no residuals the computation is exactly the reference's.
"""

from __future__ import annotations

from collections.abc import Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp

from dcling_jax.nn.layers import DEFAULT_KERNEL_INIT, Conv1d, ConvTranspose1d, GroupNorm, mish


def sinusoidal_step_embedding(timestep: jax.Array, dim: int) -> jax.Array:
    """(B,) steps -> (B, dim) [sin(t f), cos(t f)] with f_j = exp(-j ln(10000) / (dim/2 - 1))."""
    half = dim // 2
    freqs = jnp.exp(jnp.arange(half, dtype=jnp.float32) * -(jnp.log(10000.0) / (half - 1)))
    angles = timestep.astype(jnp.float32)[:, None] * freqs[None, :]
    return jnp.concatenate([jnp.sin(angles), jnp.cos(angles)], axis=-1)


class Conv1dBlock(nn.Module):
    """Conv1d(k, padding k//2) -> GroupNorm -> Mish. (B, L, Cin) -> (B, L, features)."""

    features: int
    kernel_size: int = 3
    n_groups: int = 8

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        pad = self.kernel_size // 2
        x = Conv1d(self.features, self.kernel_size, padding=(pad, pad), name="block_0")(x)
        return mish(GroupNorm(self.n_groups, name="block_1")(x))


class FiLMBias(nn.Module):
    """The reference's cond_encoder (Mish, then Linear on [step embedding, global condition]) with its kernel
    applied to the two parts separately: step_table (num_timesteps, ds) the step embedding of every timestep,
    timestep (1 or B,) int, global_cond (B, dg) -> (1 or B, features) + (B, features).

    The parameters of `nn.Dense(features)` on the concatenation (the reference's checkpoints load unchanged) and
    its value up to float32 rounding. Apart, neither part depends on the noisy sample, so under the sampler's
    `lax.scan` XLA computes both once instead of at every step: the global part for the batch, the step part for
    the whole table, of which each step takes its row (BENCHMARKS.md, "The step table")."""

    features: int

    @nn.compact
    def __call__(self, step_table: jax.Array, timestep: jax.Array, global_cond: jax.Array) -> jax.Array:
        ds = step_table.shape[-1]
        kernel = self.param("kernel", DEFAULT_KERNEL_INIT, (ds + global_cond.shape[-1], self.features))
        bias = self.param("bias", nn.initializers.zeros, (self.features,))
        return (mish(step_table) @ kernel[:ds])[timestep] + (mish(global_cond) @ kernel[ds:] + bias)


class ConditionalResidualBlock1D(nn.Module):
    """Two Conv1dBlocks with a FiLM bias from the condition between them, plus a residual path."""

    features: int
    kernel_size: int = 3
    n_groups: int = 8

    @nn.compact
    def __call__(self, x: jax.Array, step_table: jax.Array, timestep: jax.Array, global_cond: jax.Array) -> jax.Array:
        h = Conv1dBlock(self.features, self.kernel_size, self.n_groups, name="blocks_0")(x)
        h = h + FiLMBias(self.features, name="cond_encoder_1")(step_table, timestep, global_cond)[:, None, :]
        h = Conv1dBlock(self.features, self.kernel_size, self.n_groups, name="blocks_1")(h)
        if x.shape[-1] != self.features:
            x = Conv1d(self.features, 1, name="residual_conv")(x)
        return h + x


class Downsample1d(nn.Module):
    """Conv1d(C, C, k=3, stride=2, padding=1). (B, L, C) -> (B, ceil(L/2), C)."""

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        return Conv1d(x.shape[-1], 3, stride=2, padding=(1, 1), name="conv")(x)


class Upsample1d(nn.Module):
    """ConvTranspose1d(C, C, k=4, stride=2, padding=1). (B, L, C) -> (B, 2L, C)."""

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        return ConvTranspose1d(x.shape[-1], 4, stride=2, padding=1, name="conv")(x)


def block_widths(down_dims: Sequence[int]) -> list[int]:
    """Output channels of every residual block, in execution order (down, mid, up)."""
    down = [d for d in down_dims for _ in range(2)]
    mid = [down_dims[-1]] * 2
    up = [d for d in reversed(down_dims[:-1]) for _ in range(2)]
    return down + mid + up


class ConditionalUnet1D(nn.Module):
    """The diffusion head: predicts the noise in a noisy action sequence.

    The step encoder runs on every timestep of the schedule at once (a table of num_timesteps rows, which the
    residual blocks index by `timestep`; the reference's per-row values up to float32 rounding)."""

    input_dim: int = 2
    down_dims: Sequence[int] = (64, 128, 256)
    diffusion_step_embed_dim: int = 256
    kernel_size: int = 3
    n_groups: int = 8
    num_timesteps: int = 10

    @nn.compact
    def __call__(
        self,
        sample: jax.Array,
        timestep: jax.Array,
        global_cond: jax.Array,
        block_residuals: Sequence[jax.Array] | None = None,
        return_block_outputs: bool = False,
    ):
        batch = sample.shape[0]
        timestep = jnp.asarray(timestep).reshape(-1)  # a scalar step: one row of step terms for the batch
        table = sinusoidal_step_embedding(jnp.arange(self.num_timesteps), self.diffusion_step_embed_dim)
        table = nn.Dense(self.diffusion_step_embed_dim * 4, name="diffusion_step_encoder_1")(table)
        table = nn.Dense(self.diffusion_step_embed_dim, name="diffusion_step_encoder_3")(mish(table))
        self.sow("intermediates", "time_emb", jnp.broadcast_to(table[timestep], (batch, table.shape[-1])))

        outputs = []

        def residual_block(name: str, features: int, x: jax.Array) -> jax.Array:
            block = ConditionalResidualBlock1D(features, self.kernel_size, self.n_groups, name=name)
            x = block(x, table, timestep, global_cond)
            outputs.append(x)
            if block_residuals is not None:
                x = x + block_residuals[len(outputs) - 1]
            return x

        x = sample
        skips = []
        levels = len(self.down_dims)
        for i, dim in enumerate(self.down_dims):
            x = residual_block(f"down_modules_{i}_0", dim, x)
            x = residual_block(f"down_modules_{i}_1", dim, x)
            skips.append(x)
            if i < levels - 1:
                x = Downsample1d(name=f"down_modules_{i}_2")(x)
        x = residual_block("mid_modules_0", self.down_dims[-1], x)
        x = residual_block("mid_modules_1", self.down_dims[-1], x)
        for i, dim in enumerate(reversed(self.down_dims[:-1])):
            x = jnp.concatenate([x, skips.pop()], axis=-1)
            x = residual_block(f"up_modules_{i}_0", dim, x)
            x = residual_block(f"up_modules_{i}_1", dim, x)
            x = Upsample1d(name=f"up_modules_{i}_2")(x)
        x = Conv1dBlock(self.down_dims[0], self.kernel_size, self.n_groups, name="final_conv_0")(x)
        x = Conv1d(self.input_dim, 1, name="final_conv_1")(x)
        if return_block_outputs:
            return x, outputs
        return x

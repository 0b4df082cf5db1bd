"""DDPM noise schedule, forward noising, one reverse step and the jitted sampler.

This is the scheduler the public NoMaD code trains and deploys with (diffusers 0.11.1 `DDPMScheduler` with
`num_train_timesteps=10, beta_schedule='squaredcos_cap_v2', clip_sample=True, prediction_type='epsilon'` and the
default `variance_type='fixed_small'`), written as pure functions of a `DDPMSchedule` pytree.

Shapes: a sample `x` is any float32 array, in NoMaD (B, 8, 2) normalised action deltas in [-1, 1]; a timestep `t`
is an int32 in [0, T). Sampling runs the T reverse steps t = T-1, ..., 0 inside one `lax.scan`; the noise it
injects is passed in explicitly (`step_noises[i]` is used at step i, timestep `timesteps[i]`; the t = 0 step adds
none), or drawn from a key by `sampling_noise`.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

DenoiseFn = Callable[[jax.Array, jax.Array], jax.Array]
"""denoise_fn(x (B, ...), t int32 scalar) -> predicted noise epsilon, same shape as x."""

MAX_BETA = 0.999
CLIP_SAMPLE = 1.0
MIN_VARIANCE = 1e-20


class DDPMSchedule(NamedTuple):
    """The schedule arrays, all of shape (T,): betas, alphas = 1 - betas and alphas_cumprod (float32), and the
    inference timesteps [T-1, ..., 0] (int32)."""

    betas: jax.Array
    alphas: jax.Array
    alphas_cumprod: jax.Array
    timesteps: jax.Array

    @property
    def num_train_timesteps(self) -> int:
        return self.betas.shape[0]


def _alpha_bar(s: float) -> float:
    return math.cos((s + 0.008) / 1.008 * math.pi / 2) ** 2


def ddpm_schedule(num_train_timesteps: int = 10) -> DDPMSchedule:
    """The squaredcos_cap_v2 schedule: betas in float64 (capped at 0.999) cast to float32, alphas in float32 and
    their cumulative product accumulated in float64 then cast to float32, timesteps T-1..0 (inference uses every training step)."""
    if num_train_timesteps < 1:
        raise ValueError(f"num_train_timesteps must be >= 1, got {num_train_timesteps}")
    n = num_train_timesteps
    betas = np.array(
        [min(1.0 - _alpha_bar((i + 1) / n) / _alpha_bar(i / n), MAX_BETA) for i in range(n)], np.float64
    ).astype(np.float32)
    alphas = np.float32(1.0) - betas
    # torch's CPU cumprod accumulates float32 in float64; doing the same reproduces the reference bit for bit.
    alphas_cumprod = np.cumprod(alphas.astype(np.float64)).astype(np.float32)
    timesteps = np.arange(n - 1, -1, -1, dtype=np.int32)
    return DDPMSchedule(
        jnp.asarray(betas), jnp.asarray(alphas), jnp.asarray(alphas_cumprod), jnp.asarray(timesteps)
    )


def add_noise(schedule: DDPMSchedule, x0: jax.Array, noise: jax.Array, t: jax.Array) -> jax.Array:
    """Forward process q(x_t | x_0): sqrt(abar_t) * x0 + sqrt(1 - abar_t) * noise.

    x0, noise (B, ...); t (B,) int, one timestep per sample. Returns x_t (B, ...), dtype of x0."""
    abar = schedule.alphas_cumprod.astype(x0.dtype)[t]
    abar = abar.reshape(abar.shape + (1,) * (x0.ndim - abar.ndim))
    return jnp.sqrt(abar) * x0 + jnp.sqrt(1 - abar) * noise


def ddpm_step(
    schedule: DDPMSchedule, model_output: jax.Array, t: jax.Array, sample: jax.Array, noise: jax.Array
) -> tuple[jax.Array, jax.Array]:
    """One reverse step x_t -> x_{t-1} for a scalar timestep t (epsilon prediction, fixed_small variance).

    model_output: the predicted noise, shape of `sample`; noise: the standard normal variance noise, same shape,
    ignored at t = 0. Returns (prev_sample, pred_x0), where pred_x0 is the clipped estimate of x_0."""
    abar_t = schedule.alphas_cumprod[t]
    abar_prev = jnp.where(t > 0, schedule.alphas_cumprod[t - 1], jnp.float32(1.0))
    beta_prod_t = 1 - abar_t
    beta_prod_prev = 1 - abar_prev
    pred_x0 = (sample - jnp.sqrt(beta_prod_t) * model_output) / jnp.sqrt(abar_t)
    pred_x0 = jnp.clip(pred_x0, -CLIP_SAMPLE, CLIP_SAMPLE)
    x0_coeff = (jnp.sqrt(abar_prev) * schedule.betas[t]) / beta_prod_t
    sample_coeff = jnp.sqrt(schedule.alphas[t]) * beta_prod_prev / beta_prod_t
    mean = x0_coeff * pred_x0 + sample_coeff * sample
    variance = jnp.maximum(beta_prod_prev / beta_prod_t * schedule.betas[t], MIN_VARIANCE)
    std = jnp.where(t > 0, jnp.sqrt(variance), jnp.float32(0.0))
    return mean + std * noise, pred_x0


class SampleResult(NamedTuple):
    """Output of `sample`. actions: the final x_0 (B, ...). Per-step intermediates, each (T, B, ...) with row i for
    timestep `timesteps[i]`: noise_pred (the model output), pred_x0 (clipped x_0 estimate), trajectory (x_{t-1}).
    Under `jit`, intermediates a caller does not use are pruned."""

    actions: jax.Array
    noise_pred: jax.Array
    pred_x0: jax.Array
    trajectory: jax.Array


def sample(
    schedule: DDPMSchedule, denoise_fn: DenoiseFn, init_noise: jax.Array, step_noises: jax.Array
) -> SampleResult:
    """Run the full reverse process from x_T = init_noise (B, ...) with step_noises (T, B, ...), in one scan."""
    if step_noises.shape != (schedule.num_train_timesteps,) + init_noise.shape:
        raise ValueError(
            f"step_noises must have shape (T,) + init_noise.shape = "
            f"{(schedule.num_train_timesteps,) + init_noise.shape}, got {step_noises.shape}"
        )

    def body(x, inputs):
        t, noise = inputs
        eps = denoise_fn(x, t)
        x_prev, pred_x0 = ddpm_step(schedule, eps, t, x, noise)
        return x_prev, (eps, pred_x0, x_prev)

    final, (noise_pred, pred_x0, trajectory) = lax.scan(body, init_noise, (schedule.timesteps, step_noises))
    return SampleResult(final, noise_pred, pred_x0, trajectory)


def sampling_noise(
    key: jax.Array, schedule: DDPMSchedule, shape: tuple[int, ...]
) -> tuple[jax.Array, jax.Array]:
    """Draw x_T (shape) and the per-step variance noise (T,) + shape, standard normal float32, from one key.
    The last row (the t = 0 step, which adds no noise) is zero."""
    init_key, step_key = jax.random.split(key)
    init_noise = jax.random.normal(init_key, shape, jnp.float32)
    step_noises = jax.random.normal(step_key, (schedule.num_train_timesteps,) + tuple(shape), jnp.float32)
    return init_noise, step_noises.at[-1].set(0.0)

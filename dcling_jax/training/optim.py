"""Optimiser, learning-rate schedule and EMA of the trainable parameters, as the reference trains NoMaD.

Everything here counts in *optimiser steps* (one step = one batch = one update). The reference steps its LR
scheduler per epoch; here an epoch is `steps_per_epoch` optimiser steps (the number of batches the loader gives
per epoch, which the fit loop knows), so `warmup_epochs` becomes `warmup_epochs * steps_per_epoch` steps and the
run lasts `epochs * steps_per_epoch` steps (or `max_steps`; see `TrainConfig.schedule_steps`).

Learning rate at step k (the LR used by the k-th update, k = 0, 1, ...), with W warm-up steps, T total steps,
peak `lr` and floor `final_lr`:

    k < W:       lr * k / W                                             (linear warm-up from 0)
    W <= k <= T: final_lr + (lr - final_lr) * (1 + cos(pi * (k - W) / (T - W))) / 2
    k > T:       final_lr

As in the reference, the first update of a run with warm-up uses LR 0 (the reference's epoch 0 runs at LR 0).
The reference's cosine, stepped twice per epoch with T_max = epochs, is a quirk not reproduced here: the cosine
here falls once, from `lr` to `final_lr`, over the steps after the warm-up.

Optimiser: AdamW with PyTorch's defaults (betas 0.9 / 0.999, eps 1e-8, weight decay 0.01, decay applied to
every parameter, decoupled and scaled by the LR). Clipping as the public `nomad.yaml` means it: with
`clipping: true`, every gradient element is clamped to [-max_norm, max_norm] (the public train.py registers
`torch.clamp(grad, -max_norm, max_norm)` as a hook on each parameter; despite its name `max_norm` bounds values,
not a norm). A global-norm clip, which the public code does not offer, is `global_clip_norm`. The optimiser
state exists only for the pytree it is initialised with (the trainable parameters).

EMA: diffusers 0.11.1 `EMAModel(power=0.75)`. With n = the number of EMA updates made before this one,
decay(n) = 0 for n <= 1 and min(0.9999, 1 - n^(-0.75)) after; ema <- decay * ema + (1 - decay) * params.
The EMA starts as a copy of the initial parameters and is updated once after every optimiser step, so n is the
optimiser step count *before* that step's increment.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import jax
import jax.numpy as jnp
import optax

if TYPE_CHECKING:
    from dcling_jax.training.config import TrainConfig

ADAMW_B1 = 0.9
ADAMW_B2 = 0.999
ADAMW_EPS = 1e-8
EMA_POWER = 0.75
EMA_MAX_DECAY = 0.9999


def lr_schedule(lr: float, total_steps: int, warmup_steps: int = 0, final_lr: float = 0.0) -> optax.Schedule:
    """Linear warm-up from 0 to `lr` over `warmup_steps`, then cosine from `lr` to `final_lr` at `total_steps`."""
    if total_steps < 1:
        raise ValueError(f"total_steps must be at least 1, got {total_steps}")
    if not 0 <= warmup_steps < total_steps:
        raise ValueError(
            f"warmup_steps ({warmup_steps}) must be in [0, total_steps = {total_steps}); "
            "lower warmup_epochs or set warmup: false"
        )
    return optax.warmup_cosine_decay_schedule(
        init_value=0.0,
        peak_value=lr,
        warmup_steps=warmup_steps,
        decay_steps=total_steps,
        end_value=final_lr,
    )


def adamw(
    learning_rate: float | optax.Schedule,
    weight_decay: float = 0.01,
    clamp: float | None = None,
    global_clip_norm: float | None = None,
) -> optax.GradientTransformation:
    """AdamW with PyTorch's defaults. Before it, when given: each gradient element clamped to [-clamp, clamp]
    (the public `clipping` / `max_norm`), then the global gradient norm clipped to `global_clip_norm`."""
    clips = []
    if clamp is not None:
        clips.append(optax.clip(clamp))
    if global_clip_norm is not None:
        clips.append(optax.clip_by_global_norm(global_clip_norm))
    tx = optax.adamw(learning_rate, b1=ADAMW_B1, b2=ADAMW_B2, eps=ADAMW_EPS, weight_decay=weight_decay)
    return optax.chain(*clips, tx) if clips else tx


def optimizer_from_config(
    config: TrainConfig, steps_per_epoch: int
) -> tuple[optax.GradientTransformation, optax.Schedule]:
    """The optimiser and its LR schedule for a run; log `schedule(step)` as the learning rate."""
    total_steps, warmup_steps = config.schedule_steps(steps_per_epoch)
    schedule = lr_schedule(config.lr, total_steps, warmup_steps, config.final_lr)
    clamp = config.max_norm if config.clipping else None
    return adamw(schedule, config.weight_decay, clamp, config.global_clip_norm), schedule


def ema_decay(step: jax.Array | int) -> jax.Array:
    """The EMA decay for an update preceded by `step` EMA updates (float32 scalar; jittable)."""
    n = jnp.asarray(step, jnp.float32)
    value = jnp.minimum(EMA_MAX_DECAY, 1.0 - jnp.maximum(n, 1.0) ** -EMA_POWER)
    return jnp.where(n <= 1.0, 0.0, value)


def ema_update(ema, params, step: jax.Array | int):
    """One EMA update of the pytree `ema` towards `params` (same structure), preceded by `step` updates."""
    decay = ema_decay(step)
    return jax.tree.map(lambda e, p: (decay * e + (1.0 - decay) * p).astype(e.dtype), ema, params)

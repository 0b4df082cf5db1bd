"""Jitted train and eval steps, shared by every method.

`train_step(frozen, state, batch)`: the NoMaD loss of the merged parameters, differentiated with respect to
`state.trainable` only (the frozen tree is a separate, non-differentiated argument, so no gradient is ever
computed for it and it comes out bitwise unchanged), one optimiser update, one EMA update. The state buffers
are donated. The step's randomness is `state.step_key()`.

`eval_step(frozen, ema, batch, key)`: the loss of the EMA parameters in inference mode.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import jax
import jax.numpy as jnp
import optax

from dcling_jax.actions import ActionStats
from dcling_jax.diffusion import DDPMSchedule
from dcling_jax.methods import Method
from dcling_jax.models.config import NomadConfig
from dcling_jax.training.loss import LossConfig, nomad_loss
from dcling_jax.training.optim import ema_update
from dcling_jax.training.state import TrainState

SCALARS = ("loss", "dist_loss", "diffusion_loss")


@dataclasses.dataclass(frozen=True)
class StepFunctions:
    train_step: Callable
    eval_step: Callable


def make_steps(
    method: Method,
    config: NomadConfig,
    tx: optax.GradientTransformation,
    schedule: DDPMSchedule,
    stats: ActionStats,
    loss_config: LossConfig,
    lr_schedule: optax.Schedule | None = None,
) -> StepFunctions:
    """Build the jitted steps for one method and model config."""

    def loss_fn(trainable, frozen, batch, key, train):
        params = method.merge(frozen, trainable)
        return nomad_loss(method, config, params, batch, key, schedule, stats, loss_config, train)

    def train_step(frozen, state: TrainState, batch):
        grad_fn = jax.value_and_grad(loss_fn, has_aux=True)
        (_, aux), grads = grad_fn(state.trainable, frozen, batch, state.step_key(), True)
        updates, opt_state = tx.update(grads, state.opt_state, state.trainable)
        trainable = optax.apply_updates(state.trainable, updates)
        ema = ema_update(state.ema, trainable, state.step)
        metrics = {k: aux[k] for k in SCALARS}
        metrics["grad_norm"] = optax.global_norm(grads)
        if lr_schedule is not None:
            metrics["lr"] = jnp.asarray(lr_schedule(state.step), jnp.float32)
        new_state = state.replace(step=state.step + 1, trainable=trainable, ema=ema, opt_state=opt_state)
        return new_state, metrics

    def eval_step(frozen, ema, batch, key):
        _, aux = loss_fn(ema, frozen, batch, key, False)
        return {k: aux[k] for k in SCALARS}

    return StepFunctions(jax.jit(train_step, donate_argnums=(1,)), jax.jit(eval_step))

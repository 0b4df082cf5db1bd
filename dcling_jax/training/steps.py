"""Jitted train and eval steps, shared by every method.

`train_step(frozen, state, batch)`: the method's loss (NoMaD's, `loss.py`; ViNT's and GNM's, `regression_loss.py`)
of the merged parameters, differentiated with respect to `state.trainable` only (the frozen tree is a separate,
non-differentiated argument, so no gradient is ever computed for it and it comes out bitwise unchanged), one
optimiser update, one EMA update, and for ViNT / GNM the BatchNorm statistics the pass updated. The state
buffers are donated. The step's randomness is `state.step_key()`.

It runs as two compiled programs, `gradient_step` (the loss and its gradients) and `update_step` (the optimiser,
the EMA and the gradient norm), because XLA compiles the two apart in less time than the one program that holds
both (NoMaD's full-size step: 50 s of compilation instead of 58 s, the same step time, a little less peak
memory; BENCHMARKS.md, "The train step as two programs").

`eval_step(frozen, ema, batch_stats, batch, key)`: the loss of the EMA parameters in inference mode.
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
from dcling_jax.training.regression_loss import regression_loss
from dcling_jax.training.state import TrainState


def scalars(method: Method) -> tuple[str, ...]:
    """The loss terms a step reports."""
    return ("loss", "dist_loss", "action_loss") if method.regresses else ("loss", "dist_loss", "diffusion_loss")


@dataclasses.dataclass(frozen=True)
class StepFunctions:
    gradient_step: Callable  # (frozen, state, batch) -> (grads, loss terms, new batch statistics)
    update_step: Callable  # (state, grads, batch_stats) -> (new state, {"grad_norm"[, "lr"]}); donates the state
    eval_step: Callable

    def train_step(self, frozen, state: TrainState, batch) -> tuple[TrainState, dict]:
        """One optimiser step -> (new state, metrics: the loss terms, grad_norm and, with a schedule, lr)."""
        grads, losses, batch_stats = self.gradient_step(frozen, state, batch)
        state, metrics = self.update_step(state, grads, batch_stats)
        return state, {**losses, **metrics}

    def compile_train_step(self, frozen, state: TrainState, batch) -> tuple:
        """Compile the train step's two programs for these inputs, as its first call would (so that call then
        finds them compiled), and return them: the two `jax.stages.Compiled` (gradient, update), for their cost
        analysis. The update is compiled for gradients and batch statistics placed as the trainable parameters and
        the statistics they replace, where the gradient program leaves them. (Compiling the two at once, in two
        threads, took 20 % less time but kept 0.14 GiB more after the compilation; BENCHMARKS.md.)"""
        def like(tree):  # uncommitted arrays (no placement asked for) give uncommitted outputs: no sharding
            return jax.tree.map(
                lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=x.sharding if x.committed else None), tree
            )

        gradient = self.gradient_step.lower(frozen, state, batch).compile()
        update = self.update_step.lower(state, like(state.trainable), like(state.batch_stats)).compile()
        return gradient, update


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

    names = scalars(method)

    def loss_fn(trainable, frozen, batch_stats, batch, key, train):
        params = method.merge(frozen, trainable)
        if method.regresses:
            return regression_loss(method, config, params, batch_stats, batch, key, loss_config.alpha, train)
        loss, aux = nomad_loss(method, config, params, batch, key, schedule, stats, loss_config, train)
        return loss, {**aux, "batch_stats": batch_stats}

    def gradient_step(frozen, state: TrainState, batch):
        grad_fn = jax.value_and_grad(loss_fn, has_aux=True)
        (_, aux), grads = grad_fn(state.trainable, frozen, state.batch_stats, batch, state.step_key(), True)
        return grads, {k: aux[k] for k in names}, aux["batch_stats"]

    def update_step(state: TrainState, grads, batch_stats):
        updates, opt_state = tx.update(grads, state.opt_state, state.trainable)
        trainable = optax.apply_updates(state.trainable, updates)
        ema = ema_update(state.ema, trainable, state.step)
        metrics = {"grad_norm": optax.global_norm(grads)}
        if lr_schedule is not None:
            metrics["lr"] = jnp.asarray(lr_schedule(state.step), jnp.float32)
        new_state = state.replace(step=state.step + 1, trainable=trainable, ema=ema, opt_state=opt_state,
                                  batch_stats=batch_stats)
        return new_state, metrics

    def eval_step(frozen, ema, batch_stats, batch, key):
        _, aux = loss_fn(ema, frozen, batch_stats, batch, key, False)
        return {k: aux[k] for k in names}

    return StepFunctions(jax.jit(gradient_step), jax.jit(update_step, donate_argnums=(0,)), jax.jit(eval_step))

"""Evaluation during training, with the EMA weights, per test dataset.

The reference's logged quantities (`evaluate_nomad` / `_compute_losses_nomad`):
- `{random,gc,uc}_diffusion_loss`: plain MSE between predicted and true noise at random timesteps, with random
  goal masks, all goals visible (gc) and all hidden (uc); no action mask;
- `{gc,uc}_action_loss` and `{gc,uc}_action_cos_sim`: one full 10-step sample per observation, action-masked MSE
  and cosine similarity (per waypoint, over x and y) of the sampled waypoints against the labels (spacing units);
- `gc_dist_loss`: MSE of the distance predicted with the goal visible.
Added here: `{gc,uc}_ade_m` and `{gc,uc}_fde_m`, the action-masked ADE / FDE of those samples in metres
(`evaluation.metrics`, origin excluded), and `gc_dist_constant_loss`, the MSE of the best constant prediction
(the variance of the evaluated distance labels): the reference `gc_dist_loss` has to beat for the distance head
to carry the goal at all.

ViNT and GNM (`method.regresses`) regress one trajectory and always see the goal: `gc_action_loss` (action-masked
MSE over the positions and, with angles, the heading pair), `gc_action_cos_sim`, `gc_ade_m`, `gc_fde_m`,
`gc_dist_loss` and `gc_dist_constant_loss`, with the same definitions. `weights` are the method's
(`Method.weights`: NoMaD's parameters; ViNT's and GNM's with their BatchNorm statistics).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable

import jax
import jax.numpy as jnp
import numpy as np

from dcling_jax import sampler
from dcling_jax.actions import ActionStats, naction_from_waypoints
from dcling_jax.diffusion import DDPMSchedule, add_noise
from dcling_jax.evaluation.metrics import ade, fde
from dcling_jax.methods import Method
from dcling_jax.models.config import ModelConfig
from dcling_jax.training.loss import model_inputs

EPS = 1e-2


def make_sampler(method: Method, config: ModelConfig, stats: ActionStats) -> Callable:
    """(weights, batch, goal_mask, key) -> (waypoints (B, L, 2) spacing units, context): one sample each."""

    def sample_waypoints(weights, batch, goal_mask, key):
        obs, goal, depth = model_inputs(batch, method)
        waypoints, _, context = sampler.sample(method, config, stats, weights, obs, goal, goal_mask, depth, key, 1)
        return waypoints[:, 0], context

    return sample_waypoints


def _waypoint_errors(waypoints, labels, action_mask, metres_per_unit) -> dict:
    """Action-masked ADE / FDE (metres) and cosine similarity of waypoints (B, L, 2) against labels: (sum, weight)."""
    weight = jnp.sum(action_mask)
    metres = waypoints * metres_per_unit, labels * metres_per_unit
    return {
        "ade_m": (jnp.sum(action_mask * ade(*metres)), weight),
        "fde_m": (jnp.sum(action_mask * fde(*metres)), weight),
        "action_cos_sim": (jnp.sum(action_mask * jnp.mean(_cosine(waypoints, labels), axis=1)), weight),
    }


def _distance_errors(dist: jax.Array, labels: jax.Array) -> dict:
    label = labels.astype(jnp.float32)
    b = len(label)
    return {"gc_dist_loss": (jnp.sum(jnp.square(dist - label)), b), "dist_label": (jnp.sum(label), b),
            "dist_label_sq": (jnp.sum(jnp.square(label)), b)}


def make_eval_batch(method: Method, config: ModelConfig, schedule: DDPMSchedule, stats: ActionStats) -> Callable:
    """A jitted (weights, batch, key, metres_per_unit) -> {name: (sum, weight)} for one batch."""
    if method.regresses:
        return jax.jit(_regression_eval_batch(method, config))
    sample_waypoints = make_sampler(method, config, stats)

    def eval_batch(params, batch, key, metres_per_unit):
        obs, goal, depth = model_inputs(batch, method)
        b = obs.shape[0]
        k_mask, k_noise, k_t, k_gc, k_uc = jax.random.split(key, 5)
        labels = batch["actions"]
        naction = naction_from_waypoints(labels, stats)
        noise = jax.random.normal(k_noise, naction.shape, jnp.float32)
        t = jax.random.randint(k_t, (b,), 0, schedule.num_train_timesteps)
        noisy = add_noise(schedule, naction, noise, t)
        masks = {
            "random": (jax.random.uniform(k_mask, (b,)) < 0.5).astype(jnp.int32),
            "gc": jnp.zeros(b, jnp.int32),
            "uc": jnp.ones(b, jnp.int32),
        }
        out = {}
        for name, mask in masks.items():
            context = method.encode(config, params, obs, goal, mask, depth)
            eps = method.predict_noise(config, params, noisy, t, context)
            out[f"{name}_diffusion_loss"] = (jnp.sum(jnp.mean(jnp.square(eps - noise), axis=(1, 2))), b)
        action_mask = batch["action_mask"].astype(jnp.float32)
        for name, key_ in (("gc", k_gc), ("uc", k_uc)):
            waypoints, context = sample_waypoints(params, batch, masks[name], key_)
            mse = jnp.mean(jnp.square(waypoints - labels), axis=(1, 2))
            out[f"{name}_action_loss"] = (jnp.sum(action_mask * mse), jnp.sum(action_mask))
            errors = _waypoint_errors(waypoints, labels, action_mask, metres_per_unit)
            out.update({f"{name}_{k}": v for k, v in errors.items()})
            if name == "gc":
                out.update(_distance_errors(method.predict_distance(config, params, context)[:, 0], batch["distance"]))
        return out

    return jax.jit(eval_batch)


def _regression_eval_batch(method: Method, config: ModelConfig) -> Callable:
    def eval_batch(weights, batch, key, metres_per_unit):
        obs, goal, depth = model_inputs(batch, method)
        context = method.encode(config, weights, obs, goal, None, depth)
        labels, action_mask = batch["actions"], batch["action_mask"].astype(jnp.float32)
        mse = jnp.mean(jnp.square(context["actions"] - labels), axis=(1, 2))
        out = {"gc_action_loss": (jnp.sum(action_mask * mse), jnp.sum(action_mask))}
        errors = _waypoint_errors(context["actions"][..., :2], labels[..., :2], action_mask, metres_per_unit)
        out.update({f"gc_{k}": v for k, v in errors.items()})
        out.update(_distance_errors(context["distance"][:, 0], batch["distance"]))
        return out

    return eval_batch


def _cosine(a: jax.Array, b: jax.Array) -> jax.Array:
    """Cosine similarity over the last axis, torch's F.cosine_similarity (eps 1e-8 on each norm)."""
    na = jnp.maximum(jnp.linalg.norm(a, axis=-1), 1e-8)
    nb = jnp.maximum(jnp.linalg.norm(b, axis=-1), 1e-8)
    return jnp.sum(a * b, axis=-1) / (na * nb)


def evaluate(eval_batch: Callable, params, batches: Iterable[dict], key: jax.Array, metres_per_unit: float) -> dict:
    """Average every quantity over `batches` (sums over weights). Empty input -> {}."""
    sums: dict[str, float] = {}
    weights: dict[str, float] = {}
    for i, batch in enumerate(batches):
        out = eval_batch(params, batch, jax.random.fold_in(key, i), metres_per_unit)
        for name, (total, weight) in jax.device_get(out).items():
            sums[name] = sums.get(name, 0.0) + float(total)
            weights[name] = weights.get(name, 0.0) + float(weight)
    means = {name: sums[name] / max(weights[name], EPS) for name in sums}
    if "dist_label" in means:  # the labels' variance: E[d^2] - E[d]^2
        means["gc_dist_constant_loss"] = max(means.pop("dist_label_sq") - means.pop("dist_label") ** 2, 0.0)
    return means


def waypoint_figure(frames: np.ndarray, predicted: np.ndarray, labels: np.ndarray):
    """A matplotlib figure: each observation's current frame beside a top view of predicted vs label waypoints."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = len(frames)
    fig, axes = plt.subplots(2, n, figsize=(2.2 * n, 4.4), squeeze=False)
    for i in range(n):
        axes[0, i].imshow(frames[i])
        axes[0, i].axis("off")
        ax = axes[1, i]
        for path, style, label in ((labels[i], "g.-", "label"), (predicted[i], "r.-", "sampled")):
            ax.plot(-path[:, 1], path[:, 0], style, label=label)
        ax.plot([0], [0], "ko")
        ax.set_aspect("equal", adjustable="datalim")
        ax.tick_params(labelsize=6)
    axes[1, 0].legend(fontsize=6)
    fig.suptitle("waypoints (top view, x forward): label vs sampled", fontsize=8)
    fig.tight_layout()
    return fig

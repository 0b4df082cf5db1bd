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
from dcling_jax.models.config import NomadConfig
from dcling_jax.training.loss import model_inputs

EPS = 1e-2


def make_sampler(method: Method, config: NomadConfig, stats: ActionStats) -> Callable:
    """(params, batch, goal_mask, key) -> (waypoints (B, 8, 2) spacing units, context): one sample each."""

    def sample_waypoints(params, batch, goal_mask, key):
        obs, goal, depth = model_inputs(batch, method)
        waypoints, _, context = sampler.sample(method, config, stats, params, obs, goal, goal_mask, depth, key, 1)
        return waypoints[:, 0], context

    return sample_waypoints


def make_eval_batch(method: Method, config: NomadConfig, schedule: DDPMSchedule, stats: ActionStats) -> Callable:
    """A jitted (params, batch, key, metres_per_unit) -> {name: (sum, weight)} for one batch."""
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
        weight = jnp.sum(action_mask)
        for name, key_ in (("gc", k_gc), ("uc", k_uc)):
            waypoints, context = sample_waypoints(params, batch, masks[name], key_)
            mse = jnp.mean(jnp.square(waypoints - labels), axis=(1, 2))
            cos = jnp.mean(_cosine(waypoints, labels), axis=1)
            out[f"{name}_action_loss"] = (jnp.sum(action_mask * mse), weight)
            out[f"{name}_action_cos_sim"] = (jnp.sum(action_mask * cos), weight)
            metres = waypoints * metres_per_unit, labels * metres_per_unit
            out[f"{name}_ade_m"] = (jnp.sum(action_mask * ade(*metres)), weight)
            out[f"{name}_fde_m"] = (jnp.sum(action_mask * fde(*metres)), weight)
            if name == "gc":
                dist = method.predict_distance(config, params, context)[:, 0]
                out["gc_dist_loss"] = (jnp.sum(jnp.square(dist - batch["distance"])), b)
                label = batch["distance"].astype(jnp.float32)
                out["dist_label"], out["dist_label_sq"] = (jnp.sum(label), b), (jnp.sum(jnp.square(label)), b)
        return out

    return jax.jit(eval_batch)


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

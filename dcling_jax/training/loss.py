"""The NoMaD training loss, as the reference's `train_nomad` computes it, for any method.

    dist_loss      = MSE over the batch of (predicted distance, label) * mean(1 - m) / (0.01 + mean(1 - m))
    diffusion_loss = mean_b(a_b * mean_{L x 2}(eps_hat - eps)^2) / (mean_b(a_b) + 0.01)
    loss           = alpha * dist_loss + (1 - alpha) * diffusion_loss

m is the goal mask (1 = goal hidden), a the action mask. Quirks kept: the distance MSE is reduced over the whole
batch *before* the goal mask rescales it (goal-masked samples and negatives still count); the goal mask plays
no part in the diffusion loss (masked samples train the exploration mode on the same labels).

`loss_terms` takes every random draw explicitly (for parity); `nomad_loss` draws them from one key: goal masks
with probability `goal_mask_prob`, timesteps uniform in [0, num_diffusion_iters), standard normal noise, and
the dropout key.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from dcling_jax.actions import ActionStats, naction_from_waypoints
from dcling_jax.data.images import imagenet_normalize
from dcling_jax.diffusion import DDPMSchedule, add_noise
from dcling_jax.methods import Method
from dcling_jax.models.config import NomadConfig


@dataclasses.dataclass(frozen=True)
class LossConfig:
    alpha: float = 1e-4
    goal_mask_prob: float = 0.5


def model_inputs(batch: dict, method: Method) -> tuple[jax.Array, jax.Array, jax.Array | None]:
    """uint8 batch images -> ImageNet-normalised float32 obs frames and goal, and depth when the method uses it."""
    obs = imagenet_normalize(batch["obs_frames"])
    goal = imagenet_normalize(batch["goal_image"])
    depth = batch["obs_depth"] if method.needs_depth else None
    return obs, goal, depth


def loss_terms(
    method: Method,
    config: NomadConfig,
    params: dict,
    obs_frames: jax.Array,
    goal_image: jax.Array,
    obs_depth: jax.Array | None,
    actions: jax.Array,
    distance: jax.Array,
    action_mask: jax.Array,
    goal_mask: jax.Array,
    noise: jax.Array,
    timesteps: jax.Array,
    schedule: DDPMSchedule,
    stats: ActionStats,
    alpha: float,
    train: bool,
    dropout_key: jax.Array | None = None,
) -> tuple[jax.Array, dict]:
    """The loss and its parts for explicit goal masks, noise and timesteps. Images already normalised."""
    rngs = {"dropout": dropout_key} if train else None
    context = method.encode(config, params, obs_frames, goal_image, goal_mask, obs_depth, train, rngs)
    dist_pred = method.predict_distance(config, params, context)
    visible = 1.0 - goal_mask.astype(jnp.float32)
    dist_mse = jnp.mean(jnp.square(dist_pred[:, 0] - distance.astype(jnp.float32)))
    dist_loss = dist_mse * jnp.mean(visible) / (0.01 + jnp.mean(visible))

    naction = naction_from_waypoints(actions, stats)
    noisy = add_noise(schedule, naction, noise, timesteps)
    noise_pred = method.predict_noise(config, params, noisy, timesteps, context)
    per_sample = jnp.mean(jnp.square(noise_pred - noise), axis=(1, 2))
    action_mask = action_mask.astype(jnp.float32)
    diffusion_loss = jnp.mean(action_mask * per_sample) / (jnp.mean(action_mask) + 0.01)

    loss = alpha * dist_loss + (1 - alpha) * diffusion_loss
    aux = {
        "loss": loss,
        "dist_loss": dist_loss,
        "diffusion_loss": diffusion_loss,
        "naction": naction,
        "noisy_action": noisy,
        "context": context,
        "dist_pred": dist_pred,
        "noise_pred": noise_pred,
    }
    return loss, aux


def nomad_loss(
    method: Method,
    config: NomadConfig,
    params: dict,
    batch: dict,
    key: jax.Array,
    schedule: DDPMSchedule,
    stats: ActionStats,
    loss_config: LossConfig = LossConfig(),
    train: bool = True,
) -> tuple[jax.Array, dict]:
    """The loss on a loader batch (uint8 images), every random draw taken from `key`."""
    k_mask, k_noise, k_t, k_drop = jax.random.split(key, 4)
    obs, goal, depth = model_inputs(batch, method)
    b = obs.shape[0]
    goal_mask = (jax.random.uniform(k_mask, (b,)) < loss_config.goal_mask_prob).astype(jnp.int32)
    actions = batch["actions"]
    noise = jax.random.normal(k_noise, actions.shape, jnp.float32)
    timesteps = jax.random.randint(k_t, (b,), 0, schedule.betas.shape[0])
    return loss_terms(
        method, config, params, obs, goal, depth, actions, batch["distance"], batch["action_mask"],
        goal_mask, noise, timesteps, schedule, stats, loss_config.alpha, train, k_drop,
    )

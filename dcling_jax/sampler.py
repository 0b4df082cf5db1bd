"""The one sampler: a method's parameters and inputs -> sampled waypoints and predicted distances.

`navigation.Policy`, the offline benchmark (`evaluation/offline.py`) and validation during training
(`training/validation.py`) all call these functions, inside their own `jax.jit`.

Shapes (B rows; the observation may be one window shared by every row, as the Policy's one observation against
G goals):
- obs: (B or 1, T, H, W, 3) and goals (B, H, W, 3), uint8 RGB (ImageNet-normalised here) or already normalised
  float32; goal_mask (B,) int32, 1 = goal hidden; obs_depth (B or 1, T, H, W) metres / max_depth_m or None.
- context: the model's pytree with a leading B ((B, 256) for NoMaD, {"rgb", "depth"} for D-CLING).
- noise: init (B, S, 8, 2) and one (B, S, 8, 2) per denoising step, standard normal (`draw_noise`).
- waypoints: (B, S, 8, 2) in spacing units (`actions.get_action` of the sampled normalised deltas); distances
  (B,) in frames.
ViNT and GNM (`method.regresses`) regress one trajectory (len_traj_pred waypoints): their context is that
result, `sample_waypoints` gives its positions S times and draws nothing, and they always see the goal.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from dcling_jax import diffusion
from dcling_jax.actions import ActionStats, get_action
from dcling_jax.data.images import imagenet_normalize
from dcling_jax.methods import Method
from dcling_jax.models.config import ModelConfig, NomadConfig


def encode(method: Method, config: ModelConfig, params, obs, goals, goal_mask, obs_depth=None):
    """-> (context with leading B, distances (B,) frames)."""
    if obs.dtype == jnp.uint8:
        obs, goals = imagenet_normalize(obs), imagenet_normalize(goals)
    context = method.encode(config, params, obs, goals, goal_mask, obs_depth)
    return context, method.predict_distance(config, params, context)[:, 0]


def draw_noise(key: jax.Array, config: NomadConfig, rows: int, num_samples: int) -> tuple[jax.Array, jax.Array]:
    """(init (B, S, 8, 2), steps (num_diffusion_iters, B, S, 8, 2)) drawn from `key`."""
    shape = (rows, num_samples, config.len_traj_pred, 2)
    return diffusion.sampling_noise(key, diffusion.ddpm_schedule(config.num_diffusion_iters), shape)


def denoise(method: Method, config: NomadConfig, params, context, init_noise, step_noises) -> diffusion.SampleResult:
    """The reverse diffusion of every (row, sample) pair: a SampleResult over B * S rows, row-major."""
    b, s = init_noise.shape[:2]
    flat_context = jax.tree.map(lambda c: jnp.repeat(c, s, axis=0), context)
    flat_init = init_noise.reshape((b * s,) + init_noise.shape[2:])
    flat_steps = step_noises.reshape(step_noises.shape[:1] + flat_init.shape)
    schedule = diffusion.ddpm_schedule(config.num_diffusion_iters)
    return diffusion.sample(schedule, lambda x, t: method.predict_noise(config, params, x, t, flat_context), flat_init, flat_steps)


def to_waypoints(actions: jax.Array, rows: int, stats: ActionStats) -> jax.Array:
    """Normalised deltas (B * S, 8, 2) -> waypoints (B, S, 8, 2) in spacing units."""
    return get_action(actions, stats).reshape((rows, -1) + actions.shape[1:])


def sample_waypoints(method: Method, config: ModelConfig, stats: ActionStats, params, context, key, num_samples: int):
    """context with leading B -> waypoints (B, num_samples, 8, 2), the noise drawn from `key`."""
    if method.regresses:
        positions = context["actions"][:, None, :, :2]
        return jnp.broadcast_to(positions, (positions.shape[0], num_samples) + positions.shape[2:])
    rows = jax.tree.leaves(context)[0].shape[0]
    result = denoise(method, config, params, context, *draw_noise(key, config, rows, num_samples))
    return to_waypoints(result.actions, rows, stats)


def sample(method: Method, config: ModelConfig, stats: ActionStats, params, obs, goals, goal_mask, obs_depth, key,
           num_samples: int):
    """Encode, predict distances and sample: -> (waypoints (B, num_samples, 8, 2), distances (B,), context)."""
    context, distances = encode(method, config, params, obs, goals, goal_mask, obs_depth)
    return sample_waypoints(method, config, stats, params, context, key, num_samples), distances, context

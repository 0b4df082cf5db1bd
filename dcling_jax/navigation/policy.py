"""A checkpoint as a navigation policy: camera frames and goal images in, waypoints and distances out.

`Policy.from_checkpoint(dir)` reads any checkpoint this project writes through `dcling_jax.weights`: a model
checkpoint (`models/store.py`, e.g. from `dcling convert`) or a training work directory (the newest step; the
EMA weights merged with the frozen ones). The method registry (`methods.py`) supplies the model, so NoMaD, ViNT,
GNM, D-CLING and the baselines all run through the same code. `params` are the method's weights
(`Method.weights`: NoMaD's parameter tree; ViNT's and GNM's with their BatchNorm statistics).

Inputs (all numpy or jax arrays):
- obs_frames: uint8 (T, H, W, 3) RGB, T = context_size + 1, oldest first;
- goal_images: uint8 (G, H, W, 3) RGB, one per goal (topomap node);
- goal_mask: (G,) 0/1, 1 = goal hidden (exploration: the goal image is then ignored);
- obs_depth: float32 (T, H, W), depth in metres / max_depth_m clipped to [0, 1], for methods that read depth
  (`needs_depth`), else None.
Frames whose size is not the model's `image_size` are resized as the deployment code does (PIL bicubic, no
aspect crop; depth nearest-neighbour). ImageNet normalisation runs on the device inside the compiled function.

Outputs: waypoints float32 (G, S, 8, 2) in spacing units (`actions.get_action` of the sampled normalised
deltas; multiply by `actions.deployment_metres_per_unit()` for metres on the robot), S samples per goal; distances
float32 (G,) predicted temporal distance to each goal in frames. A context is the model's opaque pytree with a
leading goal axis ((G, 256) for NoMaD, {"rgb", "depth"} for D-CLING). ViNT and GNM regress one trajectory of
len_traj_pred (5) waypoints per goal: each of the S "samples" is that trajectory, no goal may be masked (they
have no exploration mode), and `sampling_noise` / `rollout` (the diffusion's parity path) are NoMaD's only.

Every entry point is one `jax.jit` function over `dcling_jax.sampler` (the one sampler, which offline evaluation
and validation during training call too), compiled once per input shape: all goals and samples go in one batch
and the denoising steps run inside one `lax.scan` (`diffusion.sample`).
"""

from __future__ import annotations

from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from dcling_jax import sampler
from dcling_jax.actions import ActionStats
from dcling_jax.data.images import resize, resize_depth
from dcling_jax.methods import Method, get_method
from dcling_jax.models.config import ModelConfig
from dcling_jax.weights import DEFAULT_MAX_DEPTH_M, read_checkpoint


class Policy:
    """A jitted sampler over one checkpoint's parameters. See the module docstring for shapes and units.

    The compiled functions are module-level and keyed on (method, config, action stats) and the input shapes,
    so policies of the same architecture share them."""

    def __init__(
        self,
        method: Method,
        config: ModelConfig,
        params: dict,
        action_stats: ActionStats,
        max_depth_m: float = DEFAULT_MAX_DEPTH_M,
    ):
        self.method = method
        self.config = config
        self.params = jax.device_put(params)
        self.action_stats = action_stats
        self.max_depth_m = max_depth_m
        self._static = {"method": method, "config": config, "stats": action_stats}

    @classmethod
    def from_checkpoint(cls, ckpt_dir: str | Path) -> Policy:
        ckpt = read_checkpoint(ckpt_dir)
        return cls(get_method(ckpt.method), ckpt.config, ckpt.params, ckpt.action_stats, ckpt.max_depth_m)

    @property
    def needs_depth(self) -> bool:
        return self.method.needs_depth

    def encode_goals(self, obs_frames, obs_depth, goal_images):
        """-> (context pytree with leading G, distances (G,) frames); the goals are not masked."""
        obs, goals, depth = self._prepare(obs_frames, goal_images, obs_depth)
        mask = jnp.zeros(len(goals), jnp.int32)
        return _encode_jit(self.params, obs, goals, mask, depth, method=self.method, config=self.config)

    def sample_actions(self, context, num_samples: int, key: jax.Array) -> jax.Array:
        """context with leading G -> waypoints (G, num_samples, 8, 2) spacing units, noise drawn from `key`."""
        return _sample_actions_jit(self.params, context, key, num_samples=num_samples, **self._static)

    def sample(self, obs_frames, goal_images, goal_mask, num_samples: int, key: jax.Array, obs_depth=None):
        """Encode every goal, predict its distance and sample `num_samples` trajectories for it, in one
        compiled call. Exploration: goal_mask all 1 (the goal images are then ignored).
        -> (waypoints (G, num_samples, 8, 2), distances (G,))."""
        obs, goals, depth = self._prepare(obs_frames, goal_images, obs_depth)
        mask = self._check_mask(goal_mask, len(goals))
        return _sample_jit(self.params, obs, goals, mask, depth, key, num_samples=num_samples, **self._static)

    def sampling_noise(self, key: jax.Array, num_goals: int, num_samples: int) -> tuple[jax.Array, jax.Array]:
        """The (init_noise (G, S, 8, 2), step_noises (steps, G, S, 8, 2)) that `sample` draws from `key`."""
        self._check_diffusion()
        return sampler.draw_noise(key, self.config, num_goals, num_samples)

    def rollout(self, obs, goals, goal_mask, init_noise, step_noises, obs_depth=None) -> dict:
        """The path of `sample` below the uint8 front end, with explicit noise, for parity checks.

        obs float32 (T, H, W, 3) and goals (G, H, W, 3), ImageNet-normalised, at the model's image size;
        init_noise (G, S, 8, 2) and step_noises (num_diffusion_iters, G, S, 8, 2) standard normal.
        -> dict: context, distances (G,), noise_pred / pred_x0 / trajectory (steps, G, S, 8, 2),
        naction (G, S, 8, 2) normalised deltas, waypoints (G, S, 8, 2) spacing units."""
        self._check_diffusion()
        mask = self._check_mask(goal_mask, len(goals))
        depth = None if obs_depth is None else jnp.asarray(obs_depth, jnp.float32)
        self._check_depth(depth)
        args = (self.params, jnp.asarray(obs), jnp.asarray(goals), mask, depth, init_noise, step_noises)
        return _rollout_jit(*args, **self._static)

    def serving_function(self, num_samples: int):
        """A pure function with the parameters closed over (constants when traced), for `jax.export`:
        (obs_frames uint8 (T, H, W, 3), goal_images uint8 (G, H, W, 3), goal_mask int32 (G,), key_data uint32
        (2,)[, obs_depth float32 (T, H, W)]) -> (waypoints (G, num_samples, 8, 2), distances (G,)). Frames must
        already be at the model's image size."""
        params, static = self.params, self._static

        def serve(obs_frames, goal_images, goal_mask, key_data, obs_depth=None):
            key = jax.random.wrap_key_data(key_data)
            return _sample_fn(params, obs_frames, goal_images, goal_mask, obs_depth, key, num_samples, **static)

        return serve

    def _prepare(self, obs_frames, goal_images, obs_depth):
        """Host-side checks and deployment resizing -> (obs uint8 (T, h, w, 3), goals uint8, depth or None)."""
        obs = self._frames(obs_frames, "obs_frames")
        if len(obs) != self.config.num_obs_frames:
            raise ValueError(f"obs_frames must hold {self.config.num_obs_frames} frames (context + current), got {len(obs)}")
        goals = self._frames(goal_images, "goal_images")
        depth = None
        if obs_depth is not None:
            depth = np.asarray(obs_depth, np.float32)
            if depth.shape != np.shape(obs_frames)[:3]:
                raise ValueError(f"obs_depth must be (T, H, W) = {np.shape(obs_frames)[:3]}, got {depth.shape}")
            if depth.shape[1:] != obs.shape[1:3]:
                depth = np.stack([resize_depth(d, self.config.image_size, center_crop=False) for d in depth])
        self._check_depth(depth)
        return obs, goals, depth

    def _frames(self, images, name: str) -> np.ndarray:
        images = np.asarray(images)
        if images.dtype != np.uint8 or images.ndim != 4 or images.shape[-1] != 3:
            raise ValueError(f"{name} must be uint8 (N, H, W, 3) RGB, got {images.dtype} {images.shape}")
        w, h = self.config.image_size
        if images.shape[1:3] != (h, w):
            images = np.stack([resize(image, (w, h), center_crop=False) for image in images])
        return images

    def _check_mask(self, goal_mask, num_goals: int) -> jax.Array:
        mask = jnp.asarray(goal_mask).astype(jnp.int32).reshape(-1)
        if mask.shape != (num_goals,):
            raise ValueError(f"goal_mask must have one entry per goal ({num_goals}), got shape {np.shape(goal_mask)}")
        if self.method.regresses and np.any(np.asarray(mask)):
            raise ValueError(f"method {self.method.name} always sees its goal (ViNT and GNM have no exploration mode): "
                             "pass goal_mask all 0")
        return mask

    def _check_diffusion(self) -> None:
        if self.method.regresses:
            raise ValueError(f"method {self.method.name} regresses its actions: it has no diffusion noise or rollout")

    def _check_depth(self, depth) -> None:
        if self.needs_depth and depth is None:
            raise ValueError(f"method {self.method.name} reads depth: pass obs_depth (T, H, W) in [0, 1]")
        if not self.needs_depth and depth is not None:
            raise ValueError(f"method {self.method.name} reads no depth: pass obs_depth=None")


# ---- traced functions over `sampler`: (method, config, stats) are static ------------------------------------
# One observation window against G goals: the observation gets a leading axis of 1 and the model broadcasts it.


def _encode_fn(params, obs, goals, goal_mask, obs_depth, method, config):
    obs_depth = None if obs_depth is None else obs_depth[None]
    return sampler.encode(method, config, params, obs[None], goals, goal_mask, obs_depth)


def _sample_actions_fn(params, context, key, num_samples, method, config, stats):
    return sampler.sample_waypoints(method, config, stats, params, context, key, num_samples)


def _sample_fn(params, obs, goals, goal_mask, obs_depth, key, num_samples, method, config, stats):
    obs_depth = None if obs_depth is None else obs_depth[None]
    waypoints, distances, _ = sampler.sample(method, config, stats, params, obs[None], goals, goal_mask, obs_depth, key, num_samples)
    return waypoints, distances


def _rollout_fn(params, obs, goals, goal_mask, obs_depth, init_noise, step_noises, method, config, stats):
    g = goals.shape[0]
    context, distances = _encode_fn(params, obs, goals, goal_mask, obs_depth, method, config)
    result = sampler.denoise(method, config, params, context, init_noise, step_noises)

    def per_goal(x):  # (steps, G * S, 8, 2) -> (steps, G, S, 8, 2)
        return x.reshape(x.shape[:1] + (g, -1) + x.shape[2:])

    return {
        "context": context,
        "distances": distances,
        "noise_pred": per_goal(result.noise_pred),
        "pred_x0": per_goal(result.pred_x0),
        "trajectory": per_goal(result.trajectory),
        "naction": result.actions.reshape((g, -1) + result.actions.shape[1:]),
        "waypoints": sampler.to_waypoints(result.actions, g, stats),
    }


_STATIC = ("method", "config", "stats")
_encode_jit = jax.jit(_encode_fn, static_argnames=("method", "config"))
_sample_actions_jit = jax.jit(_sample_actions_fn, static_argnames=("num_samples",) + _STATIC)
_sample_jit = jax.jit(_sample_fn, static_argnames=("num_samples",) + _STATIC)
_rollout_jit = jax.jit(_rollout_fn, static_argnames=_STATIC)

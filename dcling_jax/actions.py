"""Action representation: waypoints, deltas and their normalisation, as the public NoMaD code defines them.

Units. A *waypoint* is an (x, y) position in the robot frame at the current time (x forward, y left) in
*spacing units*: metres divided by the dataset's metres per step (`metric_waypoint_spacing * waypoint_spacing`).
A *delta* is the step between consecutive waypoints, in the same units (delta 0 is waypoint 0, measured from the
origin). A *normalised action* ("naction") is a delta mapped by the action statistics from [min, max] to [-1, 1]
per axis; the diffusion model learns and samples these. Shapes: (..., L, 2), L = 8 waypoints, oldest first.

Every function works on numpy or jax arrays (under `jit` too) and returns a float32 jax array.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp
from jax.typing import ArrayLike


@dataclass(frozen=True)
class ActionStats:
    """Per-axis bounds (x, y) of a delta, in spacing units. Defaults: the public `data_config.yaml`."""

    min: tuple[float, float] = (-2.5, -4.0)
    max: tuple[float, float] = (5.0, 4.0)

    def __post_init__(self):
        if len(self.min) != 2 or len(self.max) != 2 or any(lo >= hi for lo, hi in zip(self.min, self.max)):
            raise ValueError(f"action stats need two (x, y) bounds with min < max, got min={self.min} max={self.max}")

    @classmethod
    def from_dict(cls, stats: dict) -> ActionStats:
        """From {'min': [x, y], 'max': [x, y]} (the layout of `action_stats` in data_config.yaml)."""
        return cls(tuple(float(v) for v in stats["min"]), tuple(float(v) for v in stats["max"]))

    def to_dict(self) -> dict:
        return {"min": list(self.min), "max": list(self.max)}


NOMAD_ACTION_STATS = ActionStats()


def normalise(deltas: ArrayLike, stats: ActionStats = NOMAD_ACTION_STATS) -> jax.Array:
    """Deltas (..., 2) in spacing units -> normalised actions in [-1, 1]: 2 * (d - min) / (max - min) - 1."""
    lo, hi = jnp.asarray(stats.min, jnp.float32), jnp.asarray(stats.max, jnp.float32)
    return 2 * (jnp.asarray(deltas, jnp.float32) - lo) / (hi - lo) - 1


def unnormalise(naction: ArrayLike, stats: ActionStats = NOMAD_ACTION_STATS) -> jax.Array:
    """Normalised actions (..., 2) -> deltas in spacing units: (n + 1) / 2 * (max - min) + min."""
    lo, hi = jnp.asarray(stats.min, jnp.float32), jnp.asarray(stats.max, jnp.float32)
    return (jnp.asarray(naction, jnp.float32) + 1) / 2 * (hi - lo) + lo


def get_delta(waypoints: ArrayLike) -> jax.Array:
    """Waypoints (..., L, 2) -> deltas (..., L, 2), same units: d_0 = w_0 and d_i = w_i - w_{i-1}."""
    w = jnp.asarray(waypoints, jnp.float32)
    return jnp.diff(w, axis=-2, prepend=jnp.zeros_like(w[..., :1, :]))


def naction_from_waypoints(waypoints: ArrayLike, stats: ActionStats = NOMAD_ACTION_STATS) -> jax.Array:
    """Training target: waypoint labels (..., L, 2) in spacing units -> normalised deltas (..., L, 2)."""
    return normalise(get_delta(waypoints), stats)


def get_action(naction: ArrayLike, stats: ActionStats = NOMAD_ACTION_STATS) -> jax.Array:
    """Sampled normalised deltas (..., L, 2) -> waypoints (..., L, 2) in spacing units (unnormalise, then a
    cumulative sum over the L steps), the reference's `get_action`."""
    return jnp.cumsum(unnormalise(naction, stats), axis=-2)


def to_metres(waypoints: ArrayLike, metres_per_unit: float) -> jax.Array:
    """Spacing units -> metres. For a dataset metres_per_unit = metric_waypoint_spacing * waypoint_spacing;
    on the deployed robot it is max_v / frame_rate (`deployment_metres_per_unit`)."""
    return jnp.asarray(waypoints, jnp.float32) * metres_per_unit


def from_metres(waypoints_m: ArrayLike, metres_per_unit: float) -> jax.Array:
    """Metres -> spacing units (the inverse of `to_metres`)."""
    return jnp.asarray(waypoints_m, jnp.float32) / metres_per_unit


def deployment_metres_per_unit(max_v: float = 0.2, frame_rate: float = 4.0) -> float:
    """Metres per spacing unit on the robot: the distance covered at max_v (m/s) in one frame (1/frame_rate s).
    Defaults: the public `robot.yaml` (0.2 m/s, 4 Hz), i.e. 0.05 m."""
    return max_v / frame_rate


def regressed_actions(raw: jax.Array, learn_angle: bool) -> jax.Array:
    """ViNT's and GNM's action head output (B, T, 2 or 4) -> actions: the (dx, dy) deltas summed into waypoints
    and, with angles, the (cos, sin) pair made a unit vector as torch's F.normalize (eps 1e-12), as their public
    `forward` does in place."""
    positions = jnp.cumsum(raw[..., :2], axis=-2)
    if not learn_angle:
        return positions
    angles = raw[..., 2:]
    norm = jnp.sqrt(jnp.sum(jnp.square(angles), axis=-1, keepdims=True))
    return jnp.concatenate([positions, angles / jnp.maximum(norm, 1e-12)], axis=-1)

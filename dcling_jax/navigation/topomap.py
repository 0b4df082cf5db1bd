"""Topological-map navigation: the public NoMaD navigate / explore loop, without ROS.

A topomap is a sequence of N goal images (uint8 (N, H, W, 3)) recorded along a route, node 0 at the start. Each
tick the navigator compares the current observation with a window of nodes around the node it believes it is
closest to, using the policy's predicted temporal distances (in frames):

1. window: nodes `start = max(closest - radius, 0)` to `end = min(closest + radius + 1, goal_node)`, inclusive
   (up to 2 * radius + 2 nodes; the window never looks past the goal node);
2. localise: `closest = start + argmin(distances)`;
3. subgoal: the closest node, or the one after it once its distance is below `close_threshold`, never past the end
   of the window;
4. act: sample `num_samples` trajectories conditioned on the subgoal and execute the first sample's waypoint
   `waypoint_index`, scaled from spacing units to metres by max_v / frame_rate;
5. `reached_goal = (closest == goal_node)`.

With `localization="ground_truth"` (for a benchmark that ranks waypoint policies rather than distance heads) the
window's distances in steps 2-3 are not the policy's but the true ones: each node's recorded position
(`node_positions`, (N, 2) metres) from the robot's (`step(..., position=)`), in frames of max_v / frame_rate metres,
so that the same close_threshold applies. The policy's distances are still computed and reported
(`NavStep.predicted_distances`).

With `fixed_window` (the default) the goal batch is padded to 2 * radius + 2 images by repeating the window's
last node, and the padded distances are dropped: the policy then always sees the same shapes and compiles once,
instead of stalling to compile each new window size (near the start and the end of a route).

The policy interface (`dcling_jax.navigation.policy.Policy` provides it):
- `encode_goals(obs_frames=uint8 (T, H, W, 3), obs_depth=float32 (T, H, W) in [0, 1] or None,
  goal_images=uint8 (G, H, W, 3)) -> (context, distances (G,))`, the context an opaque pytree whose every
  leaf has a leading goal axis G (a (G, 256) array for NoMaD, a dict of them for D-CLING);
- `sample_actions(context, num_samples, key) -> waypoints (G, num_samples, L, 2)` in spacing units (L = 8 for
  NoMaD, 5 for ViNT and GNM);
- `sample(obs_frames, goal_images, goal_mask (G,), num_samples, key, obs_depth=None)
  -> (waypoints (G, num_samples, L, 2), distances (G,))`, used with the goal masked for exploration;
- attributes `needs_depth` (bool), `max_depth_m` (float) and `config.num_obs_frames` (T), used by
  `NavigatorController`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import jax
import numpy as np

from dcling_jax.actions import deployment_metres_per_unit
from dcling_jax.navigation import LOCALIZATIONS


def goal_window(closest: int, radius: int, goal_node: int) -> tuple[int, int]:
    """First and last (inclusive) topomap node the navigator compares against, around node `closest`."""
    return max(closest - radius, 0), min(closest + radius + 1, goal_node)


def localize(distances: np.ndarray, start: int) -> int:
    """Topomap index of the node with the smallest predicted distance; distances (G,) for nodes start..start+G-1."""
    return start + int(np.argmin(distances))


def choose_subgoal(distances: np.ndarray, close_threshold: float) -> int:
    """Window index of the subgoal: the closest node, or the next one once it is nearer than close_threshold
    (frames), clipped to the window."""
    min_idx = int(np.argmin(distances))
    return min(min_idx + int(distances[min_idx] < close_threshold), len(distances) - 1)


@dataclass(frozen=True)
class NavStep:
    """One navigation tick.

    waypoint: (2,) metres, robot frame, the executed waypoint. waypoints: (num_samples, 8, 2) spacing units, every
    trajectory sampled for the subgoal. closest_node, subgoal_node: topomap indices; window_start: topomap index of
    distances[0]; distances: (G,) frames to each window node, those localised on (the policy's prediction, or
    the ground truth); predicted_distances: (G,) the policy's. In an exploration step the topomap fields are None
    and the distances empty.
    """

    waypoint: np.ndarray
    waypoints: np.ndarray
    closest_node: int | None
    subgoal_node: int | None
    window_start: int | None
    distances: np.ndarray
    predicted_distances: np.ndarray
    reached_goal: bool


class Navigator:
    """Stateful topomap navigator (the closest node and the random key persist between steps)."""

    def __init__(
        self,
        policy: Any,
        topomap_images: np.ndarray,
        radius: int = 4,
        close_threshold: float = 3,
        num_samples: int = 8,
        waypoint_index: int = 2,
        max_v: float = 0.2,
        frame_rate: float = 4,
        goal_node: int = -1,
        seed: int = 0,
        fixed_window: bool = True,
        localization: str = "learned",
        node_positions: np.ndarray | None = None,
    ):
        topomap_images = np.asarray(topomap_images)
        if topomap_images.ndim != 4 or topomap_images.shape[-1] != 3 or topomap_images.dtype != np.uint8:
            raise ValueError(
                f"topomap_images must be uint8 (N, H, W, 3), got {topomap_images.dtype} {topomap_images.shape}"
            )
        num_nodes = len(topomap_images)
        if localization not in LOCALIZATIONS:
            raise ValueError(f"localization must be one of {LOCALIZATIONS}, got {localization!r}")
        if localization == "ground_truth":
            node_positions = np.asarray(node_positions, np.float64) if node_positions is not None else None
            if node_positions is None or node_positions.shape != (num_nodes, 2):
                got = None if node_positions is None else node_positions.shape
                raise ValueError(f"ground-truth localisation needs node_positions ({num_nodes}, 2) in metres, got {got}")
        if not -1 <= goal_node < num_nodes:
            raise ValueError(f"goal_node must be -1 (last node) or in [0, {num_nodes}), got {goal_node}")
        self.policy = policy
        self.topomap_images = topomap_images
        self.radius = radius
        self.close_threshold = close_threshold
        self.num_samples = num_samples
        self.waypoint_index = waypoint_index
        self.metres_per_unit = deployment_metres_per_unit(max_v, frame_rate)
        self.goal_node = num_nodes - 1 if goal_node == -1 else goal_node
        self.closest_node = 0
        self.fixed_window = fixed_window
        self.localization = localization
        self.node_positions = node_positions
        self._key = jax.random.key(seed)

    def _next_key(self) -> jax.Array:
        self._key, key = jax.random.split(self._key)
        return key

    def _executed(self, waypoints: np.ndarray) -> np.ndarray:
        return waypoints[0, self.waypoint_index] * np.float32(self.metres_per_unit)

    def step(self, obs_frames: np.ndarray, obs_depth: np.ndarray | None = None, position: np.ndarray | None = None) -> NavStep:
        """One goal-directed tick. obs_frames uint8 (T, H, W, 3), oldest first; obs_depth float32 (T, H, W) in
        [0, 1] (depth / max_depth_m) for policies that read depth, else None; position (2,) metres, the robot's
        true position, for ground-truth localisation."""
        if self.localization == "ground_truth" and position is None:
            raise ValueError("a navigator with ground-truth localisation needs the robot's position in step()")
        start, end = goal_window(self.closest_node, self.radius, self.goal_node)
        goal_images = self.topomap_images[start : end + 1]
        num_goals = len(goal_images)
        if self.fixed_window:
            pad = 2 * self.radius + 2 - num_goals
            goal_images = np.concatenate([goal_images, np.repeat(goal_images[-1:], pad, axis=0)])
        context, distances = self.policy.encode_goals(obs_frames=obs_frames, obs_depth=obs_depth, goal_images=goal_images)
        predicted = np.asarray(distances, np.float32).reshape(-1)[:num_goals]
        distances = predicted
        if self.localization == "ground_truth":
            metres = np.linalg.norm(self.node_positions[start : end + 1] - np.asarray(position, np.float64)[:2], axis=1)
            distances = (metres / self.metres_per_unit).astype(np.float32)
        self.closest_node = localize(distances, start)
        sg_idx = choose_subgoal(distances, self.close_threshold)
        subgoal_context = jax.tree.map(lambda leaf: leaf[sg_idx : sg_idx + 1], context)
        waypoints = np.asarray(self.policy.sample_actions(subgoal_context, self.num_samples, self._next_key()))[0]
        return NavStep(
            waypoint=self._executed(waypoints),
            waypoints=waypoints,
            closest_node=self.closest_node,
            subgoal_node=start + sg_idx,
            window_start=start,
            distances=distances,
            predicted_distances=predicted,
            reached_goal=self.closest_node == self.goal_node,
        )

    def explore_step(self, obs_frames: np.ndarray, obs_depth: np.ndarray | None = None) -> NavStep:
        """One undirected tick (goal masked, as the reference explore script). The masked goal has no effect on
        the output, so the current frame stands in for it. The topomap state is left unchanged."""
        waypoints, _ = self.policy.sample(
            obs_frames,
            np.asarray(obs_frames)[-1:],
            np.ones(1, np.int32),
            self.num_samples,
            self._next_key(),
            obs_depth=obs_depth,
        )
        waypoints = np.asarray(waypoints)[0]
        return NavStep(
            waypoint=self._executed(waypoints),
            waypoints=waypoints,
            closest_node=None,
            subgoal_node=None,
            window_start=None,
            distances=np.zeros(0, np.float32),
            predicted_distances=np.zeros(0, np.float32),
            reached_goal=False,
        )


class NavigatorController:
    """A `Navigator` behind the simulator's controller protocol.

    `reset(topomap)` takes the route's frames (each with `.rgb` uint8 (H, W, 3), `.depth_m` float32 (H, W) metres,
    `.pose`); `act(history)` takes every frame seen so far, oldest first, and returns the waypoint (2,) in metres.
    Until `context_frames` frames (default: the policy's context + 1) have been seen it returns (0, 0) (stand
    still), as the reference waits for a full observation queue. Depth is given to the policy as depth_m /
    policy.max_depth_m clipped to [0, 1]. With
    `localization="ground_truth"` the nodes' positions are their frames' poses and the robot's the last frame's.
    `last_info` holds the last tick's navigation state.
    """

    def __init__(self, policy: Any, context_frames: int | None = None, **navigator_kwargs):
        self.policy = policy
        self.context_frames = context_frames or policy.config.num_obs_frames
        self.navigator_kwargs = navigator_kwargs
        self.navigator: Navigator | None = None
        self.last_info: dict = {}

    @classmethod
    def from_checkpoint(cls, ckpt_dir: str, context_frames: int | None = None, **navigator_kwargs) -> NavigatorController:
        """Load `Policy.from_checkpoint(ckpt_dir)`; navigator_kwargs go to `Navigator` on every reset."""
        from dcling_jax.navigation.policy import Policy

        return cls(Policy.from_checkpoint(ckpt_dir), context_frames=context_frames, **navigator_kwargs)

    def reset(self, topomap: list) -> None:
        if not topomap:
            raise ValueError("reset needs a topomap of at least one frame")
        images = np.stack([np.asarray(frame.rgb, np.uint8) for frame in topomap])
        positions = np.stack([np.asarray(frame.pose, np.float64)[:2] for frame in topomap])
        self.navigator = Navigator(self.policy, images, node_positions=positions, **self.navigator_kwargs)
        self.last_info = {}

    def _depth(self, frames: list) -> np.ndarray | None:
        if not self.policy.needs_depth:
            return None
        depth_m = np.stack([np.asarray(frame.depth_m, np.float32) for frame in frames])
        return np.clip(depth_m / np.float32(self.policy.max_depth_m), 0.0, 1.0)

    def act(self, history: list) -> np.ndarray:
        if self.navigator is None:
            raise RuntimeError("NavigatorController.act called before reset(topomap)")
        if len(history) < self.context_frames:
            self.last_info = {"waiting_for_frames": self.context_frames - len(history)}
            return np.zeros(2, np.float32)
        frames = history[-self.context_frames :]
        obs = np.stack([np.asarray(frame.rgb, np.uint8) for frame in frames])
        step = self.navigator.step(obs, self._depth(frames), position=np.asarray(frames[-1].pose)[:2])
        self.last_info = {
            "closest_node": step.closest_node,
            "subgoal_node": step.subgoal_node,
            "distances": step.distances,
            "predicted_distances": step.predicted_distances,
            "waypoints": step.waypoints,
            "reached_goal": step.reached_goal,
        }
        return step.waypoint

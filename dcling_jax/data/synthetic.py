"""A small synthetic dataset with known geometry, for tests and benchmarks.

Trajectories (positions in metres, yaw in radians, one frame per `step_m` metres of travel):
- "straight": heading `heading` (default 0.3 rad) from (1, 2), moving `step_m` per frame.
- "turn_left": a circle of radius `radius_m` turning left (yaw increases), starting at the origin facing +x.
- "short": a straight trajectory shorter than the context, so it contributes no samples.

Every frame is a flat colour that encodes which trajectory and frame it is: R = 40 * (trajectory number + 1),
G = 6 * frame (< 43 frames), B = 128, which survives JPEG compression and resizing to within a few grey levels
(`decode_frame_id` reads it back). Depth, when written, is a flat 1 + 0.1 * frame metres.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from dcling_jax.data.format import write_split, write_trajectory

TRAJECTORY_NAMES = ("straight", "turn_left", "short")


def straight_positions(n: int, step_m: float, heading: float, start=(1.0, 2.0)) -> tuple[np.ndarray, np.ndarray]:
    """Positions (n, 2) and yaw (n,) of a straight line."""
    s = np.arange(n) * step_m
    positions = np.array(start) + s[:, None] * np.array([np.cos(heading), np.sin(heading)])
    return positions, np.full(n, heading)


def turn_positions(n: int, step_m: float, radius_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Positions (n, 2) and yaw (n,) of a left turn on a circle through the origin, starting along +x."""
    yaw = np.arange(n) * step_m / radius_m
    positions = radius_m * np.stack([np.sin(yaw), 1.0 - np.cos(yaw)], axis=1)
    return positions, yaw


def frame_colours(trajectory_number: int, n: int, height: int, width: int) -> np.ndarray:
    """uint8 (n, height, width, 3) flat frames encoding (trajectory, frame)."""
    colours = np.stack([np.full(n, 40 * (trajectory_number + 1)), 6 * np.arange(n), np.full(n, 128)], axis=1)
    return np.broadcast_to(colours[:, None, None, :], (n, height, width, 3)).astype(np.uint8)


def decode_frame_id(frame: np.ndarray) -> tuple[int, int]:
    """(trajectory number, frame index) of a frame made by `frame_colours` (any size, uint8 (..., 3))."""
    mean = frame.reshape(-1, 3).mean(axis=0)
    return int(round(mean[0] / 40.0)) - 1, int(round(mean[1] / 6.0))


def write_synthetic_dataset(
    root: str | Path,
    *,
    length: int = 40,
    short_length: int = 3,
    step_m: float = 0.25,
    heading: float = 0.3,
    radius_m: float = 2.0,
    size: tuple[int, int] = (160, 120),
    with_depth: bool = True,
) -> tuple[Path, Path]:
    """Write the three trajectories under root/data and a split under root/splits whose train and test folders
    both list all three. Returns (data_folder, split_root). size is (width, height)."""
    if length > 43:
        raise ValueError("length must be at most 43 so that frame ids fit the green channel")
    data_folder = Path(root) / "data"
    geometry = {
        "straight": straight_positions(length, step_m, heading),
        "turn_left": turn_positions(length, step_m, radius_m),
        "short": straight_positions(short_length, step_m, 0.0),
    }
    width, height = size
    for number, name in enumerate(TRAJECTORY_NAMES):
        positions, yaw = geometry[name]
        n = len(positions)
        depth = np.broadcast_to((1.0 + 0.1 * np.arange(n))[:, None, None], (n, height, width)) if with_depth else None
        write_trajectory(data_folder, name, frame_colours(number, n, height, width), positions, yaw, depth, "synthetic")
    split_root = Path(root) / "splits"
    write_split(split_root / "train", list(TRAJECTORY_NAMES))
    write_split(split_root / "test", list(TRAJECTORY_NAMES))
    return data_folder, split_root


def random_batch(config, batch: int, seed: int) -> dict[str, np.ndarray]:
    """A random training batch in the shapes the data loader gives for a model config (every goal and action
    present), for tests and benchmarks: uint8 images, depth in [0, 1], cumulative actions in spacing units (with
    `learn_angle`, ViNT's and GNM's, followed by the cosine and sine of a heading)."""
    rng = np.random.default_rng(seed)
    w, h = config.image_size
    t = config.num_obs_frames
    out = {
        "obs_frames": rng.integers(0, 256, (batch, t, h, w, 3), dtype=np.uint8),
        "goal_image": rng.integers(0, 256, (batch, h, w, 3), dtype=np.uint8),
        "obs_depth": rng.uniform(0.0, 1.0, (batch, t, h, w)).astype(np.float32),
        "actions": np.cumsum(rng.uniform(0.0, 1.0, (batch, config.len_traj_pred, 2)), axis=1).astype(np.float32),
        "distance": rng.integers(0, 20, (batch,), dtype=np.int32),
        "action_mask": np.ones((batch,), np.float32),
    }
    if getattr(config, "learn_angle", False):
        heading = rng.uniform(-np.pi, np.pi, (batch, config.len_traj_pred, 1))
        out["actions"] = np.concatenate([out["actions"], np.cos(heading), np.sin(heading)], axis=-1).astype(np.float32)
    return out

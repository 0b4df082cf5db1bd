"""Training samples with the semantics of the public `ViNT_Dataset` (NOMAD_SPEC section 7).

Index: in a trajectory of N frames, the current time t runs over [context_size*ws, N - end_slack - len_traj_pred*ws)
(ws = waypoint_spacing, in frames), and the largest goal offset is max_goal = min(max_dist_cat, (N - t - 1) // ws).
The reference writes min(max_dist_cat*ws, N - t - 1), which for ws > 1 can put the goal past the end (its Q12);
for ws = 1, the default, the two agree.

Goal: offset ~ uniform{min_dist_cat, ..., max_goal}. Offset 0 makes a *negative*: the goal is a uniformly drawn
(trajectory, frame) of the whole split (possibly the same trajectory) with distance label max_dist_cat; otherwise
goal time = t + offset*ws and distance = offset. action_mask = min_action_distance < distance < max_action_distance
and not negative.

Actions: positions p and yaw at t, t+ws, ..., t+len_traj_pred*ws, in the robot frame at t
(x forward = dx cos + dy sin, y left = -dx sin + dy cos), rows 1.. kept, divided by metric_waypoint_spacing * ws.
With `learn_angle` (ViNT and GNM) each row also holds the cosine and sine of the heading change since t, as the
public dataset's `learn_angle` gives them: (x, y, cos, sin).
goal_pos is the same transform of the *current* trajectory's position at min(goal time, N-1), also for negatives
(as the reference does).

Sample (numpy): obs_frames uint8 (context_size+1, H, W, 3) oldest first, goal_image uint8 (H, W, 3), actions
float32 (len_traj_pred, 2) (4 with `learn_angle`), distance int32, action_mask float32, goal_pos float32 (2,),
dataset_index int32, and
with depth obs_depth float32 (context_size+1, H, W): metric depth in metres / max_depth_m clipped to [0, 1];
relative depth as stored, (value - 1) / 65534; no reading = 0 in both. Images are `images.load_frame`
(4:3 crop + PIL bicubic), not ImageNet-normalised.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from dcling_jax.data import format as fmt
from dcling_jax.data.config import DatasetSpec
from dcling_jax.data.images import load_frame, resize_depth


@dataclasses.dataclass(frozen=True)
class SampleConfig:
    """What a sample holds. Distances in frames / waypoint_spacing; image_size is (width, height)."""

    context_size: int = 3
    len_traj_pred: int = 8
    image_size: tuple[int, int] = (96, 96)
    min_dist_cat: int = 0
    max_dist_cat: int = 20
    min_action_distance: int = 3
    max_action_distance: int = 20
    with_depth: bool = False
    max_depth_m: float = 10.0
    learn_angle: bool = False


@dataclasses.dataclass(frozen=True)
class Trajectory:
    """One trajectory's odometry: positions float64 (N, 2) m, yaw float64 (N,) rad; depth kind or None."""

    name: str
    folder: str
    positions: np.ndarray
    yaw: np.ndarray
    depth_kind: str | None


@dataclasses.dataclass(frozen=True)
class SplitIndex:
    """The samples of one dataset split: rows (trajectory, t, max_goal) and goal candidates (trajectory, frame)."""

    spec: DatasetSpec
    trajectories: list[Trajectory]
    samples: np.ndarray
    goals: np.ndarray

    def __len__(self) -> int:
        return len(self.samples)


def build_index(spec: DatasetSpec, split: str, config: SampleConfig) -> SplitIndex:
    """Read traj_names.txt and every traj_data.pkl of the split and list its samples."""
    spec.metres_per_unit()  # a dataset without its metric spacing is refused before any file is read
    split_folder = spec.split_folder(split)
    names = fmt.read_split(split_folder)
    if not names:
        raise fmt.DatasetError(Path(split_folder) / fmt.SPLIT_FILE, f"empty split of dataset {spec.name}")
    ws = spec.waypoint_spacing
    trajectories, samples, goals = [], [], []
    for k, name in enumerate(names):
        folder = Path(spec.data_folder) / name
        positions, yaw = fmt.read_traj_data(folder)
        meta = fmt.read_depth_meta(folder)
        if config.with_depth and meta is None:
            raise fmt.DatasetError(folder, f"dataset {spec.name} has no depth ({fmt.DEPTH_META}) but depth was asked for; "
                                   "run `dcling data add-depth` on it or train without depth")
        trajectories.append(Trajectory(name, str(folder), positions, yaw, meta.kind if meta else None))
        n = len(positions)
        goals += [(k, frame) for frame in range(n)]
        for t in range(config.context_size * ws, n - spec.end_slack - config.len_traj_pred * ws):
            max_goal = min(config.max_dist_cat, (n - t - 1) // ws)
            if max_goal >= config.min_dist_cat:
                samples.append((k, t, max_goal))
    return SplitIndex(spec, trajectories, np.array(samples, np.int64).reshape(-1, 3), np.array(goals, np.int64).reshape(-1, 2))


def to_local(points: np.ndarray, origin: np.ndarray, yaw: float) -> np.ndarray:
    """World xy (..., 2) -> the frame at `origin` with heading `yaw`: x forward, y left."""
    c, s = np.cos(yaw), np.sin(yaw)
    return (points - origin) @ np.array([[c, -s], [s, c]])


def compute_actions(traj: Trajectory, t: int, goal_time: int, len_traj_pred: int, waypoint_spacing: int,
                    metres_per_unit: float, learn_angle: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Waypoint labels float32 (len_traj_pred, 2), with `learn_angle` (len_traj_pred, 4) (the heading change's
    cosine and sine after the position), and goal_pos float32 (2,); positions in units of metric_waypoint_spacing
    * ws (`metres_per_unit`)."""
    times = np.arange(t, t + len_traj_pred * waypoint_spacing + 1, waypoint_spacing)
    waypoints = to_local(traj.positions[times], traj.positions[t], traj.yaw[t])[1:] / metres_per_unit
    if learn_angle:
        turn = traj.yaw[times[1:]] - traj.yaw[t]
        waypoints = np.concatenate([waypoints, np.cos(turn)[:, None], np.sin(turn)[:, None]], axis=-1)
    goal_pos = to_local(traj.positions[min(goal_time, len(traj.positions) - 1)], traj.positions[t], traj.yaw[t])
    return waypoints.astype(np.float32), (goal_pos / metres_per_unit).astype(np.float32)


def draw_goal(index: SplitIndex, row: int, rng: np.random.Generator, config: SampleConfig) -> tuple[int, int, int, bool]:
    """(goal trajectory, goal frame, distance label, is_negative) for sample `row`."""
    k, t, max_goal = (int(v) for v in index.samples[row])
    offset = int(rng.integers(config.min_dist_cat, max_goal + 1))
    if offset == 0:
        goal_k, goal_time = (int(v) for v in index.goals[rng.integers(len(index.goals))])
        return goal_k, goal_time, config.max_dist_cat, True
    return k, t + offset * index.spec.waypoint_spacing, offset, False


def load_depth(traj: Trajectory, frame: int, config: SampleConfig) -> np.ndarray:
    """float32 (H, W) depth of one frame, scaled to [0, 1] as the module docstring says."""
    raw = resize_depth(fmt.read_depth_png(fmt.depth_path(Path(traj.folder), frame)), config.image_size)
    if traj.depth_kind == "metric":
        scaled = raw / (1000.0 * config.max_depth_m)
    else:
        scaled = (raw - 1.0) / (fmt.MAX_DEPTH_PNG - 1.0)
    return np.where(raw > 0, np.clip(scaled, 0.0, 1.0), 0.0).astype(np.float32)


def make_sample(index: SplitIndex, row: int, rng: np.random.Generator, config: SampleConfig, dataset_index: int) -> dict:
    """The training sample for row `row` of `index`, drawing the goal from `rng`."""
    k, t, _ = (int(v) for v in index.samples[row])
    ws = index.spec.waypoint_spacing
    traj = index.trajectories[k]
    goal_k, goal_time, distance, negative = draw_goal(index, row, rng, config)
    context = range(t - config.context_size * ws, t + 1, ws)
    folder = Path(traj.folder)
    obs = np.stack([load_frame(fmt.frame_path(folder, i), config.image_size) for i in context])
    goal_image = load_frame(fmt.frame_path(Path(index.trajectories[goal_k].folder), goal_time), config.image_size)
    actions, goal_pos = compute_actions(traj, t, goal_time, config.len_traj_pred, ws, index.spec.metres_per_unit(),
                                        config.learn_angle)
    action_mask = config.min_action_distance < distance < config.max_action_distance and not negative
    sample = {
        "obs_frames": obs,
        "goal_image": goal_image,
        "actions": actions,
        "distance": np.int32(distance),
        "action_mask": np.float32(action_mask),
        "goal_pos": goal_pos,
        "dataset_index": np.int32(dataset_index),
        "sample_row": np.int32(row),
    }
    if config.with_depth:
        sample["obs_depth"] = np.stack([load_depth(traj, i, config) for i in context])
    return sample

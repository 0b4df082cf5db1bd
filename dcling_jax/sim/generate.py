"""Demonstration datasets from the simulator, in the project's dataset format with metric depth.

Recording: one frame every 1 / RATE_HZ seconds while the expert drives at up to EXPERT_SPEED_M_S, so the
metric waypoint spacing (metres per frame, NoMaD's `metric_waypoint_spacing`) is
METRIC_WAYPOINT_SPACING_M = EXPERT_SPEED_M_S / RATE_HZ = 0.45 / 3 = 0.15 m. Positions (N, 2) are world metres,
yaw (N,) radians, frames uint8 (N, H, W, 3) at `image_size` (W, H), depth float32 metres, planar.

Output of `generate_dataset(domain, n, seed, out)`:
```
out/<dataset>/<traj>/...          the trajectories (`dcling_jax.data.format`); <dataset> = sim_<domain>
out/splits/{train,test}/traj_names.txt   seeded split (a single trajectory goes to train)
out/data_config.yaml              {<dataset>: {metric_waypoint_spacing: 0.15, ...}, action_stats: {min, max}}
```
Trajectory i uses the scene seeded by (seed, i, domain); the same seed gives the same dataset.
"""

from __future__ import annotations

import math
import os
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import yaml
from tqdm import tqdm

from dcling_jax.errors import UserError
from dcling_jax.sim.expert import Expert, NoRouteError, Planner
from dcling_jax.sim.robot import MAX_V, World, integrate
from dcling_jax.sim.scenes import DOMAINS, ROBOT_RADIUS_M, Scene, make_domain_scene, rasterize

RATE_HZ = 3.0
EXPERT_SPEED_M_S = MAX_V
METRIC_WAYPOINT_SPACING_M = EXPERT_SPEED_M_S / RATE_HZ
SUBSTEPS = 4  # collision checks per control period
MAX_ROUTE_TRIES = 20


@dataclass
class Drive:
    """A recorded drive: poses (N, 3) at the frame times, frames (N, H, W, 3) uint8, depth (N, H, W) float32."""

    poses: np.ndarray
    rgb: np.ndarray
    depth_m: np.ndarray
    reached: bool
    min_clearance_m: float


def dataset_name(domain: str) -> str:
    return "sim_" + domain.replace("-", "_")


def sample_route(scene: Scene, rng: np.random.Generator, min_len_m: float = 4.0, max_len_m: float = 15.0):
    """(start pose (3,), goal (2,), planner) for a random route of min_len_m..max_len_m along the planner's field."""
    grid = rasterize(scene, 0.1)
    clear = cv2.distanceTransform((~grid.occupied).astype(np.uint8), cv2.DIST_L2, 5) * grid.resolution
    centres = grid.cell_centers()
    people = np.array([p.position(0.0) for p in scene.people]).reshape(-1, 2)
    open_cells = centres[clear > ROBOT_RADIUS_M + 0.45]
    for _ in range(MAX_ROUTE_TRIES):
        goal = open_cells[int(rng.integers(len(open_cells)))]
        try:
            planner = Planner(scene, goal, rng, diversity=1.5)
        except NoRouteError:
            continue
        cost = planner.cost_at(open_cells)
        ok = (cost > min_len_m) & (cost < max_len_m)
        if len(people):
            ok &= np.min(np.linalg.norm(open_cells[:, None] - people[None], axis=-1), axis=1) > 1.5
        if not ok.any():
            continue
        start = open_cells[rng.choice(np.flatnonzero(ok))]
        angles = np.linspace(-np.pi, np.pi, 16, endpoint=False)
        probe = start + 0.6 * np.stack([np.cos(angles), np.sin(angles)], axis=-1)
        heading = angles[int(np.argmin(planner.cost_at(probe)))] + rng.uniform(-0.6, 0.6)
        return np.array([start[0], start[1], heading]), goal, planner
    raise NoRouteError(f"no route of {min_len_m}-{max_len_m} m found in scene {scene.name!r} after {MAX_ROUTE_TRIES} tries")


def drive_expert(world: World, expert: Expert, start, max_time_s: float, render: bool = True) -> Drive:
    """Drive the expert from `start` (time 0) until it reaches the goal or max_time_s, one frame per 1 / RATE_HZ."""
    dt = 1.0 / RATE_HZ
    pose = np.asarray(start, dtype=np.float64)
    t = 0.0
    poses, rgbs, depths = [], [], []
    min_clear = math.inf
    world.set_state(pose, t)
    while True:
        poses.append(pose.copy())
        if render:
            rgb, depth = world.render()
            rgbs.append(rgb)
            depths.append(depth)
        if expert.at_goal(pose) or t >= max_time_s:
            break
        v, w = expert.command(pose, t, dt)
        for _ in range(SUBSTEPS):
            pose = integrate(pose, v, w, dt / SUBSTEPS)
            t += dt / SUBSTEPS
            world.set_state(pose, t)
            min_clear = min(min_clear, world.clearance())
    h, w_ = world.scene.camera.image_size[1], world.scene.camera.image_size[0]
    return Drive(
        poses=np.array(poses),
        rgb=np.array(rgbs, dtype=np.uint8).reshape(-1, h, w_, 3) if render else np.zeros((0, h, w_, 3), np.uint8),
        depth_m=np.array(depths, dtype=np.float32).reshape(-1, h, w_) if render else np.zeros((0, h, w_), np.float32),
        reached=expert.at_goal(pose),
        min_clearance_m=float(min_clear),
    )


def record_trajectory(domain: str, seed: int, index: int, image_size=(160, 120), max_time_s: float = 90.0) -> Drive:
    """One successful, collision-free demonstration in the scene seeded by (seed, index)."""
    for attempt in range(MAX_ROUTE_TRIES):
        scene_seed = int(np.random.SeedSequence([seed, index, attempt, DOMAINS.index(domain)]).generate_state(1)[0])
        rng = np.random.default_rng(scene_seed)
        scene = make_domain_scene(domain, scene_seed).with_image_size(tuple(image_size))
        try:
            start, _, planner = sample_route(scene, rng)
        except NoRouteError:
            continue
        world = World(scene)
        try:
            drive = drive_expert(world, Expert(planner, scene.people), start, max_time_s)
        finally:
            world.close()
        if drive.reached and drive.min_clearance_m > 0.0 and len(drive.poses) >= 12:
            return drive
    raise RuntimeError(f"domain {domain}: no successful demonstration for seed {seed}, trajectory {index}")


def generate_dataset(
    domain: str, n_trajectories: int, seed: int, out_dir, image_size=(160, 120), train_fraction: float = 0.8, progress: bool = True
) -> Path:
    """Write `n_trajectories` demonstrations of `domain` with depth, the splits and data_config.yaml. Returns the
    dataset folder (out_dir/sim_<domain>).

    `out_dir` must be new or an empty folder (UserError otherwise, before anything is written): writing into an
    existing dataset would leave its other frames, splits and config mixed with the new ones. The dataset is
    written into a hidden folder beside `out_dir` and renamed to `out_dir` when complete, so an interrupted run
    leaves no half dataset behind (a rerun starts afresh) and the hidden folder is removed on any error."""
    from dcling_jax.data.format import check_train_fraction

    out_dir = Path(os.path.abspath(out_dir))  # normalised, so that its parent (the staging place) lies outside it
    if n_trajectories < 1:
        raise UserError(f"the number of trajectories (--trajectories) must be at least 1, got {n_trajectories}")
    check_train_fraction(train_fraction)
    if out_dir.is_symlink() or (out_dir.exists() and not (out_dir.is_dir() and not any(out_dir.iterdir()))):
        raise UserError(
            f"{out_dir} already exists and is not an empty folder; the simulator writes a whole new dataset, "
            "so name a new or empty folder (nothing was changed)"
        )
    out_dir.parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=f".{out_dir.name}.partial-", dir=out_dir.parent))
    try:
        dataset = staging / "dataset"  # not mkdtemp's own folder (mode 0700): the dataset gets the usual permissions
        _write_dataset(dataset, domain, n_trajectories, seed, image_size, train_fraction, progress)
        if out_dir.is_dir():
            out_dir.rmdir()  # empty (checked above); fails, changing nothing, if something was put there meanwhile
        dataset.rename(out_dir)
    finally:
        shutil.rmtree(staging)
    return out_dir / dataset_name(domain)


def _write_dataset(out_dir: Path, domain: str, n_trajectories: int, seed: int, image_size, train_fraction: float, progress: bool) -> None:
    """The work of `generate_dataset`, into the new folder `out_dir`."""
    from dcling_jax.actions import NOMAD_ACTION_STATS
    from dcling_jax.data.format import make_split, write_trajectory

    name = dataset_name(domain)
    data_folder = out_dir / name
    deltas = []
    for i in tqdm(range(n_trajectories), desc=f"generating {name}", unit="traj", disable=not progress):
        drive = record_trajectory(domain, seed, i, image_size)
        write_trajectory(
            data_folder, f"{name}_{i:05d}", drive.rgb, drive.poses[:, :2], drive.poses[:, 2], drive.depth_m, depth_source="simulator"
        )
        deltas.append(_local_deltas(drive.poses) / METRIC_WAYPOINT_SPACING_M)
    make_split(data_folder, out_dir / "splits", train_fraction=train_fraction if n_trajectories > 1 else 1.0, seed=seed)
    d = np.concatenate(deltas)
    config = {
        name: {
            "metric_waypoint_spacing": float(METRIC_WAYPOINT_SPACING_M),
            "rate_hz": RATE_HZ,
            "camera": _camera_block(domain, image_size),
            "observed_delta_min": [float(v) for v in d.min(axis=0)],
            "observed_delta_max": [float(v) for v in d.max(axis=0)],
        },
        "action_stats": NOMAD_ACTION_STATS.to_dict(),
    }
    (out_dir / "data_config.yaml").write_text(yaml.safe_dump(config, sort_keys=False))


def _camera_block(domain: str, image_size) -> dict:
    cam = make_domain_scene(domain, 0).camera
    return {"kind": cam.kind, "hfov_deg": cam.hfov_deg, "height_m": cam.height_m, "image_size": list(image_size)}


def _local_deltas(poses: np.ndarray) -> np.ndarray:
    """Per-frame (dx, dy) steps in the robot frame of the earlier pose (metres), (N - 1, 2)."""
    d = np.diff(poses[:, :2], axis=0)
    c, s = np.cos(poses[:-1, 2]), np.sin(poses[:-1, 2])
    return np.stack([d[:, 0] * c + d[:, 1] * s, -d[:, 0] * s + d[:, 1] * c], axis=-1)

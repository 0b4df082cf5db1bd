"""Closed-loop episodes in the paper's scenarios: topological map, controller in the loop, metrics, plots.

Map: the expert drives the route once in the scene as the map knows it (no unmapped obstacles, no people),
and a frame is kept every `node_spacing_m` metres of path plus the last one (the goal), as the public
create_topomap keeps images at a fixed interval. The default, NODE_SPACING_M, is one second of the expert's
driving (0.45 m), as the public topomap keeps one image per second; at 1.0 m the navigator's close threshold (3
frames = 0.45 m) is shorter than a node gap and the goal is declared about a metre early.

Episode: the controller gets `reset(topomap)` and then, every 1 / RATE_HZ seconds, `act(history)` with the last
`context_frames` frames (the controller's attribute, CONTEXT_FRAMES = 4 without one: NoMaD's context + 1; ViNT
and GNM see 6; oldest first, the first frame repeated until that many exist) and returns a waypoint (2,) in metres
in the robot frame (x forward, y left). The robot follows it with `follow_waypoint` within 0.45 m/s and 1.0 rad/s,
checked SUBSTEPS times per period. A controller may expose `last_info` (a dict, copied per step) and declare
`last_info["reached_goal"]`, which ends the episode.

Safety: when the clearance drops below SAFETY_CLEARANCE_M the robot is stopped and an intervention counted;
the operator then takes over past what stopped it, as a person does who drives the robot around an obstacle and
hands control back: the robot is put at the first pose of the mapped route, from the one nearest it onwards,
with a safe clearance, and the episode continues. So each obstacle a policy does not avoid costs one
intervention (putting it back at the nearest safe pose instead, in front of the same obstacle, made every
policy that fails once fail until the cap). A negative clearance (overlap) is a collision. The episode ends when
the robot comes within GOAL_RADIUS_M / 2 of the goal, when the controller declares the goal, at the time limit
(3 x the expert's time on the mapped route + 30 s, or `max_steps`), or after MAX_INTERVENTIONS. Success = within GOAL_RADIUS_M of the goal at the end,
with no collision and no intervention.

Reference controllers, for the two reference rows of a closed-loop table: `ExpertController("demonstrator")`,
the expert that recorded the demonstrations (the map, the people, unmapped objects discovered within 2.5 m: the
upper bound a policy that imitates it can reach), `ExpertController("map")`, the same expert blind to what the
map lacks (it drives along the mapped route: the lower bound, what a policy that ignores its camera gets); the
two rows are named in `dcling_jax.sim.REFERENCE_CONTROLLERS`. `StraightController` drives straight ahead.

Summary statistics over trials: success rate with its 95 % Wilson score interval (`wilson_ci95`), interventions
per trial with a Student-t 95 % interval (`mean_ci95`).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from tqdm import tqdm

from dcling_jax.sim.expert import Expert, Planner
from dcling_jax.sim.generate import EXPERT_SPEED_M_S, RATE_HZ, SUBSTEPS, drive_expert
from dcling_jax.sim.robot import Frame, World, follow_waypoint, integrate
from dcling_jax.sim.scenarios import SCENARIOS, make_scenario_scene
from dcling_jax.sim.scenes import Scene

CONTEXT_FRAMES = 4
SAFETY_CLEARANCE_M = 0.08
GOAL_RADIUS_M = 1.0
MAX_INTERVENTIONS = 10
NODE_SPACING_M = EXPERT_SPEED_M_S * 1.0  # one second of driving
EXPERT_KNOWLEDGE = ("demonstrator", "map")


class ExpertController:
    """The expert as a controller (ground-truth pose, no camera), knowing `knows` of the world (EXPERT_KNOWLEDGE,
    see the module's docstring). `bind_world` gives it the episode's world before `reset`."""

    def __init__(self, knows: str = "demonstrator"):
        if knows not in EXPERT_KNOWLEDGE:
            raise ValueError(f"knows must be one of {EXPERT_KNOWLEDGE}, got {knows!r}")
        self.knows = knows
        self.expert: Expert | None = None
        self.world: World | None = None
        self.last_info: dict = {}

    def bind_world(self, world: World) -> None:
        scene = world.scene
        self.world = world
        mapped = scene.mapped()
        unmapped = [o for o in scene.boxes + scene.cylinders if not o.in_map]
        if self.knows == "demonstrator":
            self.expert = Expert(Planner(mapped, scene.goal), scene.people, unmapped)
        else:
            self.expert = Expert(Planner(mapped, scene.goal))

    def reset(self, topomap: list[Frame]) -> None:
        self.last_info = {}

    def act(self, history: list[Frame]) -> np.ndarray:
        if self.expert is None:
            raise RuntimeError("ExpertController needs bind_world(world) before act()")
        dt = 1.0 / RATE_HZ
        pose = history[-1].pose
        v, w = self.expert.command(pose, self.world.time, dt)
        self.last_info = {"reached_goal": self.expert.at_goal(pose)}
        if v <= 0.0:
            return np.array([0.0, math.copysign(0.1, w) if w else 0.0])
        dx = v * dt
        return np.array([dx, dx * math.tan(w * dt)])


class StraightController:
    """Drives straight ahead at full speed, whatever it sees."""

    last_info: dict = {}

    def reset(self, topomap: list[Frame]) -> None:
        pass

    def act(self, history: list[Frame]) -> np.ndarray:
        return np.array([1.0, 0.0])


@dataclass
class Trial:
    success: bool
    reached_goal: bool
    interventions: int
    collisions: int
    path_length_m: float
    time_s: float
    steps: int
    trajectory: np.ndarray  # (T, 3) poses
    collision_points: list = field(default_factory=list)
    intervention_points: list = field(default_factory=list)
    infos: list = field(default_factory=list)


def build_topomap(scene: Scene, node_spacing_m: float = NODE_SPACING_M) -> tuple[list[Frame], np.ndarray, float]:
    """(topomap frames, the mapped route's poses (N, 3), the expert's time on it in seconds)."""
    mapped = scene.mapped()
    world = World(mapped)
    try:
        drive = drive_expert(world, Expert(Planner(mapped, mapped.goal), ()), mapped.start, max_time_s=600.0, render=False)
        if not drive.reached:
            raise RuntimeError(f"scenario {scene.name}: the expert did not reach the goal on the mapped route")
        s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(drive.poses[:, :2], axis=0), axis=1))])
        keep, next_s = [], 0.0
        for i, si in enumerate(s):
            if si >= next_s:
                keep.append(i)
                next_s = si + node_spacing_m
        if keep[-1] != len(s) - 1:
            keep.append(len(s) - 1)
        frames = []
        for i in keep:
            world.set_state(drive.poses[i], i / RATE_HZ)
            rgb, depth = world.render()
            frames.append(Frame(rgb, depth, drive.poses[i].copy()))
    finally:
        world.close()
    return frames, drive.poses, (len(drive.poses) - 1) / RATE_HZ


def _nudge(world: World, route: np.ndarray) -> np.ndarray:
    """The operator's correction: the first pose of the mapped route, from the one nearest the robot onwards, with
    a safe clearance (past the obstacle that stopped it); the nearest safe pose if none ahead is safe."""
    distances = np.linalg.norm(route[:, :2] - world.pose[:2], axis=1)
    nearest = int(np.argmin(distances))
    for i in list(range(nearest, len(route))) + list(np.argsort(distances)):
        world.set_state(route[i])
        if world.clearance() > 2 * SAFETY_CLEARANCE_M + 0.1:
            return route[i].copy()
    return route[0].copy()


def run_episode(scene: Scene, controller, topomap: list[Frame], route: np.ndarray, time_limit_s: float, max_steps: int | None = None) -> Trial:
    world = World(scene)
    try:
        if hasattr(controller, "bind_world"):
            controller.bind_world(world)
        controller.reset(topomap)
        dt = 1.0 / RATE_HZ
        pose = np.asarray(scene.start, dtype=np.float64)
        t, steps, length = 0.0, 0, 0.0
        interventions, collisions = 0, 0
        poses, collision_pts, intervention_pts, infos = [pose.copy()], [], [], []
        history: list[Frame] = []
        frames = getattr(controller, "context_frames", CONTEXT_FRAMES)
        goal = np.asarray(scene.goal)
        world.set_state(pose, t)
        while t < time_limit_s and (max_steps is None or steps < max_steps) and interventions < MAX_INTERVENTIONS:
            rgb, depth = world.render()
            history = (history + [Frame(rgb, depth, pose.copy())])[-frames:]
            padded = [history[0]] * (frames - len(history)) + history
            waypoint = np.asarray(controller.act(padded), dtype=np.float64).reshape(2)
            info = dict(getattr(controller, "last_info", None) or {})
            infos.append(info)
            steps += 1
            if info.get("reached_goal"):
                break
            v, w = follow_waypoint(waypoint, dt)
            for _ in range(SUBSTEPS):
                new = integrate(pose, v, w, dt / SUBSTEPS)
                t += dt / SUBSTEPS
                world.set_state(new, t)
                length += float(np.linalg.norm(new[:2] - pose[:2]))
                pose = new
                clearance = world.clearance()
                if clearance < 0.0:
                    collisions += 1
                    collision_pts.append(pose[:2].copy())
                if clearance < SAFETY_CLEARANCE_M:
                    interventions += 1
                    intervention_pts.append(pose[:2].copy())
                    pose = _nudge(world, route)
                    world.set_state(pose, t)
                    history = []
                    break
            poses.append(pose.copy())
            if float(np.linalg.norm(pose[:2] - goal)) < GOAL_RADIUS_M / 2:
                break
        reached = float(np.linalg.norm(pose[:2] - goal)) < GOAL_RADIUS_M
        return Trial(
            success=reached and collisions == 0 and interventions == 0,
            reached_goal=reached,
            interventions=interventions,
            collisions=collisions,
            path_length_m=length,
            time_s=t,
            steps=steps,
            trajectory=np.array(poses),
            collision_points=collision_pts,
            intervention_points=intervention_pts,
            infos=infos,
        )
    finally:
        world.close()


def mean_ci95(values) -> tuple[float, float | None, float | None]:
    """Mean and the Student-t 95% confidence interval of the mean (None for fewer than 2 values)."""
    from scipy import stats

    x = np.asarray(values, dtype=np.float64)
    mean = float(x.mean())
    if len(x) < 2:
        return mean, None, None
    half = float(stats.t.ppf(0.975, len(x) - 1) * x.std(ddof=1) / math.sqrt(len(x)))
    return mean, mean - half, mean + half


def wilson_ci95(successes: int, trials: int) -> tuple[float, float]:
    """The 95 % Wilson score interval of a success rate (successes of trials); (0, 1) for no trials."""
    if trials == 0:
        return 0.0, 1.0
    z = 1.959963984540054
    p = successes / trials
    centre = (p + z * z / (2 * trials)) / (1 + z * z / trials)
    half = z / (1 + z * z / trials) * math.sqrt(p * (1 - p) / trials + z * z / (4 * trials * trials))
    return max(0.0, centre - half), min(1.0, centre + half)


def plot_trial(path: Path, scene: Scene, route: np.ndarray, topomap: list[Frame], trial: Trial, title: str) -> None:
    """Top view: walls and furniture (mapped grey, unmapped red), people's paths, route, map nodes, trajectory."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Circle, Polygon

    xmin, ymin, xmax, ymax = scene.bounds
    fig, ax = plt.subplots(figsize=(max(4.0, min(12.0, (xmax - xmin) / 2)), max(3.0, min(9.0, (ymax - ymin) / 2 + 1))))
    for b in scene.boxes:
        ax.add_patch(Polygon(b.corners(), closed=True, color="0.45" if b.in_map else "tab:red", alpha=0.9 if b.in_map else 0.7))
    for c in scene.cylinders:
        ax.add_patch(Circle(c.center, c.radius, color="0.45" if c.in_map else "tab:red", alpha=0.8))
    for p in scene.people:
        path_xy = np.asarray(p.path)
        ax.plot(path_xy[:, 0], path_xy[:, 1], ":", color="tab:purple", lw=1)
    ax.plot(route[:, 0], route[:, 1], "--", color="tab:green", lw=1, label="mapped route")
    nodes = np.array([f.pose[:2] for f in topomap])
    ax.plot(nodes[:, 0], nodes[:, 1], "o", color="tab:green", ms=3, label="map nodes")
    ax.plot(trial.trajectory[:, 0], trial.trajectory[:, 1], "-", color="tab:blue", lw=1.5, label="robot")
    if trial.intervention_points:
        pts = np.array(trial.intervention_points)
        ax.plot(pts[:, 0], pts[:, 1], "x", color="tab:orange", ms=7, label="interventions")
    if trial.collision_points:
        pts = np.array(trial.collision_points)
        ax.plot(pts[:, 0], pts[:, 1], "*", color="k", ms=8, label="collisions")
    ax.plot(*scene.goal, "*", color="gold", ms=12, mec="k", label="goal")
    ax.set_xlim(xmin - 0.5, xmax + 0.5)
    ax.set_ylim(ymin - 0.5, ymax + 0.5)
    ax.set_aspect("equal")
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=6, loc="upper right")
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)


def evaluate_scenario(
    scenario_name: str,
    controller,
    trials: int,
    seed: int,
    out_dir,
    image_size=(160, 120),
    max_steps: int | None = None,
    progress: bool = True,
) -> dict:
    """Run `trials` episodes of a scenario (trial k uses scene seed seed + k); write a top-view PNG per trial and
    summary.json into out_dir; return the summary (success rate, interventions per trial with 95% CI,
    collisions, path length, time)."""
    if scenario_name not in SCENARIOS:
        raise ValueError(f"unknown scenario {scenario_name!r}; choose one of {', '.join(SCENARIOS)}")
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    results = []
    for k in tqdm(range(trials), desc=scenario_name, unit="trial", disable=not progress):
        scene = make_scenario_scene(scenario_name, seed + k).with_image_size(tuple(image_size))
        topomap, route, expert_time = build_topomap(scene)
        trial = run_episode(scene, controller, topomap, route, time_limit_s=3.0 * expert_time + 30.0, max_steps=max_steps)
        status = "success" if trial.success else ("reached, unsafe" if trial.reached_goal else "failed")
        plot_trial(
            out_dir / f"{scenario_name}_trial{k:02d}.png", scene, route, topomap, trial,
            f"{scenario_name} trial {k}: {status}, {trial.interventions} interventions, {trial.collisions} collisions",
        )
        results.append(trial)
    interventions = mean_ci95([r.interventions for r in results])
    successes = sum(r.success for r in results)
    summary = {
        "scenario": scenario_name,
        "trials": trials,
        "seed": seed,
        "image_size": list(image_size),
        "success_rate": successes / trials,
        "success_ci95": list(wilson_ci95(successes, trials)),
        "reached_goal_rate": float(np.mean([r.reached_goal for r in results])),
        "interventions_per_trial": {"mean": interventions[0], "ci95": [interventions[1], interventions[2]]},
        "collisions_per_trial": float(np.mean([r.collisions for r in results])),
        "path_length_m": float(np.mean([r.path_length_m for r in results])),
        "time_s": float(np.mean([r.time_s for r in results])),
        "per_trial": [
            {
                "success": r.success, "reached_goal": r.reached_goal, "interventions": r.interventions,
                "collisions": r.collisions, "path_length_m": r.path_length_m, "time_s": r.time_s, "steps": r.steps,
            }
            for r in results
        ],
    }
    (out_dir / f"{scenario_name}_summary.json").write_text(json.dumps(summary, indent=2))
    return summary

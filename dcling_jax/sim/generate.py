"""Demonstration datasets from the simulator, in the project's dataset format with metric depth.

Recording: one frame every 1 / RATE_HZ seconds while the expert drives at up to EXPERT_SPEED_M_S, so the
metric waypoint spacing (metres per frame, NoMaD's `metric_waypoint_spacing`) is
METRIC_WAYPOINT_SPACING_M = EXPERT_SPEED_M_S / RATE_HZ = 0.45 / 3 = 0.15 m. Positions (N, 2) are world metres,
yaw (N,) radians, frames uint8 (N, H, W, 3) at `image_size` (W, H), depth float32 metres, planar.

A demonstration teaches avoidance (`record_trajectory`): the domain's scene is the mapped layout; a route is
sampled on it (one leg, or with EXPLORATION_SHARE of the trajectories an undirected exploration through
EXPLORATION_LEGS random intermediate points), and objects the map does not show are put on the route
(`add_route_obstacles`: boxes, chairs, tables and the like every ROUTE_OBSTACLE_GAP_M metres, some of them people
who step into the route shortly before the robot gets there). The expert plans on the map alone, replans when an
unmapped object comes within 2.5 m and swerves late, as a teleoperator would (`expert.Expert`); so the frames show
obstacles close ahead and the labels show the swerves, which `demonstration_statistics` measures. A drive that
fails (goal not reached, closer than MIN_CLEARANCE_M to anything) is dropped before it is rendered, and the next
scene is tried.

Output of `generate_dataset(domain, n, seed, out)`:
```
out/<dataset>/<traj>/...          the trajectories (`dcling_jax.data.format`); <dataset> = sim_<domain>
out/<dataset>/frame_annotations.json   {"obstacle_ahead": {<traj>: per frame 0/1}} (`obstacle_ahead`)
out/splits/{train,test}/traj_names.txt   seeded split (a single trajectory goes to train)
out/data_config.yaml              {<dataset>: {metric_waypoint_spacing: 0.15, ..., statistics: {...}},
                                   action_stats: {min, max}}
```
Trajectory i uses the scene seeded by (seed, i, domain); the same seed gives the same dataset.
"""

from __future__ import annotations

import dataclasses
import itertools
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
from dcling_jax.sim.expert import SAFETY_MARGIN_M, Expert, NoRouteError, Planner
from dcling_jax.sim.robot import MAX_V, World, integrate
from dcling_jax.sim.domains import DOMAINS, make_domain_scene, unmapped_obstacle
from dcling_jax.sim.geometry import object_distance, rasterize
from dcling_jax.sim.scenes import ROBOT_RADIUS_M, Person, Scene

RATE_HZ = 3.0
EXPERT_SPEED_M_S = MAX_V
METRIC_WAYPOINT_SPACING_M = EXPERT_SPEED_M_S / RATE_HZ
SUBSTEPS = 4  # collision checks per control period
MAX_ROUTE_TRIES = 20
MIN_CLEARANCE_M = 0.08  # a demonstration never comes closer (the closed-loop episodes intervene below 0.08 m)
ROUTE_COST = (8.0, 24.0)  # a route's cost-to-go (weighted metres, `Planner`): about 5-12 m of driving
EXPLORATION_SHARE = 0.25  # of the trajectories, undirected exploration instead of one route
EXPLORATION_LEGS = 3
EXPLORATION_LEG_COST = (3.0, 7.0)  # each leg's cost-to-go: about 2-5 m
FIRST_OBSTACLE_M = (2.0, 3.0)  # route length before the first unmapped obstacle
ROUTE_OBSTACLE_GAP_M = (1.5, 2.0)  # route length between unmapped obstacles
ROUTE_OBSTACLE_OFFSET_M = 0.3  # at most this far to either side of the planned route
OBSTACLE_CLEAR_OF_GOALS_M = 1.0  # no unmapped obstacle this close to the start or to a goal
OBSTACLE_CLEAR_OF_VIA_M = 0.6  # nor this close to an exploration's intermediate point (the robot still fits there)
PASSAGE_SPARE_M = 0.02  # a passage left beside an unmapped obstacle has this much more than the expert's clearance
PLACEMENT_TRIES = 8  # objects tried per place on the route (overlapping or blocking ones are dropped)
PLACEMENT_SHIFT_M = 0.6  # how far along the route a later try may move from the place
PERSON_SHARE = {"pretrain-crowd": 0.4, "office": 0.1}  # of the route's unmapped obstacles, people stepping in (else 0.15)
AHEAD_RANGE_M = 1.5
AHEAD_MARGIN_M = 0.1
LABEL_WAYPOINTS = 8


@dataclass
class Drive:
    """A recorded drive: poses (N, 3) at the frame times (frame k at k / RATE_HZ seconds), frames (N, H, W, 3)
    uint8, depth (N, H, W) float32, the scene it was driven in (None for a drive made elsewhere: the statistics
    then see no obstacles), the expert's swerves, and for a `record_trajectory` result the reasons of the attempts
    that failed before it (`failures`)."""

    poses: np.ndarray
    rgb: np.ndarray
    depth_m: np.ndarray
    reached: bool
    min_clearance_m: float
    scene: Scene | None = None
    swerves: int = 0
    failures: tuple[str, ...] = ()


def dataset_name(domain: str) -> str:
    return "sim_" + domain.replace("-", "_")


def sample_route(scene: Scene, rng: np.random.Generator, legs: int = 1, cost: tuple[float, float] = ROUTE_COST):
    """(start pose (3,), planners) for a random route of `legs` legs, each with a cost-to-go in the range `cost`
    on its planner's field (metres weighted by the planner's preferences), planned on `scene` as given; the start is
    clear of the scene's people at time 0 and heads down the field, give or take 0.6 rad. A later leg starts at the
    previous goal and ends at least cost[0] metres (straight) from the previous leg's start, so that an
    exploration does not turn straight back."""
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
        to_goal = planner.cost_at(open_cells)
        ok = (to_goal > cost[0]) & (to_goal < cost[1])
        if len(people):
            ok &= np.min(np.linalg.norm(open_cells[:, None] - people[None], axis=-1), axis=1) > 1.5
        if not ok.any():
            continue
        start = open_cells[rng.choice(np.flatnonzero(ok))]
        planners = [planner]
        while len(planners) < legs:
            previous_start = start if len(planners) == 1 else planners[-2].goal
            to_goal = planners[-1].cost_at(open_cells)
            ok = (to_goal > cost[0]) & (to_goal < cost[1]) & (np.linalg.norm(open_cells - previous_start, axis=1) > cost[0])
            if not ok.any():
                break
            planners.append(Planner(scene, open_cells[rng.choice(np.flatnonzero(ok))], rng, diversity=1.5))
        if len(planners) < legs:
            continue
        angles = np.linspace(-np.pi, np.pi, 16, endpoint=False)
        probe = start + 0.6 * np.stack([np.cos(angles), np.sin(angles)], axis=-1)
        heading = angles[int(np.argmin(planner.cost_at(probe)))] + rng.uniform(-0.6, 0.6)
        return np.array([start[0], start[1], heading]), planners
    raise NoRouteError(f"no route of {legs} legs of cost {cost[0]}-{cost[1]} found in scene {scene.name!r} after {MAX_ROUTE_TRIES} tries")


def add_route_obstacles(scene: Scene, start, planners: list[Planner], rng: np.random.Generator) -> Scene:
    """`scene` with objects the map does not show on the planned route from `start` through the planners' goals.

    Along the route, the first obstacle stands FIRST_OBSTACLE_M in (half way on a short route, but at least
    FIRST_OBSTACLE_M[0], so that the robot faces it), then one every ROUTE_OBSTACLE_GAP_M, each up to
    ROUTE_OBSTACLE_OFFSET_M to either side of the route and turned at random, none within OBSTACLE_CLEAR_OF_GOALS_M
    of the start or the goal, OBSTACLE_CLEAR_OF_VIA_M of an intermediate goal, nor on another object
    (PLACEMENT_TRIES objects are tried per place, up to PLACEMENT_SHIFT_M along the route from it). The route is
    the planners' path (smoothed as driven) replanned with the obstacles placed so far, so that each lies on the
    way the robot takes once it has passed the earlier ones. A share of the places (PERSON_SHARE) get a person
    who steps across the route when the robot is 1.0-2.5 m away (`_stepping_person`) instead. An object is kept
    only if the start still reaches every goal with the expert's clearance, and without a long way round
    (`_passable`)."""
    origins = [np.asarray(start[:2], dtype=np.float64)] + [p.goal for p in planners[:-1]]
    goals = origins[:1] + [p.goal for p in planners]
    clear_of = [OBSTACLE_CLEAR_OF_GOALS_M] + [OBSTACLE_CLEAR_OF_VIA_M] * (len(planners) - 1) + [OBSTACLE_CLEAR_OF_GOALS_M]
    grid = rasterize(scene, 0.1)
    off_floor = rasterize(dataclasses.replace(scene, boxes=(), cylinders=()), 0.1).occupied
    person_share = PERSON_SHARE.get(scene.name, 0.15)
    people, placed = list(scene.people), []
    at, travelled = float(rng.uniform(*FIRST_OBSTACLE_M)), 0.0  # metres into the current leg, the legs before
    for leg, (planner, origin) in enumerate(zip(planners, origins)):
        route, s = _driven(planner.path(origin))
        if leg == 0:
            at = max(min(at, s[-1] / 2), FIRST_OBSTACLE_M[0])
        while at < s[-1] - clear_of[leg + 1]:
            if rng.random() < person_share:
                xy, heading, normal = _along(route, s, at)
                person = _stepping_person(scene, grid, xy, normal, travelled + at, rng)
                if person is not None and min(np.linalg.norm(np.asarray(person.path) - goals[0], axis=1)) > OBSTACLE_CLEAR_OF_GOALS_M:
                    people.append(person)
            else:
                for k in range(PLACEMENT_TRIES):
                    shift = float(rng.uniform(-PLACEMENT_SHIFT_M, PLACEMENT_SHIFT_M)) if k else 0.0
                    place = min(at + shift, s[-1] - clear_of[leg + 1])
                    xy, heading, normal = _along(route, s, place)
                    xy = xy + normal * rng.uniform(-ROUTE_OBSTACLE_OFFSET_M, ROUTE_OBSTACLE_OFFSET_M)
                    boxes, cylinders = unmapped_obstacle(scene, rng, xy, heading + float(rng.uniform(-math.pi, math.pi)))
                    parts = boxes + cylinders
                    if not all(object_distance(o, g) > room for o in parts for g, room in zip(goals, clear_of)):
                        continue
                    alone = rasterize(dataclasses.replace(scene, boxes=tuple(boxes), cylinders=tuple(cylinders)), 0.1).occupied & ~off_floor
                    if (alone & grid.occupied).any():
                        continue
                    candidate = dataclasses.replace(scene, boxes=scene.boxes + tuple(boxes), cylinders=scene.cylinders + tuple(cylinders))
                    before = route[(s > place - 3.0) & (s < place - 1.0)]  # farthest first
                    after = route[(s > place + 1.0) & (s < place + 3.0)][::-1]
                    if _passable(candidate, goals, before if len(before) else route[:1], after if len(after) else route[-1:]):
                        scene, grid = candidate, rasterize(candidate, 0.1)
                        placed += parts
                        route, s = _driven(planner.replanned(placed).path(origin))
                        break
            at += float(rng.uniform(*ROUTE_OBSTACLE_GAP_M))
        at, travelled = max(at - s[-1], clear_of[leg + 1] + 0.5), travelled + s[-1]
    return dataclasses.replace(scene, people=tuple(people))


def _driven(path: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A planner's cell path (M, 2) smoothed as the robot drives it (a running mean over 0.7 m of cells, the ends
    kept), and its arc lengths (M,)."""
    if len(path) > 7:
        padded = np.concatenate([np.repeat(path[:1], 3, axis=0), path, np.repeat(path[-1:], 3, axis=0)])
        path = np.stack([np.convolve(padded[:, k], np.ones(7) / 7, mode="valid") for k in range(2)], axis=-1)
    return path, np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(path, axis=0), axis=1))])


def _along(route: np.ndarray, s: np.ndarray, at: float) -> tuple[np.ndarray, float, np.ndarray]:
    """The route point `at` metres along `route` (M, 2) with arc lengths `s` (M,) (clamped to its ends), the
    route's heading there (radians, over +-0.3 m) and its left normal."""
    i = int(np.clip(np.searchsorted(s, at), 0, len(route) - 1))
    a, b = route[max(i - 3, 0)], route[min(i + 3, len(route) - 1)]
    heading = math.atan2(b[1] - a[1], b[0] - a[0])
    return route[i].copy(), heading, np.array([-math.sin(heading), math.cos(heading)])


def _passable(scene: Scene, points, before: np.ndarray, after: np.ndarray) -> bool:
    """Whether the robot, with a little more than the expert's clearance (PASSAGE_SPARE_M), still gets from the
    first of `points` to all the others, and around a new obstacle locally: from a free one of the route points
    `before` it (K, 2) to a free one of those `after` it, within 1.5 m of the box around them (so not by a long
    way round)."""
    from scipy import ndimage

    grid = rasterize(scene, 0.1)
    clear = cv2.distanceTransform((~grid.occupied).astype(np.uint8), cv2.DIST_L2, 5) * grid.resolution - grid.resolution / 2
    free = clear > ROBOT_RADIUS_M + SAFETY_MARGIN_M + PASSAGE_SPARE_M
    labels, _ = ndimage.label(free, structure=np.ones((3, 3)))
    cells = grid.to_cell(np.asarray(points))
    found = labels[cells[:, 0], cells[:, 1]]
    if not (found[0] > 0 and np.all(found == found[0])):
        return False
    ends = []
    for candidates in (before, after):
        cells = grid.to_cell(candidates)
        ok = free[cells[:, 0], cells[:, 1]]
        if not ok.any():
            return False
        ends.append(candidates[int(np.argmax(ok))])
    corners = np.stack(ends)
    (r0, c0), (r1, c1) = grid.to_cell(corners.min(axis=0) - 1.5), grid.to_cell(corners.max(axis=0) + 1.5)
    window, _ = ndimage.label(free[r0 : r1 + 1, c0 : c1 + 1], structure=np.ones((3, 3)))
    (ra, ca), (rb, cb) = grid.to_cell(corners) - np.array([r0, c0])
    return bool(window[ra, ca] > 0 and window[ra, ca] == window[rb, cb])


def _stepping_person(scene: Scene, grid, xy, normal, at_m: float, rng: np.random.Generator) -> Person | None:
    """A person who steps across the route at xy (along `normal`, up to 1.5 m to each side) and then walks along
    it, on ahead of the robot or back past it, up to 6 m (and back again: people walk ping-pong paths), through the
    free space; at the route's centre when the robot (at 0.4 m/s, `at_m` metres along the route) is 1.0-2.5 m
    before it. None where there is no room to walk at least 0.6 m to each side of the route."""
    clear = cv2.distanceTransform((~grid.occupied).astype(np.uint8), cv2.DIST_L2, 5) * grid.resolution - grid.resolution / 2
    radius = 0.25

    def reach(origin, direction, limit):  # how far a person can walk from origin along direction
        steps = np.arange(0.0, limit + 1e-9, 0.1)
        cells = grid.to_cell(origin[None] + steps[:, None] * direction[None])
        free = clear[cells[:, 0], cells[:, 1]] > radius + 0.05
        return float(steps[-1]) if free.all() else float(steps[np.argmin(free)] - 0.1)

    side = 1.0 if rng.random() < 0.5 else -1.0
    back, across = reach(xy, -side * normal, 1.5), reach(xy, side * normal, 1.5)
    if min(back, across) < 0.6:
        return None
    a, b = xy - side * back * normal, xy + side * across * normal
    along = np.array([normal[1], -normal[0]]) * (1.0 if rng.random() < 0.5 else -1.0)
    away = reach(b, along, 6.0)
    path = (a, b) if away < 0.5 else (a, b, b + away * along)
    speed = float(rng.uniform(0.4, 0.8))
    crossing_s = max(0.0, (at_m - float(rng.uniform(1.0, 2.5))) / 0.4)
    total = float(sum(np.linalg.norm(q1 - q0) for q0, q1 in zip(path[:-1], path[1:])))
    phase = (back - speed * crossing_s) % (2.0 * total)  # `back` metres along its path at crossing_s seconds
    material = "clothes" if scene.name == "office" else scene.materials[int(rng.integers(2, len(scene.materials)))].name
    return Person(tuple(tuple(map(float, q)) for q in path), speed, material, phase, radius)


def drive_expert(world: World, expert: Expert, start, max_time_s: float, render: bool = True) -> Drive:
    """Drive the expert from `start` (time 0) until it reaches the goal or max_time_s, one frame per 1 / RATE_HZ
    (frame k at k / RATE_HZ seconds, as `render_frames` renders them again)."""
    dt = 1.0 / RATE_HZ
    pose = np.asarray(start, dtype=np.float64)
    poses, rgbs, depths = [], [], []
    min_clear = math.inf
    world.set_state(pose, 0.0)
    for k in itertools.count():
        t = k * dt
        poses.append(pose.copy())
        if render:
            rgb, depth = world.render()
            rgbs.append(rgb)
            depths.append(depth)
        if expert.at_goal(pose) or t >= max_time_s:
            break
        v, w = expert.command(pose, t, dt)
        for j in range(1, SUBSTEPS + 1):
            pose = integrate(pose, v, w, dt / SUBSTEPS)
            world.set_state(pose, t + j * dt / SUBSTEPS)
            min_clear = min(min_clear, world.clearance())
    h, w_ = world.scene.camera.image_size[1], world.scene.camera.image_size[0]
    return Drive(
        poses=np.array(poses),
        rgb=np.array(rgbs, dtype=np.uint8).reshape(-1, h, w_, 3) if render else np.zeros((0, h, w_, 3), np.uint8),
        depth_m=np.array(depths, dtype=np.float32).reshape(-1, h, w_) if render else np.zeros((0, h, w_), np.float32),
        reached=expert.at_goal(pose),
        min_clearance_m=float(min_clear),
        scene=world.scene,
        swerves=expert.swerves,
    )


def render_frames(world: World, poses: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(rgb (N, H, W, 3) uint8, depth (N, H, W) float32) of a drive's poses (N, 3), frame k at k / RATE_HZ."""
    rgbs, depths = [], []
    for k, pose in enumerate(poses):
        world.set_state(pose, k / RATE_HZ)
        rgb, depth = world.render()
        rgbs.append(rgb)
        depths.append(depth)
    return np.array(rgbs, dtype=np.uint8), np.array(depths, dtype=np.float32)


def record_trajectory(domain: str, seed: int, index: int, image_size=(160, 120), max_time_s: float = 90.0) -> Drive:
    """One successful, collision-free demonstration in the scene seeded by (seed, index): a route (or an
    exploration) on the mapped layout with unmapped obstacles on it, driven by the late-discovering expert. A failed
    attempt (no route, no room for any obstacle on it, goal not reached in max_time_s, a collision, closer than
    MIN_CLEARANCE_M to anything, fewer than 12 frames) is retried with the next scene; the reasons are in the
    result's `failures`."""
    failures = []
    for attempt in range(MAX_ROUTE_TRIES):
        scene_seed = int(np.random.SeedSequence([seed, index, attempt, DOMAINS.index(domain)]).generate_state(1)[0])
        rng = np.random.default_rng(scene_seed)
        scene = make_domain_scene(domain, scene_seed).with_image_size(tuple(image_size))
        legs = EXPLORATION_LEGS if rng.random() < EXPLORATION_SHARE else 1
        n_people = len(scene.people)
        try:
            start, planners = sample_route(scene, rng, legs, ROUTE_COST if legs == 1 else EXPLORATION_LEG_COST)
            scene = add_route_obstacles(scene, start, planners, rng)
        except NoRouteError:
            failures.append("no route")
            continue
        unmapped = [o for o in scene.boxes + scene.cylinders if not o.in_map]
        if not unmapped and len(scene.people) == n_people:  # a demonstration is there to show avoidance
            failures.append("no room for an obstacle")
            continue
        world = World(scene)
        try:  # drive first, render only a demonstration that is kept
            drive = drive_expert(world, Expert(planners, scene.people, unmapped), start, max_time_s, render=False)
            if not drive.reached:
                failures.append("goal not reached")
            elif drive.min_clearance_m <= 0.0:
                failures.append("collision")
            elif drive.min_clearance_m < MIN_CLEARANCE_M:
                failures.append("too close")
            elif len(drive.poses) < 12:
                failures.append("too short")
            else:
                rgb, depth = render_frames(world, drive.poses)
                return dataclasses.replace(drive, rgb=rgb, depth_m=depth, failures=tuple(failures))
        finally:
            world.close()
    raise RuntimeError(f"domain {domain}: no successful demonstration for seed {seed}, trajectory {index} ({', '.join(failures)})")


def obstacle_ahead(scene: Scene | None, poses, times=None) -> np.ndarray:
    """(N,) bool: whether an obstacle is within AHEAD_RANGE_M (1.5 m) ahead of the robot at each pose (N, 3).

    "Ahead" is the rectangle in the robot frame (x forward, y left, from the robot's centre)
    0 <= x <= ROBOT_RADIUS_M + AHEAD_RANGE_M, |y| <= ROBOT_RADIUS_M + AHEAD_MARGIN_M: the corridor the robot's
    body sweeps driving straight on, widened by 0.1 m to each side, up to 1.5 m beyond its front. An obstacle is
    there when its footprint meets the rectangle (exactly: separating axes for boxes, disc against rectangle for
    cylinders and people); obstacles are every static box and cylinder of a kind other than "wall", mapped or not,
    and the people at the frame times (`times`, seconds; default frame k at k / RATE_HZ). Walls are left out
    because they are in front of the robot at every corner and say nothing about avoidance."""
    poses = np.asarray(poses, dtype=np.float64).reshape(-1, 3)
    n = len(poses)
    found = np.zeros(n, bool)
    if scene is None or n == 0:
        return found
    times = np.arange(n) / RATE_HZ if times is None else np.asarray(times, dtype=np.float64)
    x_max, half_width = ROBOT_RADIUS_M + AHEAD_RANGE_M, ROBOT_RADIUS_M + AHEAD_MARGIN_M
    cos, sin = np.cos(poses[:, 2])[:, None], np.sin(poses[:, 2])[:, None]

    def local(xy):  # world points (N, M, 2) -> the robot frame of each pose
        d = xy - poses[:, None, :2]
        return np.stack([d[..., 0] * cos + d[..., 1] * sin, -d[..., 0] * sin + d[..., 1] * cos], axis=-1)

    def disc_inside(centres, radii):  # discs (N, M) against the rectangle
        dx = np.maximum(np.maximum(-centres[..., 0], centres[..., 0] - x_max), 0.0)
        dy = np.maximum(np.abs(centres[..., 1]) - half_width, 0.0)
        return (np.hypot(dx, dy) <= radii).any(axis=1)

    boxes = [b for b in scene.boxes if b.kind != "wall"]
    if boxes:
        corners = local(np.concatenate([b.corners() for b in boxes])[None]).reshape(n, len(boxes), 4, 2)
        hit = (corners[..., 0].min(-1) <= x_max) & (corners[..., 0].max(-1) >= 0.0)  # the robot's two axes
        hit &= (corners[..., 1].min(-1) <= half_width) & (corners[..., 1].max(-1) >= -half_width)
        rectangle = np.array([[0.0, -half_width], [x_max, -half_width], [x_max, half_width], [0.0, half_width]])
        yaw = np.array([b.yaw for b in boxes])[None] - poses[:, 2:3]
        for turn in (0.0, np.pi / 2):  # the box's own two axes
            axis = np.stack([np.cos(yaw + turn), np.sin(yaw + turn)], axis=-1)
            on_box, on_rect = np.einsum("nbcd,nbd->nbc", corners, axis), np.einsum("cd,nbd->nbc", rectangle, axis)
            hit &= (on_box.min(-1) <= on_rect.max(-1)) & (on_box.max(-1) >= on_rect.min(-1))
        found |= hit.any(axis=1)
    cylinders = [c for c in scene.cylinders if c.kind != "wall"]
    if cylinders:
        centres = local(np.array([c.center for c in cylinders], dtype=np.float64)[None])
        found |= disc_inside(centres, np.array([c.radius for c in cylinders])[None])
    if scene.people:
        centres = local(np.stack([p.position(times) for p in scene.people], axis=1))
        found |= disc_inside(centres, np.array([p.radius for p in scene.people])[None])
    return found


def label_lateral_offset(poses) -> np.ndarray:
    """(N - LABEL_WAYPOINTS,) metres: the lateral offset of NoMaD's label at every frame that has one.

    The label of frame t is its LABEL_WAYPOINTS (8) next positions t+1..t+8 in the robot frame at t (the dataset's
    spacing, one frame per waypoint, as `data.sampling.compute_actions` with waypoint_spacing 1), and its lateral
    offset is max |y| over those 8 waypoints: how far the next 1.2 m (at full speed) bend away from straight on.
    The last 8 frames of a trajectory have no label."""
    poses = np.asarray(poses, dtype=np.float64)
    n = len(poses) - LABEL_WAYPOINTS
    if n <= 0:
        return np.zeros(0)
    ahead = np.arange(n)[:, None] + np.arange(1, LABEL_WAYPOINTS + 1)[None]
    d = poses[ahead, :2] - poses[:n, None, :2]
    y = -d[..., 0] * np.sin(poses[:n, 2:3]) + d[..., 1] * np.cos(poses[:n, 2:3])
    return np.abs(y).max(axis=1)


def demonstration_statistics(drives, ahead: list[np.ndarray]) -> dict:
    """Statistics of recorded drives, over the frames that have a NoMaD label (all but the last LABEL_WAYPOINTS
    of each drive): `labelled_frames`; `obstacle_ahead_fraction` (`ahead`: each drive's `obstacle_ahead` flags,
    one per frame); the label's lateral offset in metres (`label_lateral_offset`) as its median over all those
    frames and over those with an obstacle ahead (None if there are none); and the recording's success:
    `trajectories`, `attempts`, `failed_attempts` by reason."""
    labelled, offset, failures = [], [], []
    for drive, flags in zip(drives, ahead, strict=True):
        off = label_lateral_offset(drive.poses)
        offset.append(off)
        labelled.append(flags[: len(off)])
        failures += drive.failures
    ahead, offset = np.concatenate(labelled or [np.zeros(0, bool)]), np.concatenate(offset or [np.zeros(0)])
    reasons = sorted(set(failures))
    return {
        "labelled_frames": int(len(offset)),
        "obstacle_ahead_fraction": float(ahead.mean()) if len(ahead) else 0.0,
        "label_lateral_offset_median_m": float(np.median(offset)) if len(offset) else None,
        "label_lateral_offset_median_obstacle_ahead_m": float(np.median(offset[ahead])) if ahead.any() else None,
        "trajectories": len(drives),
        "attempts": len(drives) + len(failures),
        "failed_attempts": {r: failures.count(r) for r in reasons},
    }


def format_statistics(name: str, stats: dict) -> str:
    """One line for the terminal."""
    def metres(v):
        return "n/a" if v is None else f"{v:.3f} m"

    failed = ", ".join(f"{n} {r}" for r, n in stats["failed_attempts"].items()) or "none failed"
    return (
        f"{name}: {stats['labelled_frames']} labelled frames, obstacle within {AHEAD_RANGE_M} m ahead in "
        f"{100 * stats['obstacle_ahead_fraction']:.1f} %; label lateral offset median "
        f"{metres(stats['label_lateral_offset_median_m'])}, with an obstacle ahead "
        f"{metres(stats['label_lateral_offset_median_obstacle_ahead_m'])}; {stats['trajectories']} trajectories "
        f"from {stats['attempts']} attempts ({failed})"
    )


def generate_dataset(
    domain: str, n_trajectories: int, seed: int, out_dir, image_size=(160, 120), train_fraction: float = 0.8, progress: bool = True
) -> Path:
    """Write `n_trajectories` demonstrations of `domain` with depth, the splits and data_config.yaml. Returns the
    dataset folder (out_dir/sim_<domain>).

    The dataset's `demonstration_statistics` (obstacle ahead, the labels' lateral offset, recording attempts) go
    into its data_config.yaml block as `statistics:`, and with `progress` they are printed as one line
    (`format_statistics`).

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
    from dcling_jax.data.format import make_split, write_frame_annotations, write_trajectory

    name = dataset_name(domain)
    data_folder = out_dir / name
    deltas, recorded, ahead = [], [], {}
    for i in tqdm(range(n_trajectories), desc=f"generating {name}", unit="traj", disable=not progress):
        drive = record_trajectory(domain, seed, i, image_size)
        traj_name = f"{name}_{i:05d}"
        write_trajectory(
            data_folder, traj_name, drive.rgb, drive.poses[:, :2], drive.poses[:, 2], drive.depth_m, depth_source="simulator"
        )
        ahead[traj_name] = obstacle_ahead(drive.scene, drive.poses)
        deltas.append(_local_deltas(drive.poses) / METRIC_WAYPOINT_SPACING_M)
        recorded.append(dataclasses.replace(drive, rgb=drive.rgb[:0], depth_m=drive.depth_m[:0]))  # poses and scene only
    write_frame_annotations(data_folder, {"obstacle_ahead": ahead})
    make_split(data_folder, out_dir / "splits", train_fraction=train_fraction if n_trajectories > 1 else 1.0, seed=seed)
    d = np.concatenate(deltas)
    statistics = demonstration_statistics(recorded, list(ahead.values()))
    if progress:
        print(format_statistics(name, statistics), flush=True)
    config = {
        name: {
            "metric_waypoint_spacing": float(METRIC_WAYPOINT_SPACING_M),
            "rate_hz": RATE_HZ,
            "camera": _camera_block(domain, image_size),
            "observed_delta_min": [float(v) for v in d.min(axis=0)],
            "observed_delta_max": [float(v) for v in d.max(axis=0)],
            "statistics": statistics,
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

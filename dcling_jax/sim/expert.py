"""The expert: a grid planner (cost-to-go by Dijkstra) and a sampling local planner that avoids moving people.

The static world the planner knows is rasterised at `PLAN_RESOLUTION_M`; a cell is free when its clearance
(distance transform, metres) exceeds the robot radius plus `SAFETY_MARGIN_M`. The cost-to-go field (metres, from
every free cell to the goal) weights each step by a proximity penalty, so that routes keep away from walls, and by a
smooth random field from the seed, so that routes vary between demonstrations. Cells where the robot fits only
without the margin weigh MARGINAL_WEIGHT times more: routes avoid them, and a robot that ends up there still finds
its way out down the field. Each control tick the expert rolls out a fan of constant (v, w) commands within the
robot's limits, rejects rollouts that come too close to known static obstacles (within HORIZON_S / 2; when the
robot is already that close, those that move away are allowed) or to people (whose future positions it knows,
within HORIZON_S), and takes the one whose point at HORIZON_S / 2 lies lowest on the field; if people leave no safe
rollout it backs out of their way, and where no way on descends the field it turns on the spot to where the
planned route goes.

Late discovery (the demonstrations): the expert may start with a planner of the map only (`Scene.mapped()`) and a
list of `unmapped` static objects that it does not know. As a teleoperator would, it notices an unmapped object
when the object's footprint comes within DISCOVERY_RANGE_M (2.5 m) of the robot's centre and replans at once (the
same goal and route preferences, the object added), but keeps its course until that course would bring it within
its safety margin of the object in the next HOLD_COURSE_M (about 1 m from the object), slowing to
APPROACH_SPEED_M_S once the object is within APPROACH_RANGE_M ahead; then it swerves. An expert may also drive
through intermediate goals (`legs`, one planner per leg: undirected exploration), passing each within
VIA_TOLERANCE_M without stopping.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from dcling_jax.sim.robot import MAX_V, MAX_W, wrap_angle
from dcling_jax.sim.geometry import Grid, object_distance, rasterize
from dcling_jax.sim.scenes import ROBOT_RADIUS_M, Box, Cylinder, Scene

PLAN_RESOLUTION_M = 0.1
SAFETY_MARGIN_M = 0.1
PERSON_MARGIN_M = 0.35
HORIZON_S = 3.0
GOAL_TOLERANCE_M = 0.3
VIA_TOLERANCE_M = 0.7
DISCOVERY_RANGE_M = 2.5
HOLD_COURSE_M = 0.9
APPROACH_RANGE_M = 1.5
APPROACH_SPEED_M_S = 0.3
MARGINAL_WEIGHT = 50.0
PROXIMITY_DECAY_M = 0.3
_V_SAMPLES = np.array([0.0, 0.15, 0.3, MAX_V])
_W_SAMPLES = np.linspace(-MAX_W, MAX_W, 11)


class NoRouteError(RuntimeError):
    pass


class Planner:
    """Cost-to-go (metres) to `goal` over the static footprints of `scene` (people are not part of it).

    `diversity` > 0 adds a smooth random field from `rng` to the step weights (routes vary with the seed);
    `replanned` keeps that field, so a replan changes the route only where the world changed."""

    def __init__(self, scene: Scene, goal, rng: np.random.Generator | None = None, diversity: float = 0.0, _coarse=None):
        import cv2

        self.scene = scene
        self.goal = np.asarray(goal, dtype=np.float64)
        grid: Grid = rasterize(scene, PLAN_RESOLUTION_M)
        self.grid = grid
        rows, cols = grid.occupied.shape
        if _coarse is None and diversity > 0.0 and rng is not None:
            _coarse = rng.uniform(0.0, diversity, size=(max(2, rows // 15), max(2, cols // 15))).astype(np.float32)
        self._coarse = _coarse
        free_u8 = (~grid.occupied).astype(np.uint8)
        self.clearance = cv2.distanceTransform(free_u8, cv2.DIST_L2, 5).astype(np.float64) * grid.resolution
        self.clearance -= grid.resolution / 2  # from cell centre to the obstacle's edge, not its cell centre
        weight = 1.0 + 2.0 * np.exp(-(self.clearance - ROBOT_RADIUS_M) / PROXIMITY_DECAY_M)
        if _coarse is not None:
            weight = weight + cv2.resize(_coarse, (cols, rows), interpolation=cv2.INTER_CUBIC).clip(0, None)
        self._solve(weight)

    def _solve(self, weight: np.ndarray) -> None:
        from scipy.sparse import coo_matrix
        from scipy.sparse.csgraph import dijkstra

        grid = self.grid
        feasible = self.clearance > ROBOT_RADIUS_M + SAFETY_MARGIN_M
        fits = self.clearance > ROBOT_RADIUS_M  # without the margin: costly, so that the field leads out of there
        weight = np.where(feasible, weight, MARGINAL_WEIGHT * weight)
        rows, cols = feasible.shape
        idx = np.arange(rows * cols).reshape(rows, cols)
        src, dst, w = [], [], []
        for di, dj in ((0, 1), (1, 0), (1, 1), (1, -1)):
            a = (slice(0, rows - di), slice(max(0, -dj), cols - max(0, dj)))
            b = (slice(di, rows), slice(a[1].start + dj, a[1].stop + dj))
            ok = fits[a] & fits[b]
            step = math.hypot(di, dj) * grid.resolution
            src.append(idx[a][ok])
            dst.append(idx[b][ok])
            w.append(step * 0.5 * (weight[a][ok] + weight[b][ok]))
        src, dst, w = np.concatenate(src), np.concatenate(dst), np.concatenate(w)
        graph = coo_matrix((w, (src, dst)), shape=(rows * cols, rows * cols)).tocsr()
        gr, gc = grid.to_cell(self.goal)
        if not feasible[gr, gc]:
            raise NoRouteError(f"goal {tuple(self.goal)} in scene {self.scene.name!r} is too close to an obstacle")
        self.cost = dijkstra(graph, directed=False, indices=int(idx[gr, gc])).reshape(rows, cols)
        self.feasible = feasible & np.isfinite(self.cost)
        finite = np.isfinite(self.cost)
        self._finite_max = float(np.max(self.cost[finite])) if finite.any() else 0.0

    def replanned(self, objects) -> Planner:
        """The planner of the same goal and route preferences once `objects` (Boxes and Cylinders) are known."""
        boxes = tuple(o for o in objects if isinstance(o, Box))
        cylinders = tuple(o for o in objects if isinstance(o, Cylinder))
        scene = dataclasses.replace(self.scene, boxes=self.scene.boxes + boxes, cylinders=self.scene.cylinders + cylinders)
        return Planner(scene, self.goal, _coarse=self._coarse)

    def path(self, start) -> np.ndarray:
        """The planned route from `start` to the goal: (M, 2) cell centres in metres, by steepest descent of the
        cost-to-go over the 8 neighbours (the field strictly decreases along it); raises NoRouteError if `start`
        cannot reach the goal."""
        r, c = (int(v) for v in self.grid.to_cell(np.asarray(start, dtype=np.float64)))
        if not np.isfinite(self.cost[r, c]):
            raise NoRouteError(f"{tuple(np.round(start, 2))} cannot reach the goal {tuple(self.goal)} in scene {self.scene.name!r}")
        padded = np.pad(self.cost, 1, constant_values=np.inf)
        offsets = np.array([(di, dj) for di in (-1, 0, 1) for dj in (-1, 0, 1) if di or dj])
        cells = [(r, c)]
        while self.cost[r, c] > 0.0:
            around = padded[r + 1 + offsets[:, 0], c + 1 + offsets[:, 1]]
            k = int(np.argmin(around))
            if not around[k] < self.cost[r, c]:
                break
            r, c = r + int(offsets[k, 0]), c + int(offsets[k, 1])
            cells.append((r, c))
        cells = np.array(cells)
        res = self.grid.resolution
        return np.stack([self.grid.origin[0] + (cells[:, 1] + 0.5) * res, self.grid.origin[1] + (cells[:, 0] + 0.5) * res], axis=-1)

    def cost_at(self, xy) -> np.ndarray:
        cell = self.grid.to_cell(xy)
        c = self.cost[cell[..., 0], cell[..., 1]]
        return np.where(np.isfinite(c), c, self._finite_max + 100.0)

    def clearance_at(self, xy) -> np.ndarray:
        cell = self.grid.to_cell(xy)
        return self.clearance[cell[..., 0], cell[..., 1]]

    def reachable(self, xy) -> bool:
        r, c = self.grid.to_cell(xy)
        return bool(self.feasible[r, c])


def _rollouts(pose, dt: float, steps: int, v=None, w=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Positions (n, steps, 2), yaws (n, steps) and the commands (n, 2) of constant (v, w) commands: the given
    arrays (n,), or by default the fan of every speed sample with every turn rate sample."""
    if v is None:
        v, w = (a.ravel() for a in np.meshgrid(_V_SAMPLES, _W_SAMPLES, indexing="ij"))
    t = dt * np.arange(1, steps + 1)
    yaw = pose[2] + w[:, None] * t[None]
    safe_w = np.where(np.abs(w) < 1e-9, 1.0, w)[:, None]
    arc_x = np.where(np.abs(w)[:, None] < 1e-9, v[:, None] * t * np.cos(pose[2]), v[:, None] / safe_w * (np.sin(yaw) - np.sin(pose[2])))
    arc_y = np.where(np.abs(w)[:, None] < 1e-9, v[:, None] * t * np.sin(pose[2]), -v[:, None] / safe_w * (np.cos(yaw) - np.cos(pose[2])))
    pts = np.stack([pose[0] + arc_x, pose[1] + arc_y], axis=-1)
    return pts, yaw, np.stack([v, w], axis=-1)


class Expert:
    """Drives through `legs` (a Planner, or one Planner per leg, the last one's goal being the destination) among
    known moving `people`, discovering the `unmapped` static objects (Boxes and Cylinders) within
    `discovery_range_m`. A discovery replans at once, but the expert holds its course on the old plan for as long
    as the command it gives keeps the robot's centre more than ROBOT_RADIUS_M + SAFETY_MARGIN_M from every
    discovered object over the next HOLD_COURSE_M of driving (2 s at full speed); then it swerves onto the new
    plan (`swerves` counts these). While a discovered object is within APPROACH_RANGE_M ahead, it drives at most
    APPROACH_SPEED_M_S."""

    def __init__(self, legs, people=(), unmapped=(), discovery_range_m: float = DISCOVERY_RANGE_M):
        self.legs = [legs] if isinstance(legs, Planner) else list(legs)
        if not self.legs:
            raise ValueError("an expert needs at least one planner")
        self.leg = 0
        self.people = tuple(people)
        self.undiscovered = list(unmapped)
        self.discovered: list = []
        self.pending: Planner | None = None  # the current leg replanned with discoveries not yet acted on
        self.discovery_range_m = float(discovery_range_m)
        self.swerves = 0

    @property
    def planner(self) -> Planner:
        return self.legs[self.leg]

    def at_goal(self, pose) -> bool:
        return self.leg == len(self.legs) - 1 and float(np.hypot(*(np.asarray(pose[:2]) - self.planner.goal))) < GOAL_TOLERANCE_M

    def _update(self, pose) -> None:
        """Discover unmapped objects within range (replanning the current leg) and move on past reached legs."""
        near = [o for o in self.undiscovered if object_distance(o, pose[:2]) <= self.discovery_range_m]
        if near:
            self.undiscovered = [o for o in self.undiscovered if not any(o is n for n in near)]
            self.discovered += near
            self.pending = (self.pending or self.planner).replanned(near)
        while self.leg < len(self.legs) - 1 and float(np.hypot(*(pose[:2] - self.planner.goal))) < VIA_TOLERANCE_M:
            self.leg += 1
            self.pending = None
            if self.discovered:
                self.legs[self.leg] = self.planner.replanned(self.discovered)

    def command(self, pose, t: float, dt: float) -> tuple[float, float]:
        """(v, w) for the next control period, at time t (seconds) for the people."""
        pose = np.asarray(pose, dtype=np.float64)
        self._update(pose)
        if self.at_goal(pose):
            return 0.0, 0.0
        if self.pending is not None:
            v, w = self._command(self.planner, pose, t)
            duration = HOLD_COURSE_M / max(v, _V_SAMPLES[1])  # turning in place: as long as at the slowest speed
            steps = int(math.ceil(duration / 0.1))
            path, _, _ = _rollouts(pose, duration / steps, steps, np.array([v]), np.array([w]))
            if self.pending.clearance_at(path).min() > ROBOT_RADIUS_M + SAFETY_MARGIN_M:
                return v, w
            self.legs[self.leg], self.pending = self.pending, None
            self.swerves += 1
        return self._command(self.planner, pose, t)

    def _close_ahead(self, pose: np.ndarray) -> bool:
        """Whether a discovered object is within APPROACH_RANGE_M of the robot's front, less than
        ROBOT_RADIUS_M + SAFETY_MARGIN_M to the side of its heading."""
        if not self.discovered:
            return False
        ahead = pose[:2] + np.linspace(0.0, ROBOT_RADIUS_M + APPROACH_RANGE_M, 8)[:, None] * np.array([math.cos(pose[2]), math.sin(pose[2])])
        return any(np.min(object_distance(o, ahead)) < ROBOT_RADIUS_M + SAFETY_MARGIN_M for o in self.discovered)

    def _command(self, planner: Planner, pose: np.ndarray, t: float) -> tuple[float, float]:
        """The best rollout's (v, w) on `planner`'s field."""
        steps = max(4, int(round(HORIZON_S / 0.25)))
        sub = HORIZON_S / steps
        pts, yaws, cmds = _rollouts(pose, sub, steps)
        half = steps // 2  # static obstacles and the cost over the first half, people over the whole horizon
        clear = planner.clearance_at(pts[:, :half]).min(axis=1)
        ok = clear > ROBOT_RADIUS_M + SAFETY_MARGIN_M * 0.5
        if self._close_ahead(pose):  # as a teleoperator, slower towards an obstacle
            ok &= cmds[:, 0] <= APPROACH_SPEED_M_S
        here = float(planner.clearance_at(pose[:2]))
        if here <= ROBOT_RADIUS_M + SAFETY_MARGIN_M * 0.5:  # already too near: moving away without coming nearer is fine
            ok |= (clear >= here) & (planner.clearance_at(pts[:, half - 1]) > here)
        penalty = 2.0 * np.clip(ROBOT_RADIUS_M + 0.5 - clear, 0.0, None)
        if self.people:
            times = t + sub * np.arange(1, steps + 1)
            future = np.stack([p.position(times) for p in self.people])  # (people, steps, 2)
            d = np.linalg.norm(pts[:, None] - future[None], axis=-1)  # (n, people, steps)
            radius = np.array([p.radius for p in self.people])[None, :, None]
            gap = (d - radius - ROBOT_RADIUS_M).min(axis=(1, 2))
            ok_static = ok.copy()
            ok &= gap > PERSON_MARGIN_M
            penalty = penalty + 2.0 * np.clip(PERSON_MARGIN_M + 0.6 - gap, 0.0, None)
            if not ok.any() and ok_static.any():  # someone is coming: get as far out of the way as possible
                v, w = cmds[int(np.argmax(np.where(ok_static, gap, -np.inf)))]
                return float(v), float(w)
        end = pts[:, half - 1]
        look = end + 0.5 * np.stack([np.cos(yaws[:, half - 1]), np.sin(yaws[:, half - 1])], axis=-1)
        score = planner.cost_at(end) + 0.5 * planner.cost_at(look) + penalty + 0.05 * np.abs(cmds[:, 1])
        if not ok.any():
            return 0.0, self._turn_towards_descent(planner, pose)
        score = np.where(ok, score, np.inf)
        v, w = cmds[int(np.argmin(score))]
        if v == 0.0:  # the look-ahead can be fooled (it sees through a thin board, or into a narrow gap)
            end_cost = planner.cost_at(end)
            descending = ok & (cmds[:, 0] > 0.0) & (end_cost < planner.cost_at(pose[:2]))
            if not descending.any():  # no way on within reach descends the field: turn to where it does
                return 0.0, self._turn_towards_descent(planner, pose)
            if w == 0.0:  # standing still although a way on descends: take the steepest
                v, w = cmds[int(np.argmin(np.where(descending, end_cost, np.inf)))]
        return float(v), float(w)

    @staticmethod
    def _turn_towards_descent(planner: Planner, pose) -> float:
        """Rotate in place towards where the planned route from here runs 0.4 m on."""
        try:
            route = planner.path(pose[:2])
        except NoRouteError:
            return 0.0
        far = np.linalg.norm(route - pose[:2], axis=1) >= 0.4
        if not far.any():
            return 0.0
        d = route[int(np.argmax(far))] - pose[:2]
        best = float(wrap_angle(math.atan2(d[1], d[0]) - pose[2]))
        return float(math.copysign(MAX_W, best)) if abs(best) > 0.05 else 0.0

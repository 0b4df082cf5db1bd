"""The expert: a grid planner (cost-to-go by Dijkstra) and a sampling local planner that avoids moving people.

The static world is rasterised at `PLAN_RESOLUTION_M`; a cell is free when its clearance (distance transform,
metres) exceeds the robot radius plus `SAFETY_MARGIN_M`. The cost-to-go field (metres, from every free cell to
the goal) weights each step by a proximity penalty, so that routes keep away from walls, and by a smooth random
field from the seed, so that routes vary between demonstrations. Each control tick the expert rolls out a fan
of constant (v, w) commands within the robot's limits, rejects rollouts that come too close to static obstacles
(within HORIZON_S / 2) or to people (whose future positions it knows, within HORIZON_S), and takes the one whose
point at HORIZON_S / 2 lies lowest on the field; if people leave no safe rollout it backs out of their way.
"""

from __future__ import annotations

import math

import numpy as np

from dcling_jax.sim.robot import MAX_V, MAX_W, wrap_angle
from dcling_jax.sim.scenes import ROBOT_RADIUS_M, Grid, Scene, rasterize

PLAN_RESOLUTION_M = 0.1
SAFETY_MARGIN_M = 0.1
PERSON_MARGIN_M = 0.35
HORIZON_S = 3.0
GOAL_TOLERANCE_M = 0.3
_V_SAMPLES = np.array([0.0, 0.15, 0.3, MAX_V])
_W_SAMPLES = np.linspace(-MAX_W, MAX_W, 11)


class NoRouteError(RuntimeError):
    pass


class Planner:
    """Cost-to-go (metres) to `goal` over the static footprints of `scene`."""

    def __init__(self, scene: Scene, goal, rng: np.random.Generator | None = None, diversity: float = 0.0):
        import cv2
        from scipy.sparse import coo_matrix
        from scipy.sparse.csgraph import dijkstra

        self.goal = np.asarray(goal, dtype=np.float64)
        grid: Grid = rasterize(scene, PLAN_RESOLUTION_M)
        self.grid = grid
        free_u8 = (~grid.occupied).astype(np.uint8)
        self.clearance = cv2.distanceTransform(free_u8, cv2.DIST_L2, 5).astype(np.float64) * grid.resolution
        self.clearance -= grid.resolution / 2  # from cell centre to the obstacle's edge, not its cell centre
        feasible = self.clearance > ROBOT_RADIUS_M + SAFETY_MARGIN_M
        rows, cols = feasible.shape
        weight = 1.0 + 2.0 * np.exp(-(self.clearance - ROBOT_RADIUS_M) / 0.3)
        if diversity > 0.0 and rng is not None:
            coarse = rng.uniform(0.0, diversity, size=(max(2, rows // 15), max(2, cols // 15))).astype(np.float32)
            weight = weight + cv2.resize(coarse, (cols, rows), interpolation=cv2.INTER_CUBIC).clip(0, None)
        idx = np.arange(rows * cols).reshape(rows, cols)
        src, dst, w = [], [], []
        for di, dj in ((0, 1), (1, 0), (1, 1), (1, -1)):
            a = (slice(0, rows - di), slice(max(0, -dj), cols - max(0, dj)))
            b = (slice(di, rows), slice(a[1].start + dj, a[1].stop + dj))
            ok = feasible[a] & feasible[b]
            step = math.hypot(di, dj) * grid.resolution
            src.append(idx[a][ok])
            dst.append(idx[b][ok])
            w.append(step * 0.5 * (weight[a][ok] + weight[b][ok]))
        src, dst, w = np.concatenate(src), np.concatenate(dst), np.concatenate(w)
        graph = coo_matrix((w, (src, dst)), shape=(rows * cols, rows * cols)).tocsr()
        gr, gc = grid.to_cell(self.goal)
        if not feasible[gr, gc]:
            raise NoRouteError(f"goal {tuple(self.goal)} in scene {scene.name!r} is too close to an obstacle")
        self.cost = dijkstra(graph, directed=False, indices=int(idx[gr, gc])).reshape(rows, cols)
        self.feasible = feasible & np.isfinite(self.cost)
        self._finite_max = float(np.max(self.cost[self.feasible])) if self.feasible.any() else 0.0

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


def _rollouts(pose, dt: float, steps: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Positions (n, steps, 2), yaws (n, steps) and the commands (n, 2) of a fan of constant (v, w)."""
    v, w = np.meshgrid(_V_SAMPLES, _W_SAMPLES, indexing="ij")
    v, w = v.ravel(), w.ravel()
    t = dt * np.arange(1, steps + 1)
    yaw = pose[2] + w[:, None] * t[None]
    safe_w = np.where(np.abs(w) < 1e-9, 1.0, w)[:, None]
    arc_x = np.where(np.abs(w)[:, None] < 1e-9, v[:, None] * t * np.cos(pose[2]), v[:, None] / safe_w * (np.sin(yaw) - np.sin(pose[2])))
    arc_y = np.where(np.abs(w)[:, None] < 1e-9, v[:, None] * t * np.sin(pose[2]), -v[:, None] / safe_w * (np.cos(yaw) - np.cos(pose[2])))
    pts = np.stack([pose[0] + arc_x, pose[1] + arc_y], axis=-1)
    return pts, yaw, np.stack([v, w], axis=-1)


class Expert:
    """Drives to the planner's goal through a static scene with known moving people."""

    def __init__(self, planner: Planner, people=()):
        self.planner = planner
        self.people = tuple(people)

    def at_goal(self, pose) -> bool:
        return float(np.hypot(*(np.asarray(pose[:2]) - self.planner.goal))) < GOAL_TOLERANCE_M

    def command(self, pose, t: float, dt: float) -> tuple[float, float]:
        """(v, w) for the next control period, at time t (seconds) for the people."""
        pose = np.asarray(pose, dtype=np.float64)
        if self.at_goal(pose):
            return 0.0, 0.0
        steps = max(4, int(round(HORIZON_S / 0.25)))
        sub = HORIZON_S / steps
        pts, yaws, cmds = _rollouts(pose, sub, steps)
        half = steps // 2  # static obstacles and the cost over the first half, people over the whole horizon
        clear = self.planner.clearance_at(pts[:, :half]).min(axis=1)
        ok = clear > ROBOT_RADIUS_M + SAFETY_MARGIN_M * 0.5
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
        score = self.planner.cost_at(end) + 0.5 * self.planner.cost_at(look) + penalty + 0.05 * np.abs(cmds[:, 1])
        if not ok.any():
            return 0.0, self._turn_towards_descent(pose)
        score = np.where(ok, score, np.inf)
        v, w = cmds[int(np.argmin(score))]
        return float(v), float(w)

    def _turn_towards_descent(self, pose) -> float:
        """Rotate in place towards the lowest cost one metre away."""
        angles = np.linspace(-np.pi, np.pi, 16, endpoint=False)
        probe = pose[:2] + np.stack([np.cos(pose[2] + angles), np.sin(pose[2] + angles)], axis=-1)
        best = angles[int(np.argmin(self.planner.cost_at(probe)))]
        return float(math.copysign(MAX_W, wrap_angle(best))) if abs(wrap_angle(best)) > 0.05 else 0.0

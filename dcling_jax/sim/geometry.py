"""2-D geometry of a scene's static world: the occupancy grid and exact distances to footprints."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from dcling_jax.sim.scenes import Box, Cylinder, Scene


@dataclass(frozen=True)
class Grid:
    """An occupancy raster: occupied[i, j] covers the cell whose centre is origin + ((j + 0.5) * res, (i + 0.5) * res)."""

    occupied: np.ndarray  # (rows, cols) bool
    origin: tuple[float, float]
    resolution: float

    def to_cell(self, xy: np.ndarray) -> np.ndarray:
        """(..., 2) metres -> (..., 2) integer (row, col), clipped to the grid."""
        xy = np.asarray(xy, dtype=np.float64)
        col = np.floor((xy[..., 0] - self.origin[0]) / self.resolution).astype(np.int64)
        row = np.floor((xy[..., 1] - self.origin[1]) / self.resolution).astype(np.int64)
        rows, cols = self.occupied.shape
        return np.stack([np.clip(row, 0, rows - 1), np.clip(col, 0, cols - 1)], axis=-1)

    def cell_centers(self) -> np.ndarray:
        rows, cols = self.occupied.shape
        xs = self.origin[0] + (np.arange(cols) + 0.5) * self.resolution
        ys = self.origin[1] + (np.arange(rows) + 0.5) * self.resolution
        return np.stack(np.meshgrid(xs, ys), axis=-1)


def rasterize(scene: Scene, resolution: float = 0.05) -> Grid:
    """The footprints of the scene's static objects (people excluded) on a grid covering the floor."""
    import cv2

    xmin, ymin, xmax, ymax = scene.bounds
    pad = 0.5
    origin = (xmin - pad, ymin - pad)
    cols = int(math.ceil((xmax - xmin + 2 * pad) / resolution))
    rows = int(math.ceil((ymax - ymin + 2 * pad) / resolution))
    img = np.zeros((rows, cols), np.uint8)
    scale = 1.0 / resolution

    def px(xy):
        return np.round((np.asarray(xy) - np.asarray(origin)) * scale * 16 - 8).astype(np.int32)  # 4 fractional bits

    for b in scene.boxes:
        cv2.fillPoly(img, [px(b.corners())], 1, lineType=cv2.LINE_8, shift=4)
    for c in scene.cylinders:
        centre = px(c.center)
        cv2.circle(img, (int(centre[0]), int(centre[1])), int(round(c.radius * scale * 16)), 1, -1, cv2.LINE_8, shift=4)
    # outside the floor counts as occupied
    inside = np.zeros_like(img)
    cv2.rectangle(inside, tuple(px((xmin, ymin)) // 16), tuple(px((xmax, ymax)) // 16), 1, -1)
    return Grid((img > 0) | (inside == 0), origin, resolution)


def object_distance(obj: Box | Cylinder, xy):
    """Exact distance (metres) from a point (2,) to one static object's footprint, negative inside it; or the
    distances (...) from points (..., 2)."""
    p = np.asarray(xy, dtype=np.float64) - np.asarray(obj.center)
    if isinstance(obj, Cylinder):
        d = np.linalg.norm(p, axis=-1) - obj.radius
    else:
        c, s = math.cos(obj.yaw), math.sin(obj.yaw)
        local = np.abs(np.stack([c * p[..., 0] + s * p[..., 1], -s * p[..., 0] + c * p[..., 1]], axis=-1)) - np.asarray(obj.half_size)
        outside = np.linalg.norm(np.maximum(local, 0.0), axis=-1)
        d = np.where(outside > 0, outside, np.max(local, axis=-1))
    return float(d) if np.ndim(d) == 0 else d


def footprint_distance(scene: Scene, xy) -> float:
    """Exact distance (metres) from a point to the nearest static footprint; negative inside one."""
    return min((object_distance(o, xy) for o in scene.boxes + scene.cylinders), default=math.inf)

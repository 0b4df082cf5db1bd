"""The scene data model of the simulator: plain data that `mjcf.to_mjcf` compiles to MuJoCo.

A `Scene` is a flat world (metres, x/y on the floor, z up, yaw in radians about z): static boxes and cylinders
(walls, furniture, unusual obstacles), moving people on ping-pong polyline paths, materials and lights, the
camera the robot carries, and optionally a route (start pose, goal point). Every static object says whether it is
part of the map (`in_map`): closed-loop scenarios and demonstrations add obstacles that the map does not show.

The rest of `sim/` builds and reads scenes: `domains.py` the procedural pre-training and office scenes,
`scenarios.py` the paper's closed-loop scenarios, `geometry.py` the 2-D occupancy grid and exact distances,
`mjcf.py` the MuJoCo model and its cameras.
"""

from __future__ import annotations

import bisect
import dataclasses
import functools
import math
from dataclasses import dataclass

import numpy as np

ROBOT_RADIUS_M = 0.25
ROBOT_GEOM_GROUP = 3  # hidden from the robot's own cameras
CLEARANCE_RANGE_M = 1.5  # clearance queries report distances up to this value
DEPTH_NEAR_M = 0.05
DEPTH_FAR_M = 30.0


@dataclass(frozen=True)
class CameraSpec:
    """A camera on the robot: `pinhole` (rendered directly) or `fisheye` (equidistant, remapped from a wide
    pinhole render). `hfov_deg` is the horizontal field of view of the output image; `image_size` is (W, H)."""

    kind: str
    hfov_deg: float
    height_m: float
    image_size: tuple[int, int]

    def __post_init__(self) -> None:
        if self.kind not in ("pinhole", "fisheye"):
            raise ValueError(f"camera kind must be 'pinhole' or 'fisheye', got {self.kind!r}")


@dataclass(frozen=True)
class Material:
    name: str
    builtin: str  # MuJoCo 2-D builtin texture: checker, gradient or flat
    rgb1: tuple[float, float, float]
    rgb2: tuple[float, float, float]
    mark: str = "none"  # none, edge, cross or random
    texrepeat: tuple[float, float] = (1.0, 1.0)


@dataclass(frozen=True)
class Box:
    """A static box: footprint centre (x, y), half sizes (hx, hy) in its own frame, yaw, height from the floor."""

    center: tuple[float, float]
    half_size: tuple[float, float]
    height: float
    material: str
    yaw: float = 0.0
    kind: str = "wall"
    in_map: bool = True
    z_base: float = 0.0  # for parts that do not touch the floor (a chair's back); footprint still counts

    def corners(self) -> np.ndarray:
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        hx, hy = self.half_size
        local = np.array([[hx, hy], [-hx, hy], [-hx, -hy], [hx, -hy]])
        return local @ np.array([[c, s], [-s, c]]) + np.asarray(self.center)


@dataclass(frozen=True)
class Cylinder:
    center: tuple[float, float]
    radius: float
    height: float
    material: str
    kind: str = "pillar"
    in_map: bool = True


@dataclass(frozen=True)
class Person:
    """A person walking back and forth along `path` at `speed` m/s, starting `phase_m` metres along it."""

    path: tuple[tuple[float, float], ...]
    speed: float
    material: str
    phase_m: float = 0.0
    radius: float = 0.25
    height: float = 1.7

    @functools.cached_property
    def _segments(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
        pts = np.asarray(self.path, dtype=np.float64)
        seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
        return pts, seg, np.cumsum(seg), float(seg.sum())

    def position(self, t) -> np.ndarray:
        """Position (2,) at time t seconds, or (..., 2) for an array of times."""
        pts, seg, ends, total = self._segments
        if np.ndim(t) == 0 and total > 0.0:  # the common scalar case, without array overhead
            s = (self.phase_m + self.speed * float(t)) % (2.0 * total)
            s = s if s <= total else 2.0 * total - s
            i = min(bisect.bisect_left(ends.tolist(), s), len(seg) - 1)
            a = min(max((s - (ends[i] - seg[i])) / seg[i], 0.0), 1.0) if seg[i] > 0 else 0.0
            return pts[i] + a * (pts[i + 1] - pts[i])
        t = np.asarray(t, dtype=np.float64)
        if total == 0.0:
            return np.broadcast_to(pts[0], t.shape + (2,)).copy()
        s = (self.phase_m + self.speed * t) % (2.0 * total)
        s = np.where(s <= total, s, 2.0 * total - s)
        i = np.minimum(np.searchsorted(ends, s, side="left"), len(seg) - 1)
        a = np.clip((s - (ends[i] - seg[i])) / np.where(seg[i] > 0, seg[i], 1.0), 0.0, 1.0)[..., None]
        return pts[i] + a * (pts[i + 1] - pts[i])


@dataclass(frozen=True)
class Scene:
    name: str
    bounds: tuple[float, float, float, float]  # xmin, ymin, xmax, ymax of the floor
    camera: CameraSpec
    materials: tuple[Material, ...]
    floor_material: str
    boxes: tuple[Box, ...] = ()
    cylinders: tuple[Cylinder, ...] = ()
    people: tuple[Person, ...] = ()
    light_diffuse: float = 0.6
    light_dir: tuple[float, float, float] = (0.3, 0.2, -1.0)
    ambient: float = 0.35
    start: tuple[float, float, float] | None = None  # x, y, yaw
    goal: tuple[float, float] | None = None

    def mapped(self) -> Scene:
        """The scene as the map knows it: only `in_map` objects and no people."""
        return dataclasses.replace(
            self,
            boxes=tuple(b for b in self.boxes if b.in_map),
            cylinders=tuple(c for c in self.cylinders if c.in_map),
            people=(),
        )

    def with_image_size(self, image_size: tuple[int, int]) -> Scene:
        return dataclasses.replace(self, camera=dataclasses.replace(self.camera, image_size=tuple(image_size)))

"""Procedural indoor scenes for the simulator, described as plain data and compiled to MJCF.

A `Scene` is a flat world (metres, x/y on the floor, z up, yaw in radians about z): static boxes and cylinders
(walls, furniture, unusual obstacles), moving people on ping-pong polyline paths, materials and lights, the
camera the robot carries, and optionally a route (start pose, goal point). Every static object says whether it is
part of the map (`in_map`): closed-loop scenarios add obstacles that the topological map does not show.

Two families, so that pre-training and fine-tuning differ the way the paper's domains do:
- pre-training styles `pretrain-open`, `pretrain-corridor`, `pretrain-cluttered`, `pretrain-crowd`: a wide
  fisheye-like camera (125 degrees horizontal, equidistant) 0.35 m above the floor, varied textures and lighting;
- the target `office`: a ring of corridors with cross corridors (junctions), desks, chairs, boxes, shelves,
  plants and bins, people walking; a pinhole camera of 110 degrees horizontal, 0.55 m above the floor.

`SCENARIOS` builds the paper's five closed-loop scenarios in the office style.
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
PRETRAIN_DOMAINS = ("pretrain-open", "pretrain-corridor", "pretrain-cluttered", "pretrain-crowd")
DOMAINS = PRETRAIN_DOMAINS + ("office",)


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


FISHEYE_MAX_THETA_DEG = 80.0  # rays further off axis than this are outside the image circle (black, no depth)
FISHEYE_SUPERSAMPLE = 1.5  # the wide pinhole behind a fisheye has 1.5x its width and height


def render_resolution(camera: CameraSpec) -> tuple[int, int, float]:
    """The pinhole render behind a camera: (width, height, horizontal fov in degrees).

    A fisheye is rendered at FISHEYE_SUPERSAMPLE times its size with a pinhole that covers its corners, or the image circle of
    FISHEYE_MAX_THETA_DEG where the corners lie further off axis."""
    w, h = camera.image_size
    if camera.kind == "pinhole":
        return w, h, camera.hfov_deg
    rw, rh = int(round(FISHEYE_SUPERSAMPLE * w)), int(round(FISHEYE_SUPERSAMPLE * h))
    theta_corner = math.radians(camera.hfov_deg / 2.0) * math.hypot(w, h) / w
    theta_cover = min(theta_corner, math.radians(FISHEYE_MAX_THETA_DEG))
    half_width = math.tan(theta_cover) * w / math.hypot(w, h)
    return rw, rh, 2.0 * math.degrees(math.atan(half_width))


def vertical_fov_deg(hfov_deg: float, width: int, height: int) -> float:
    """MJCF `fovy` (vertical) for a pinhole of horizontal field of view `hfov_deg` and size width x height."""
    return 2.0 * math.degrees(math.atan(math.tan(math.radians(hfov_deg) / 2.0) * height / width))


def _rgb(c) -> str:
    return " ".join(f"{v:.3f}" for v in c)


def to_mjcf(scene: Scene) -> str:
    """The MJCF text of a scene with the kinematic robot (slide x, slide y, hinge yaw) and its camera."""
    xmin, ymin, xmax, ymax = scene.bounds
    rw, rh, rfov = render_resolution(scene.camera)
    fovy = vertical_fov_deg(rfov, rw, rh)
    extent = 10.0
    parts = [
        '<mujoco model="dcling_scene">',
        '<option><flag gravity="disable" contact="enable"/></option>',
        f'<statistic extent="{extent}" center="0 0 0"/>',
        "<visual>",
        f'<global offwidth="{max(rw, 64)}" offheight="{max(rh, 64)}"/>',
        '<quality shadowsize="0" offsamples="0" numslices="16" numstacks="8"/>',
        f'<map znear="{DEPTH_NEAR_M / extent}" zfar="{DEPTH_FAR_M / extent}"/>',
        f'<headlight ambient="{_rgb([scene.ambient] * 3)}" diffuse="0.2 0.2 0.2" specular="0 0 0"/>',
        "</visual>",
        "<asset>",
    ]
    for m in scene.materials:
        mark = f' mark="{m.mark}" markrgb="{_rgb(m.rgb2)}" random="0.08"' if m.mark != "none" else ""
        parts.append(
            f'<texture name="{m.name}" type="2d" builtin="{m.builtin}" rgb1="{_rgb(m.rgb1)}" '
            f'rgb2="{_rgb(m.rgb2)}" width="64" height="64"{mark}/>'
        )
        parts.append(
            f'<material name="{m.name}" texture="{m.name}" texrepeat="{m.texrepeat[0]} {m.texrepeat[1]}" '
            'texuniform="true" specular="0.1"/>'
        )
    parts += ["</asset>", "<worldbody>"]
    cx, cy = (xmin + xmax) / 2, (ymin + ymax) / 2
    parts.append(
        f'<geom name="floor" type="plane" pos="{cx} {cy} 0" size="{(xmax - xmin) / 2 + 1} {(ymax - ymin) / 2 + 1} 2" '
        f'material="{scene.floor_material}" contype="0" conaffinity="0"/>'
    )
    d = np.asarray(scene.light_dir, dtype=float)
    parts.append(
        f'<light directional="true" pos="{cx} {cy} 6" dir="{_rgb(d / np.linalg.norm(d))}" '
        f'diffuse="{_rgb([scene.light_diffuse] * 3)}" castshadow="false"/>'
    )
    for i, b in enumerate(scene.boxes):
        hz = b.height / 2
        parts.append(
            f'<geom name="box{i}_{b.kind}" type="box" pos="{b.center[0]} {b.center[1]} {b.z_base + hz}" '
            f'size="{b.half_size[0]} {b.half_size[1]} {hz}" euler="0 0 {math.degrees(b.yaw)}" '
            f'material="{b.material}" contype="1" conaffinity="1"/>'
        )
    for i, c in enumerate(scene.cylinders):
        parts.append(
            f'<geom name="cyl{i}_{c.kind}" type="cylinder" pos="{c.center[0]} {c.center[1]} {c.height / 2}" '
            f'size="{c.radius} {c.height / 2}" material="{c.material}" contype="1" conaffinity="1"/>'
        )
    for i, p in enumerate(scene.people):
        x, y = p.position(0.0)
        body_h = p.height - 2 * 0.12
        parts.append(
            f'<body name="person{i}" mocap="true" pos="{x} {y} 0">'
            f'<geom name="person{i}" type="cylinder" pos="0 0 {body_h / 2}" size="{p.radius} {body_h / 2}" '
            f'material="{p.material}" contype="1" conaffinity="1"/>'
            f'<geom name="person{i}_head" type="sphere" pos="0 0 {body_h + 0.12}" size="0.12" '
            'rgba="0.85 0.7 0.6 1" contype="0" conaffinity="0"/></body>'
        )
    cam_h = scene.camera.height_m
    parts += [
        '<body name="robot" pos="0 0 0">',
        '<joint name="robot_x" type="slide" axis="1 0 0"/>',
        '<joint name="robot_y" type="slide" axis="0 1 0"/>',
        '<joint name="robot_yaw" type="hinge" axis="0 0 1"/>',
        f'<geom name="robot" type="cylinder" pos="0 0 {cam_h / 2 + 0.01}" size="{ROBOT_RADIUS_M} {cam_h / 2}" '
        f'group="{ROBOT_GEOM_GROUP}" mass="10" margin="{CLEARANCE_RANGE_M}" gap="{CLEARANCE_RANGE_M}" '
        'contype="1" conaffinity="1" rgba="0.2 0.2 0.8 1"/>',
        f'<camera name="eye" pos="0 0 {cam_h}" xyaxes="0 -1 0 0 0 1" fovy="{fovy:.6f}"/>',
        "</body>",
        "</worldbody>",
        "</mujoco>",
    ]
    return "\n".join(parts)


# ----------------------------------------------------------------------------------------------------------
# Procedural generators


def _rand_rgb(rng: np.random.Generator, lo: float = 0.15, hi: float = 0.9) -> tuple[float, float, float]:
    return tuple(float(v) for v in rng.uniform(lo, hi, size=3))


def _pretrain_materials(rng: np.random.Generator) -> tuple[Material, ...]:
    builtins = ("checker", "gradient", "flat")
    marks = ("none", "edge", "cross", "random")
    mats = [
        Material(
            f"mat{i}",
            builtins[int(rng.integers(len(builtins)))],
            _rand_rgb(rng),
            _rand_rgb(rng),
            marks[int(rng.integers(len(marks)))],
            (float(rng.uniform(0.5, 3.0)), float(rng.uniform(0.5, 3.0))),
        )
        for i in range(6)
    ]
    return tuple(mats)


def office_materials(rng: np.random.Generator) -> tuple[Material, ...]:
    carpet = tuple(float(v) for v in np.array([0.35, 0.38, 0.45]) + rng.uniform(-0.05, 0.05, 3))
    return (
        Material("carpet", "flat", carpet, tuple(c * 0.8 for c in carpet), "random", (4.0, 4.0)),
        Material("office_wall", "flat", (0.92, 0.91, 0.88), (0.8, 0.8, 0.78), "random", (1.0, 1.0)),
        Material("wood", "gradient", (0.55, 0.38, 0.22), (0.42, 0.28, 0.15), "none", (1.0, 1.0)),
        Material("metal", "flat", (0.6, 0.62, 0.65), (0.5, 0.5, 0.55), "edge", (1.0, 1.0)),
        Material("cardboard", "flat", (0.7, 0.55, 0.35), (0.6, 0.45, 0.3), "cross", (1.0, 1.0)),
        Material("fabric", "checker", (0.15, 0.2, 0.35), (0.1, 0.12, 0.25), "none", (8.0, 8.0)),
        Material("plant", "flat", (0.15, 0.5, 0.2), (0.1, 0.35, 0.12), "random", (2.0, 2.0)),
        Material("orange", "flat", (0.95, 0.45, 0.1), (0.95, 0.95, 0.95), "edge", (1.0, 1.0)),
        Material("clothes", "checker", (0.3, 0.3, 0.6), (0.6, 0.2, 0.2), "none", (3.0, 3.0)),
    )


def _walls_around(xmin, ymin, xmax, ymax, height, material, t=0.1) -> list[Box]:
    """Four walls whose inner faces lie on the rectangle's edges."""
    w, h = xmax - xmin, ymax - ymin
    return [
        Box(((xmin + xmax) / 2, ymin - t), (w / 2 + 2 * t, t), height, material),
        Box(((xmin + xmax) / 2, ymax + t), (w / 2 + 2 * t, t), height, material),
        Box((xmin - t, (ymin + ymax) / 2), (t, h / 2), height, material),
        Box((xmax + t, (ymin + ymax) / 2), (t, h / 2), height, material),
    ]


def _pretrain_camera() -> CameraSpec:
    return CameraSpec("fisheye", 125.0, 0.35, (160, 120))


def _office_camera() -> CameraSpec:
    return CameraSpec("pinhole", 110.0, 0.55, (160, 120))


def _scatter(rng, n, region, mats, kinds=("crate", "pillar"), keep_clear=(), min_gap=0.9):
    """n random boxes and cylinders in region (xmin, ymin, xmax, ymax), apart from each other and from keep_clear."""
    xmin, ymin, xmax, ymax = region
    placed: list[tuple[float, float, float]] = [(x, y, r) for x, y, r in keep_clear]
    boxes, cyls = [], []
    for _ in range(n * 20):
        if len(boxes) + len(cyls) >= n:
            break
        x, y = rng.uniform(xmin, xmax), rng.uniform(ymin, ymax)
        size = rng.uniform(0.2, 0.6)
        if any(math.hypot(x - px, y - py) < size + pr + min_gap for px, py, pr in placed):
            continue
        placed.append((x, y, size))
        mat = mats[int(rng.integers(len(mats)))].name
        if rng.random() < 0.5:
            hs = (float(size), float(rng.uniform(0.15, size)))
            boxes.append(Box((float(x), float(y)), hs, float(rng.uniform(0.4, 1.6)), mat, float(rng.uniform(0, math.pi)), kinds[0]))
        else:
            cyls.append(Cylinder((float(x), float(y)), float(size * 0.6), float(rng.uniform(0.5, 2.0)), mat, kinds[1]))
    return boxes, cyls


def _pretrain_style(rng: np.random.Generator, mats) -> dict:
    return dict(
        materials=mats,
        floor_material=mats[0].name,
        light_diffuse=float(rng.uniform(0.3, 0.8)),
        light_dir=(float(rng.uniform(-0.6, 0.6)), float(rng.uniform(-0.6, 0.6)), -1.0),
        ambient=float(rng.uniform(0.2, 0.5)),
        camera=_pretrain_camera(),
    )


def pretrain_open(rng: np.random.Generator) -> Scene:
    mats = _pretrain_materials(rng)
    w, h = float(rng.uniform(12, 18)), float(rng.uniform(10, 16))
    walls = _walls_around(0, 0, w, h, float(rng.uniform(0.6, 1.5)), mats[1].name)
    boxes, cyls = _scatter(rng, int(rng.integers(8, 16)), (1, 1, w - 1, h - 1), mats[2:], min_gap=1.2)
    return Scene("pretrain-open", (0, 0, w, h), boxes=tuple(walls + boxes), cylinders=tuple(cyls), **_pretrain_style(rng, mats))


def pretrain_corridor(rng: np.random.Generator) -> Scene:
    """An L-shaped corridor with a few objects against the walls."""
    mats = _pretrain_materials(rng)
    length, width, leg = float(rng.uniform(16, 24)), float(rng.uniform(2.0, 3.0)), float(rng.uniform(6, 10))
    height = float(rng.uniform(2.0, 3.0))
    wall = mats[1].name
    t = 0.1
    boxes = [
        Box((length / 2, -t), (length / 2 + t, t), height, wall),  # bottom wall of the long leg
        Box(((length - width) / 2, width + t), ((length - width) / 2 + t, t), height, wall),  # top wall, up to the bend
        Box((-t, width / 2), (t, width / 2), height, wall),  # closed end
        Box((length + t, (width + leg) / 2), (t, (width + leg) / 2 + t), height, wall),  # outer wall of the leg
        Box((length - width - t, width + leg / 2), (t, leg / 2), height, wall),  # inner wall of the leg
        Box((length - width / 2, width + leg + t), (width / 2 + t, t), height, wall),  # closed end of the leg
        # the inside of the L is solid, so that nothing can be planned or seen outside the corridor
        Box(((length - width) / 2 - t, width + 2 * t + leg / 2), ((length - width) / 2, leg / 2 + 0.1), height, wall),
    ]
    for _ in range(int(rng.integers(3, 7))):
        x = float(rng.uniform(1.5, length - width - 1.0))
        side = 1 if rng.random() < 0.5 else 0
        d = float(rng.uniform(0.15, 0.3))
        y = width - d if side else d
        boxes.append(Box((x, y), (float(rng.uniform(0.2, 0.5)), d), float(rng.uniform(0.5, 1.2)), mats[int(rng.integers(2, 6))].name, kind="cabinet"))
    return Scene("pretrain-corridor", (-0.2, -0.2, length + 0.2, width + leg + 0.2), boxes=tuple(boxes), **_pretrain_style(rng, mats))


def pretrain_cluttered(rng: np.random.Generator) -> Scene:
    mats = _pretrain_materials(rng)
    w, h = float(rng.uniform(7, 10)), float(rng.uniform(6, 9))
    walls = _walls_around(0, 0, w, h, float(rng.uniform(2.0, 2.8)), mats[1].name)
    boxes, cyls = _scatter(rng, int(rng.integers(10, 18)), (0.6, 0.6, w - 0.6, h - 0.6), mats[2:], kinds=("furniture", "stool"), min_gap=0.75)
    return Scene("pretrain-cluttered", (0, 0, w, h), boxes=tuple(walls + boxes), cylinders=tuple(cyls), **_pretrain_style(rng, mats))


def pretrain_crowd(rng: np.random.Generator) -> Scene:
    mats = _pretrain_materials(rng)
    w, h = float(rng.uniform(12, 16)), float(rng.uniform(10, 14))
    walls = _walls_around(0, 0, w, h, float(rng.uniform(1.5, 3.0)), mats[1].name)
    boxes, cyls = _scatter(rng, int(rng.integers(2, 5)), (1, 1, w - 1, h - 1), mats[2:], min_gap=1.5)
    people = []
    for _ in range(int(rng.integers(5, 9))):
        a = rng.uniform([1, 1], [w - 1, h - 1])
        b = rng.uniform([1, 1], [w - 1, h - 1])
        people.append(Person((tuple(map(float, a)), tuple(map(float, b))), float(rng.uniform(0.3, 0.9)), mats[int(rng.integers(2, 6))].name, float(rng.uniform(0, 10))))
    return Scene("pretrain-crowd", (0, 0, w, h), boxes=tuple(walls + boxes), cylinders=tuple(cyls), people=tuple(people), **_pretrain_style(rng, mats))


def _office_style(rng: np.random.Generator) -> dict:
    return dict(
        materials=office_materials(rng),
        floor_material="carpet",
        light_diffuse=float(rng.uniform(0.45, 0.6)),
        light_dir=(0.0, 0.0, -1.0),
        ambient=float(rng.uniform(0.4, 0.5)),
        camera=_office_camera(),
    )


def chair(x: float, y: float, yaw: float, in_map: bool = True) -> list[Box]:
    """A chair: a seat on the floor (its footprint is the obstacle) and a backrest above its rear edge."""
    c, s = math.cos(yaw), math.sin(yaw)
    back = (x - 0.22 * c, y - 0.22 * s)
    return [
        Box((x, y), (0.25, 0.25), 0.45, "fabric", yaw, "chair", in_map),
        Box(back, (0.03, 0.25), 0.45, "fabric", yaw, "chair", in_map, z_base=0.45),
    ]


def office_building(rng: np.random.Generator, size=(32.0, 20.0), corridor=2.4, cross_x=(11.0, 21.0)) -> Scene:
    """A building whose corridors form a ring, crossed by corridors at `cross_x` (T-junctions on the ring).

    The blocks between corridors are solid (offices behind closed walls); furniture stands against the walls."""
    w, h = size
    c = corridor
    wall = "office_wall"
    boxes = _walls_around(0, 0, w, h, 2.6, wall)
    edges = [c] + [v for x in cross_x for v in (x - c / 2, x + c / 2)] + [w - c]
    for x0, x1 in zip(edges[0::2], edges[1::2]):
        boxes.append(Box(((x0 + x1) / 2, h / 2), ((x1 - x0) / 2, h / 2 - c), 2.6, wall))
    furniture: list[Box] = []
    cyls: list[Cylinder] = []
    kinds = ("desk", "shelf", "box", "chair", "plant", "bin")
    for _ in range(int(rng.integers(10, 16))):
        kind = kinds[int(rng.integers(len(kinds)))]
        if rng.random() < 0.5:  # along the bottom or top corridor, against the outer wall
            x = float(rng.uniform(1.0, w - 1.0))
            top = rng.random() < 0.5
            if any(abs(x - cx) < c for cx in cross_x):
                continue
            d = 0.3
            y = h - d if top else d
            yaw = 0.0
        else:  # along the left or right corridor
            y = float(rng.uniform(c + 0.8, h - c - 0.8))
            right = rng.random() < 0.5
            d = 0.3
            x = w - d if right else d
            yaw = math.pi / 2
        if kind == "desk":
            furniture.append(Box((x, y), (0.6, 0.25), 0.75, "wood", yaw, kind))
        elif kind == "shelf":
            furniture.append(Box((x, y), (0.45, 0.2), 1.8, "metal", yaw, kind))
        elif kind == "box":
            furniture.append(Box((x, y), (0.25, 0.25), 0.5, "cardboard", float(rng.uniform(0, 1)), kind))
        elif kind == "chair":
            furniture += chair(x, y, yaw + math.pi)
        elif kind == "plant":
            cyls.append(Cylinder((x, y), 0.22, 1.1, "plant", kind))
        else:
            cyls.append(Cylinder((x, y), 0.18, 0.6, "metal", kind))
    people = []
    for _ in range(int(rng.integers(1, 4))):
        y = c / 2 if rng.random() < 0.5 else h - c / 2
        people.append(Person(((2.0, y), (w - 2.0, y)), float(rng.uniform(0.3, 0.7)), "clothes", float(rng.uniform(0, 20))))
    return Scene("office", (0, 0, w, h), boxes=tuple(boxes + furniture), cylinders=tuple(cyls), people=tuple(people), **_office_style(rng))


DOMAIN_SCENES = {
    "pretrain-open": pretrain_open,
    "pretrain-corridor": pretrain_corridor,
    "pretrain-cluttered": pretrain_cluttered,
    "pretrain-crowd": pretrain_crowd,
    "office": office_building,
}


def make_domain_scene(domain: str, seed: int) -> Scene:
    """A random scene of a generation domain (without a route; the generator samples one)."""
    if domain not in DOMAIN_SCENES:
        raise ValueError(f"unknown domain {domain!r}; choose one of {', '.join(DOMAINS)}")
    return DOMAIN_SCENES[domain](np.random.default_rng(seed))


# ----------------------------------------------------------------------------------------------------------
# The paper's closed-loop scenarios (office style, pinhole camera)


def _corridor(length: float, width: float) -> list[Box]:
    return _walls_around(0, 0, length, width, 2.6, "office_wall")


def basic_obstacle(rng: np.random.Generator) -> Scene:
    """A 12 m corridor with one stationary box in its middle that the map does not show."""
    L, W = 12.0, 2.4
    box = Box((6.0 + float(rng.uniform(-0.5, 0.5)), W / 2 + float(rng.uniform(-0.15, 0.15))), (0.3, 0.3), 0.6, "cardboard", 0.0, "box", in_map=False)
    return Scene("basic_obstacle", (0, 0, L, W), boxes=tuple(_corridor(L, W) + [box]), start=(1.0, W / 2, 0.0), goal=(11.0, W / 2), **_office_style(rng))


def dynamic_corridor(rng: np.random.Generator) -> Scene:
    """A 20 m corridor: after about 10 m a chair in the middle that the map does not show, and people crossing."""
    L, W = 20.0, 3.0
    boxes = _corridor(L, W) + chair(10.0 + float(rng.uniform(-0.5, 0.5)), W / 2, float(rng.uniform(0, math.pi)), in_map=False)
    people = tuple(
        Person(((x, 0.35), (x, W - 0.35)), float(rng.uniform(0.3, 0.5)), "clothes", float(rng.uniform(0, 2)))
        for x in (5.0 + float(rng.uniform(-0.5, 0.5)), 14.5 + float(rng.uniform(-0.5, 0.5)))
    )
    return Scene("dynamic_corridor", (0, 0, L, W), boxes=tuple(boxes), people=people, start=(1.0, W / 2, 0.0), goal=(19.0, W / 2), **_office_style(rng))


def long_range(rng: np.random.Generator) -> Scene:
    """About 50 m: half a circuit of the office ring through two junctions, with changes that the map lacks."""
    w, h, c = 36.0, 20.0, 2.4
    base = office_building(rng, size=(w, h), corridor=c, cross_x=(12.0, 24.0))
    changes = [
        Box((6.0, c / 2 + 0.4), (0.3, 0.3), 0.6, "cardboard", 0.3, "box", in_map=False),
        Box((29.0, c / 2 - 0.4), (0.3, 0.3), 0.6, "cardboard", 0.0, "box", in_map=False),
    ]
    changes += chair(w - c / 2 + 0.3, 6.0, math.pi / 2, in_map=False)
    route_clear = [b for b in base.boxes if b.kind == "wall" or not _near_route(b.center, w, h, c)]
    cyls = tuple(cy for cy in base.cylinders if not _near_route(cy.center, w, h, c))
    people = (Person(((4.0, c / 2 + 0.5), (w - 4.0, c / 2 + 0.5)), 0.4, "clothes", 10.0),)
    return dataclasses.replace(
        base, name="long_range", boxes=tuple(route_clear + changes), cylinders=cyls, people=people,
        start=(c / 2, h / 2 - 1.0, -math.pi / 2), goal=(w - c / 2, h / 2),
    )


def _near_route(p, w, h, c) -> bool:
    """Whether a furniture position lies in the lower half of the ring (the long-range route)."""
    x, y = p
    return y < c + 0.5 or ((x < c + 0.5 or x > w - c - 0.5) and y < h / 2 + 1.0)


def single_obstacle(rng: np.random.Generator) -> Scene:
    """An 8 m x 5 m room; one chair on the 6 m route that the map does not show."""
    L, W = 8.0, 5.0
    boxes = _corridor(L, W) + chair(4.0 + float(rng.uniform(-0.3, 0.3)), W / 2 + float(rng.uniform(-0.1, 0.1)), float(rng.uniform(0, math.pi)), in_map=False)
    return Scene("single_obstacle", (0, 0, L, W), boxes=tuple(boxes), start=(1.0, W / 2, 0.0), goal=(7.0, W / 2), **_office_style(rng))


def multi_obstacle(rng: np.random.Generator) -> Scene:
    """A 15 m x 5 m area with three obstacles, alternating left and right of the route, absent from the map."""
    L, W = 15.0, 5.0
    y0 = W / 2
    obstacles = [
        Box((4.0, y0 + 0.35), (0.3, 0.3), 0.6, "cardboard", float(rng.uniform(0, 1)), "box", in_map=False),
        *chair(7.5, y0 - 0.35, float(rng.uniform(0, math.pi)), in_map=False),
    ]
    cyls = (Cylinder((11.0, y0 + 0.35), 0.25, 0.9, "orange", "bin", in_map=False),)
    return Scene("multi_obstacle", (0, 0, L, W), boxes=tuple(_corridor(L, W) + obstacles), cylinders=cyls, start=(1.0, y0, 0.0), goal=(14.0, y0), **_office_style(rng))


SCENARIOS = {
    "basic_obstacle": basic_obstacle,
    "dynamic_corridor": dynamic_corridor,
    "long_range": long_range,
    "single_obstacle": single_obstacle,
    "multi_obstacle": multi_obstacle,
}


def make_scenario_scene(name: str, seed: int) -> Scene:
    if name not in SCENARIOS:
        raise ValueError(f"unknown scenario {name!r}; choose one of {', '.join(SCENARIOS)}")
    return SCENARIOS[name](np.random.default_rng(seed))


# ----------------------------------------------------------------------------------------------------------
# 2-D geometry of the static world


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


def footprint_distance(scene: Scene, xy) -> float:
    """Exact distance (metres) from a point to the nearest static footprint; negative inside one."""
    p = np.asarray(xy, dtype=np.float64)
    best = math.inf
    for b in scene.boxes:
        c, s = math.cos(b.yaw), math.sin(b.yaw)
        d = p - np.asarray(b.center)
        local = np.abs(np.array([c * d[0] + s * d[1], -s * d[0] + c * d[1]])) - np.asarray(b.half_size)
        outside = float(np.linalg.norm(np.maximum(local, 0.0)))
        best = min(best, outside if outside > 0 else float(np.max(local)))
    for cy in scene.cylinders:
        best = min(best, float(np.linalg.norm(p - np.asarray(cy.center))) - cy.radius)
    return best

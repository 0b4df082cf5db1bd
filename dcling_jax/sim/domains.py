"""The procedural scenes of the simulator's domains.

Two families, so that pre-training and fine-tuning differ the way the paper's domains do:
- pre-training styles `pretrain-open`, `pretrain-corridor`, `pretrain-cluttered`, `pretrain-crowd`: a wide
  fisheye-like camera (125 degrees horizontal, equidistant) 0.35 m above the floor, varied textures and lighting;
- the target `office`: a ring of corridors with cross corridors (junctions), desks, tables on thin legs whose tops
  overhang at camera height, chairs, boxes, shelves, plants and bins standing at varied distances from the walls,
  people walking; a pinhole camera of 110 degrees horizontal, 0.55 m above the floor. Some objects have the colour
  and texture of the carpet or the walls (`carpet_like`, `wall_like`: poor contrast in RGB, clear in depth).

`unmapped_obstacle` makes the objects that demonstrations put on a route without telling the map: boxes, chairs,
tables, bins and boards in the office style (a share of them low-contrast), crates, pillars and stools in the
pre-training styles.
"""

from __future__ import annotations

import math

import numpy as np

from dcling_jax.sim.scenes import Box, CameraSpec, Cylinder, Material, Person, Scene

PRETRAIN_DOMAINS = ("pretrain-open", "pretrain-corridor", "pretrain-cluttered", "pretrain-crowd")
DOMAINS = PRETRAIN_DOMAINS + ("office",)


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
        # poor contrast in RGB, same texture: objects that look like the floor behind them (the carpet brightened by
        # the light from above that their vertical faces lack) or like the walls (vertical, lit as they are)
        Material("carpet_like", "flat", tuple(min(1.0, c * 1.6) for c in carpet), tuple(min(1.0, c * 1.3) for c in carpet), "random", (4.0, 4.0)),
        Material("wall_like", "flat", (0.9, 0.89, 0.86), (0.79, 0.79, 0.77), "random", (1.0, 1.0)),
    )


def walls_around(xmin, ymin, xmax, ymax, height, material, t=0.1) -> list[Box]:
    """Four walls whose inner faces lie on the rectangle's edges."""
    w, h = xmax - xmin, ymax - ymin
    return [
        Box(((xmin + xmax) / 2, ymin - t), (w / 2 + 2 * t, t), height, material),
        Box(((xmin + xmax) / 2, ymax + t), (w / 2 + 2 * t, t), height, material),
        Box((xmin - t, (ymin + ymax) / 2), (t, h / 2), height, material),
        Box((xmax + t, (ymin + ymax) / 2), (t, h / 2), height, material),
    ]


def pretrain_camera() -> CameraSpec:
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
        camera=pretrain_camera(),
    )


def pretrain_open(rng: np.random.Generator) -> Scene:
    mats = _pretrain_materials(rng)
    w, h = float(rng.uniform(12, 18)), float(rng.uniform(10, 16))
    walls = walls_around(0, 0, w, h, float(rng.uniform(0.6, 1.5)), mats[1].name)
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
    walls = walls_around(0, 0, w, h, float(rng.uniform(2.0, 2.8)), mats[1].name)
    boxes, cyls = _scatter(rng, int(rng.integers(10, 18)), (0.6, 0.6, w - 0.6, h - 0.6), mats[2:], kinds=("furniture", "stool"), min_gap=0.75)
    return Scene("pretrain-cluttered", (0, 0, w, h), boxes=tuple(walls + boxes), cylinders=tuple(cyls), **_pretrain_style(rng, mats))


def pretrain_crowd(rng: np.random.Generator) -> Scene:
    mats = _pretrain_materials(rng)
    w, h = float(rng.uniform(12, 16)), float(rng.uniform(10, 14))
    walls = walls_around(0, 0, w, h, float(rng.uniform(1.5, 3.0)), mats[1].name)
    boxes, cyls = _scatter(rng, int(rng.integers(2, 5)), (1, 1, w - 1, h - 1), mats[2:], min_gap=1.5)
    people = []
    for _ in range(int(rng.integers(5, 9))):
        a = rng.uniform([1, 1], [w - 1, h - 1])
        b = rng.uniform([1, 1], [w - 1, h - 1])
        people.append(Person((tuple(map(float, a)), tuple(map(float, b))), float(rng.uniform(0.3, 0.9)), mats[int(rng.integers(2, 6))].name, float(rng.uniform(0, 10))))
    return Scene("pretrain-crowd", (0, 0, w, h), boxes=tuple(walls + boxes), cylinders=tuple(cyls), people=tuple(people), **_pretrain_style(rng, mats))


def office_style(rng: np.random.Generator) -> dict:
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


def table(x: float, y: float, yaw: float, half_size: tuple[float, float], top_z: float, material: str = "wood",
          in_map: bool = True, leg_material: str = "metal") -> tuple[list[Box], list[Cylinder]]:
    """A table: a 4 cm top whose upper face is `top_z` above the floor on four legs of 2 cm radius, inset 5 cm
    from its corners. The top's footprint (which covers the legs) is the obstacle; at the office camera's height
    the top is seen edge-on, a thin line in RGB above thin legs, a solid band in depth."""
    thickness = 0.04
    top = Box((x, y), half_size, thickness, material, yaw, "table", in_map, z_base=top_z - thickness)
    c, s = math.cos(yaw), math.sin(yaw)
    hx, hy = half_size[0] - 0.05, half_size[1] - 0.05
    legs = [
        Cylinder((x + c * u - s * v, y + s * u + c * v), 0.02, top_z - thickness, leg_material, "table", in_map)
        for u, v in ((hx, hy), (-hx, hy), (-hx, -hy), (hx, -hy))
    ]
    return [top], legs


def _office_furniture(rng: np.random.Generator, kind: str, x: float, y: float, yaw: float) -> tuple[list[Box], list[Cylinder]]:
    """One piece of mapped office furniture whose back faces the direction yaw + pi (towards its wall)."""
    if kind == "desk":
        return [Box((x, y), (0.6, 0.25), 0.75, "wood", yaw, kind)], []
    if kind == "table":
        return table(x, y, yaw, (0.6, 0.35), float(rng.uniform(0.5, 0.6)), "wall_like" if rng.random() < 0.5 else "wood")
    if kind == "shelf":
        return [Box((x, y), (0.45, 0.2), 1.8, "metal", yaw, kind)], []
    if kind == "box":
        material = ("cardboard", "carpet_like", "wall_like")[int(rng.integers(3))]
        return [Box((x, y), (0.25, 0.25), 0.5, material, float(rng.uniform(0, 1)), kind)], []
    if kind == "chair":
        return chair(x, y, yaw + math.pi), []
    if kind == "plant":
        return [], [Cylinder((x, y), 0.22, 1.1, "plant", kind)]
    return [], [Cylinder((x, y), 0.18, 0.6, "metal", kind)]


_OFFICE_FURNITURE_DEPTH_M = {"desk": 0.25, "table": 0.35, "shelf": 0.2, "box": 0.36, "chair": 0.36, "plant": 0.22, "bin": 0.18}


def office_building(rng: np.random.Generator, size=(32.0, 20.0), corridor: float | None = None, cross_x=(11.0, 21.0)) -> Scene:
    """A building whose corridors form a ring, crossed by corridors at `cross_x` (T-junctions on the ring), all
    `corridor` metres wide (default: drawn from 2.4-3.2 m).

    The blocks between corridors are solid (offices behind closed walls); furniture stands along the walls, its
    back 0 to 0.5 m away from the wall (so some of it stands out into the corridor)."""
    w, h = size
    c = float(rng.uniform(2.4, 3.2)) if corridor is None else corridor
    wall = "office_wall"
    boxes = walls_around(0, 0, w, h, 2.6, wall)
    edges = [c] + [v for x in cross_x for v in (x - c / 2, x + c / 2)] + [w - c]
    for x0, x1 in zip(edges[0::2], edges[1::2]):
        boxes.append(Box(((x0 + x1) / 2, h / 2), ((x1 - x0) / 2, h / 2 - c), 2.6, wall))
    furniture: list[Box] = []
    cyls: list[Cylinder] = []
    kinds = tuple(_OFFICE_FURNITURE_DEPTH_M)
    for _ in range(int(rng.integers(12, 19))):
        kind = kinds[int(rng.integers(len(kinds)))]
        d = _OFFICE_FURNITURE_DEPTH_M[kind] + float(rng.uniform(0.0, 0.5))  # the centre's distance from its wall
        where = rng.random()
        if where < 0.4:  # along the bottom or top corridor, against the outer wall
            x = float(rng.uniform(1.0, w - 1.0))
            top = rng.random() < 0.5
            if any(abs(x - cx) < c for cx in cross_x):
                continue
            y, yaw = (h - d, -math.pi / 2) if top else (d, math.pi / 2)
        elif where < 0.7:  # along the left or right corridor
            y = float(rng.uniform(c + 0.8, h - c - 0.8))
            right = rng.random() < 0.5
            x, yaw = (w - d, math.pi) if right else (d, 0.0)
        else:  # along a cross corridor
            cx = cross_x[int(rng.integers(len(cross_x)))]
            y = float(rng.uniform(c + 0.8, h - c - 0.8))
            left = rng.random() < 0.5
            x, yaw = (cx - c / 2 + d, 0.0) if left else (cx + c / 2 - d, math.pi)
        # yaw faces away from the wall; boxes and desks are laid out with their long side along the wall
        b, cy = _office_furniture(rng, kind, x, y, yaw + math.pi / 2 if kind in ("desk", "shelf", "table") else yaw)
        furniture += b
        cyls += cy
    people = []
    for _ in range(int(rng.integers(1, 4))):  # along the bottom or top corridor, keeping to one side
        y = (c / 2 if rng.random() < 0.5 else h - c / 2) + float(rng.choice([-1.0, 1.0]) * rng.uniform(0.2, 0.45))
        people.append(Person(((2.0, y), (w - 2.0, y)), float(rng.uniform(0.3, 0.7)), "clothes", float(rng.uniform(0, 20))))
    return Scene("office", (0, 0, w, h), boxes=tuple(boxes + furniture), cylinders=tuple(cyls), people=tuple(people), **office_style(rng))


def unmapped_obstacle(scene: Scene, rng: np.random.Generator, xy, yaw: float) -> tuple[list[Box], list[Cylinder]]:
    """A random object at xy (turned by yaw) that the map does not show, in the style of the scene's domain:
    office: a box (cardboard or low-contrast), a chair, a table on thin legs with its top at camera height, a
    bin or a standing board; pre-training styles: a crate, a pillar or a stool in the scene's own materials."""
    x, y = float(xy[0]), float(xy[1])
    if scene.name.startswith("pretrain"):
        mats = [m.name for m in scene.materials[2:]]
        mat = mats[int(rng.integers(len(mats)))]
        kind = rng.random()
        if kind < 0.45:
            return [Box((x, y), (float(rng.uniform(0.2, 0.4)), float(rng.uniform(0.15, 0.35))), float(rng.uniform(0.4, 1.2)), mat, yaw, "crate", False)], []
        if kind < 0.8:
            return [], [Cylinder((x, y), float(rng.uniform(0.12, 0.3)), float(rng.uniform(0.5, 2.0)), mat, "pillar", False)]
        return [], [Cylinder((x, y), float(rng.uniform(0.15, 0.22)), 0.45, mat, "stool", False)]
    kind = rng.random()
    low_contrast = rng.random() < 0.5
    if kind < 0.3:
        material = ("carpet_like", "wall_like")[int(rng.integers(2))] if low_contrast else ("cardboard", "orange")[int(rng.integers(2))]
        half = (float(rng.uniform(0.2, 0.35)), float(rng.uniform(0.2, 0.35)))
        return [Box((x, y), half, float(rng.uniform(0.35, 0.8)), material, yaw, "box", False)], []
    if kind < 0.5:
        return chair(x, y, yaw, in_map=False), []
    if kind < 0.75:
        half = (float(rng.uniform(0.35, 0.6)), float(rng.uniform(0.3, 0.4)))
        return table(x, y, yaw, half, float(rng.uniform(0.5, 0.6)), "wall_like" if low_contrast else "wood", in_map=False)
    if kind < 0.85:
        return [], [Cylinder((x, y), float(rng.uniform(0.15, 0.25)), float(rng.uniform(0.4, 0.9)), "wall_like" if low_contrast else "metal", "bin", False)]
    material = "wall_like" if low_contrast else "metal"
    return [Box((x, y), (float(rng.uniform(0.3, 0.5)), 0.03), float(rng.uniform(1.0, 1.8)), material, yaw, "board", False)], []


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

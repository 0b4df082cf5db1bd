"""The paper's closed-loop scenarios, in the office style (pinhole camera), and `basic_obstacle` with the
pre-training camera: `SCENARIOS`, `make_scenario_scene`."""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from dcling_jax.sim.domains import chair, office_building, office_style, pretrain_camera, walls_around
from dcling_jax.sim.geometry import object_distance
from dcling_jax.sim.scenes import Box, Cylinder, Person, Scene


def _corridor(length: float, width: float) -> list[Box]:
    return walls_around(0, 0, length, width, 2.6, "office_wall")


def basic_obstacle(rng: np.random.Generator) -> Scene:
    """A 12 m corridor, 3 m wide, with one stationary box in its middle that the map does not show."""
    L, W = 12.0, 3.0
    box = Box((6.0 + float(rng.uniform(-0.5, 0.5)), W / 2 + float(rng.uniform(-0.15, 0.15))), (0.3, 0.3), 0.6, "cardboard", 0.0, "box", in_map=False)
    return Scene("basic_obstacle", (0, 0, L, W), boxes=tuple(_corridor(L, W) + [box]), start=(1.0, W / 2, 0.0), goal=(11.0, W / 2), **office_style(rng))


def basic_obstacle_fisheye(rng: np.random.Generator) -> Scene:
    """`basic_obstacle` seen through the pre-training domains' fisheye camera (the zero-shot check: NoMaD before
    any fine-tuning, without the camera change)."""
    return dataclasses.replace(basic_obstacle(rng), name="basic_obstacle_fisheye", camera=pretrain_camera())


def dynamic_corridor(rng: np.random.Generator) -> Scene:
    """A 20 m corridor: after about 10 m a chair in the middle that the map does not show, and people crossing."""
    L, W = 20.0, 3.0
    boxes = _corridor(L, W) + chair(10.0 + float(rng.uniform(-0.5, 0.5)), W / 2, float(rng.uniform(0, math.pi)), in_map=False)
    people = tuple(
        Person(((x, 0.35), (x, W - 0.35)), float(rng.uniform(0.3, 0.5)), "clothes", float(rng.uniform(0, 2)))
        for x in (5.0 + float(rng.uniform(-0.5, 0.5)), 14.5 + float(rng.uniform(-0.5, 0.5)))
    )
    return Scene("dynamic_corridor", (0, 0, L, W), boxes=tuple(boxes), people=people, start=(1.0, W / 2, 0.0), goal=(19.0, W / 2), **office_style(rng))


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
    tops = [b for b in route_clear if b.kind == "table"]
    cyls = tuple(
        cy for cy in base.cylinders
        if not _near_route(cy.center, w, h, c) and (cy.kind != "table" or any(object_distance(t, cy.center) < 0 for t in tops))
    )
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
    return Scene("single_obstacle", (0, 0, L, W), boxes=tuple(boxes), start=(1.0, W / 2, 0.0), goal=(7.0, W / 2), **office_style(rng))


def multi_obstacle(rng: np.random.Generator) -> Scene:
    """A 15 m x 5 m area with three obstacles, alternating left and right of the route, absent from the map: a box
    the colour of the carpet, a chair, and a bin the colour of the walls (poor contrast in RGB, clear in depth)."""
    L, W = 15.0, 5.0
    y0 = W / 2
    obstacles = [
        Box((4.0, y0 + 0.35), (0.3, 0.3), 0.6, "carpet_like", float(rng.uniform(0, 1)), "box", in_map=False),
        *chair(7.5, y0 - 0.35, float(rng.uniform(0, math.pi)), in_map=False),
    ]
    cyls = (Cylinder((11.0, y0 + 0.35), 0.25, 0.9, "wall_like", "bin", in_map=False),)
    return Scene("multi_obstacle", (0, 0, L, W), boxes=tuple(_corridor(L, W) + obstacles), cylinders=cyls, start=(1.0, y0, 0.0), goal=(14.0, y0), **office_style(rng))


SCENARIOS = {
    "basic_obstacle": basic_obstacle,
    "basic_obstacle_fisheye": basic_obstacle_fisheye,
    "dynamic_corridor": dynamic_corridor,
    "long_range": long_range,
    "single_obstacle": single_obstacle,
    "multi_obstacle": multi_obstacle,
}


def make_scenario_scene(name: str, seed: int) -> Scene:
    if name not in SCENARIOS:
        raise ValueError(f"unknown scenario {name!r}; choose one of {', '.join(SCENARIOS)}")
    return SCENARIOS[name](np.random.default_rng(seed))

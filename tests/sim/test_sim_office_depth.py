"""The office where depth matters: obstacles that look like the floor or the walls in RGB but stand out in depth,
and table tops on thin legs at the camera's height. Needs a GL context (fails without one, as test_sim_render)."""

import numpy as np
import pytest

from dcling_jax.sim import domains, scenes
from dcling_jax.sim.robot import World

MATS = domains.office_materials(np.random.default_rng(0))
CAMERA = scenes.CameraSpec("pinhole", 110.0, 0.55, (96, 72))  # the office camera


def render(objects=(), wall_x=6.0):
    boxes = (scenes.Box((wall_x + 0.1, 0.0), (0.1, 4.0), 2.6, "office_wall"),) + tuple(o for o in objects if isinstance(o, scenes.Box))
    cylinders = tuple(o for o in objects if isinstance(o, scenes.Cylinder))
    scene = scenes.Scene("depth", (-1.0, -4.0, wall_x, 4.0), CAMERA, MATS, "carpet", boxes=boxes, cylinders=cylinders,
                    light_diffuse=0.5, light_dir=(0.0, 0.0, -1.0), ambient=0.45)
    world = World(scene)
    try:
        world.set_state((0.0, 0.0, 0.0), 0.0)
        rgb, depth = world.render()
    finally:
        world.close()
    return rgb.astype(np.float64), depth


def contrast(objects, wall_x=6.0):
    """(mean |RGB change| per channel, mean depth change in metres) over the pixels the objects cover."""
    rgb0, depth0 = render((), wall_x)
    rgb1, depth1 = render(objects, wall_x)
    covered = np.abs(depth1 - depth0) > 0.2
    assert covered.sum() > 50
    return float(np.abs(rgb1 - rgb0).mean(axis=-1)[covered].mean()), float(np.abs(depth1 - depth0)[covered].mean())


@pytest.mark.parametrize(
    "low,usual,wall_x",
    [
        (scenes.Box((1.8, 0.0), (0.3, 0.3), 0.5, "carpet_like", kind="box"), scenes.Box((1.8, 0.0), (0.3, 0.3), 0.5, "orange", kind="box"), 6.0),
        (scenes.Box((2.0, 0.0), (0.03, 0.5), 1.8, "wall_like", kind="board"), scenes.Box((2.0, 0.0), (0.03, 0.5), 1.8, "metal", kind="board"), 3.0),
    ],
    ids=["box-on-the-carpet", "board-before-a-wall"],
)
def test_low_contrast_obstacles_hide_in_rgb_but_not_in_depth(low, usual, wall_x):
    rgb_low, depth_low = contrast([low], wall_x)
    rgb_usual, _ = contrast([usual], wall_x)
    assert rgb_low < 20.0 and rgb_usual > 2.0 * rgb_low  # out of 255: the low-contrast one barely changes the image
    assert depth_low > 0.5  # while depth sees it as clearly as any


def test_a_table_top_at_camera_height_is_a_thin_band_on_thin_legs():
    top, legs = domains.table(1.8, 0.0, 0.0, (0.5, 0.35), CAMERA.height_m, "wood")
    assert top[0].z_base < CAMERA.height_m <= top[0].z_base + top[0].height and all(leg.radius <= 0.02 for leg in legs)
    rgb0, depth0 = render()
    rgb1, depth1 = render(top + legs)
    covered = np.abs(depth1 - depth0) > 0.2
    columns = covered.any(axis=0)
    # seen edge-on, the top covers a few rows across its width; the legs are a few pixels wide
    top_rows = np.flatnonzero(covered[:, columns].mean(axis=1) > 0.5)
    assert 1 <= len(top_rows) <= 4 and abs(top_rows.mean() - CAMERA.image_size[1] / 2) < 3
    assert covered.sum() < 0.03 * covered.size  # a table in the middle of the view covers almost nothing
    assert np.median(depth1[covered]) == pytest.approx(1.8 - 0.35, abs=0.3)

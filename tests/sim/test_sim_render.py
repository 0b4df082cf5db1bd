"""Rendering: metric depth, the pinhole's horizontal field of view, the fisheye remap. Needs a GL context: a
machine without one fails these tests (it does not skip them)."""

import math

import numpy as np
import pytest

from dcling_jax.sim import domains, mjcf, scenes
from dcling_jax.sim.robot import World, fisheye_maps

MATS = domains.office_materials(np.random.default_rng(0))


def _wall_scene(camera, distance, pillars=()):
    wall = scenes.Box((distance + 0.1, 0.0), (0.1, 40.0), 25.0, "office_wall")
    return scenes.Scene("wall", (-1.0, -40.0, distance + 1.0, 40.0), camera, MATS, "carpet", boxes=(wall,), cylinders=tuple(pillars))


@pytest.mark.parametrize("kind,hfov", [("pinhole", 110.0), ("fisheye", 125.0)])
def test_depth_of_a_wall_is_its_distance_in_every_pixel_facing_it(kind, hfov):
    camera = scenes.CameraSpec(kind, hfov, 0.5, (64, 48))
    world = World(_wall_scene(camera, 3.7))
    world.set_state((0.0, 0.0, 0.0), 0.0)
    rgb, depth = world.render()
    world.close()
    assert rgb.shape == (48, 64, 3) and rgb.dtype == np.uint8 and depth.dtype == np.float32
    # the wall is tall and wide: every pixel at or above the horizon row faces it
    valid = depth[: 48 // 2] > 0
    assert valid.mean() > 0.8
    assert np.max(np.abs(depth[: 48 // 2][valid] - 3.7)) < 0.01
    assert rgb[: 48 // 2].mean() > 20  # the wall is lit, not black


def test_pinhole_horizontal_field_of_view_is_as_asked():
    """Pillars at +-30 and +-50 degrees in front of a far wall appear at the columns the asked fov predicts."""
    w, h, hfov = 96, 48, 110.0
    camera = scenes.CameraSpec("pinhole", hfov, 0.5, (w, h))
    d = 2.0
    angles = (-50.0, -30.0, 30.0, 50.0)
    pillars = tuple(scenes.Cylinder((d, d * math.tan(math.radians(a))), 0.02, 3.0, "metal") for a in angles)
    world = World(_wall_scene(camera, 6.0, pillars))
    world.set_state((0.0, 0.0, 0.0), 0.0)
    _, depth = world.render()
    world.close()
    row = depth[h // 2 - 4]
    fx = (w / 2) / math.tan(math.radians(hfov / 2))
    for a in angles:
        # image x grows to the robot's right, i.e. towards negative y (negative angle)
        expected = w / 2 - fx * math.tan(math.radians(a))
        lo, hi = int(expected) - 3, int(expected) + 4
        near = np.flatnonzero(row[lo:hi] < 4.0) + lo
        assert len(near) > 0, f"no pillar near column {expected:.1f} for {a} degrees"
        assert abs(near.mean() + 0.5 - expected) < 1.0


def test_fisheye_remap_is_equidistant_on_a_known_pattern():
    """A pinhole image whose pixels hold the x and y components of their unit ray, remapped, holds
    sin(theta) * (u, v) / r at fisheye offset (u, v), radius r, with theta = r / f."""
    import cv2

    camera = scenes.CameraSpec("fisheye", 125.0, 0.4, (64, 64))  # square: the corners lie outside the image circle
    rw, rh, rfov = mjcf.render_resolution(camera)
    f_pin = (rw / 2) / math.tan(math.radians(rfov / 2))
    u, v = np.meshgrid(np.arange(rw) + 0.5 - rw / 2, np.arange(rh) + 0.5 - rh / 2)
    norm = np.sqrt(u**2 + v**2 + f_pin**2)
    pattern = np.stack([u / norm, v / norm, np.zeros_like(u)], axis=-1).astype(np.float32)
    fish = cv2.remap(pattern, *fisheye_maps(camera), interpolation=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=(-9, -9, -9))
    w, h = camera.image_size
    fu, fv = np.meshgrid(np.arange(w) + 0.5 - w / 2, np.arange(h) + 0.5 - h / 2)
    r = np.hypot(fu, fv)
    theta = r / ((w / 2) / math.radians(camera.hfov_deg / 2))
    expected = np.stack([np.sin(theta) * fu / r, np.sin(theta) * fv / r], axis=-1)
    inside = theta < math.radians(70.0)  # beyond, the pinhole's tan stretches and interpolation blurs
    assert inside.mean() > 0.7
    assert np.max(np.abs(fish[..., :2][inside] - expected[inside])) < 0.005
    outside = theta > math.radians(mjcf.FISHEYE_MAX_THETA_DEG) + 0.02
    assert outside.any() and np.all(fish[outside] == -9)  # outside the image circle: no pixel
    # the left and right edges of the image are at half the field of view
    assert abs(theta[h // 2, 0] - math.radians(125.0 / 2)) < 0.02


def test_fisheye_sees_a_marker_at_its_equidistant_radius():
    camera = scenes.CameraSpec("fisheye", 125.0, 0.5, (96, 72))
    angle = 45.0
    d = 2.0
    marker = scenes.Cylinder((d, -d * math.tan(math.radians(angle))), 0.06, 3.0, "metal")
    world = World(_wall_scene(camera, 6.0, (marker,)))
    world.set_state((0.0, 0.0, 0.0), 0.0)
    _, depth = world.render()
    world.close()
    row = depth[72 // 2]
    cols = np.flatnonzero((row > 0) & (row < 4.0))
    f_fish = (96 / 2) / math.radians(125.0 / 2)
    assert len(cols) > 0
    assert abs(cols.mean() + 0.5 - (48 + f_fish * math.radians(angle))) < 1.5


def test_without_a_gl_backend_rendering_raises_a_clear_error():
    """Rendering never degrades silently: with GL disabled, making a frame raises and says what to install."""
    import subprocess
    import sys

    code = (
        "import numpy as np\n"
        "from dcling_jax.sim import scenarios\n"
        "from dcling_jax.sim.robot import World\n"
        "scene = scenarios.make_scenario_scene('single_obstacle', 0).with_image_size((32, 24))\n"
        "World(scene).render()\n"
    )
    env = {**__import__("os").environ, "MUJOCO_GL": "disable"}
    result = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120)
    assert result.returncode != 0
    assert "could not create an offscreen GL context" in result.stderr and "libegl1" in result.stderr

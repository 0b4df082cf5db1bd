"""The MuJoCo model of a scene (`to_mjcf`) and the render settings of its camera."""

from __future__ import annotations

import math

import numpy as np

from dcling_jax.sim.scenes import (
    CLEARANCE_RANGE_M,
    DEPTH_FAR_M,
    DEPTH_NEAR_M,
    ROBOT_GEOM_GROUP,
    ROBOT_RADIUS_M,
    CameraSpec,
    Scene,
)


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

"""The robot in a MuJoCo scene: a kinematic differential-drive base, its camera, collision and clearance queries.

Units: metres, seconds, radians. A pose is (x, y, yaw) in the world; the robot frame has x forward, y left.
Frames: `rgb` uint8 (H, W, 3); `depth_m` float32 (H, W), metric planar depth (distance along the optical axis),
DEPTH_FAR_M where nothing is in range. A fisheye camera is equidistant (r = f * theta, f = (W / 2) / (hfov / 2))
and is made by remapping a wide pinhole render with OpenCV; its depth is still planar along the optical axis;
pixels outside its image circle (FISHEYE_MAX_THETA_DEG) are black with depth 0 (no reading).

Limits are the paper's robot: 0.45 m/s forward (no reversing) and 1.0 rad/s. `follow_waypoint` turns a waypoint
in the robot frame into (v, w) like the reference deployment's PD controller, at the control period `dt`.
"""

from __future__ import annotations

import atexit
import math
from dataclasses import dataclass

import mujoco  # the package's __init__ has chosen the GL backend by now
import numpy as np

from dcling_jax.sim.mjcf import FISHEYE_MAX_THETA_DEG, render_resolution, to_mjcf
from dcling_jax.sim.scenes import CLEARANCE_RANGE_M, DEPTH_FAR_M, ROBOT_GEOM_GROUP, CameraSpec, Scene

MAX_V = 0.45
MAX_W = 1.0


def follow_waypoint(waypoint, dt: float) -> tuple[float, float]:
    """(v, w) that drive towards a waypoint (x forward, y left, metres) within one control period `dt`."""
    dx, dy = float(waypoint[0]), float(waypoint[1])
    if abs(dx) < 1e-3 and abs(dy) < 1e-3:
        return 0.0, 0.0
    if dx <= 1e-3:
        return 0.0, math.copysign(MAX_W, dy)
    v = float(np.clip(dx / dt, 0.0, MAX_V))
    w = float(np.clip(math.atan(dy / dx) / dt, -MAX_W, MAX_W))
    return v, w


def integrate(pose, v: float, w: float, dt: float) -> np.ndarray:
    """The unicycle pose after driving (v, w) for dt seconds (exact arc)."""
    x, y, yaw = (float(p) for p in pose)
    v = float(np.clip(v, 0.0, MAX_V))
    w = float(np.clip(w, -MAX_W, MAX_W))
    if abs(w) < 1e-9:
        return np.array([x + v * dt * math.cos(yaw), y + v * dt * math.sin(yaw), yaw])
    yaw1 = yaw + w * dt
    r = v / w
    return np.array([x + r * (math.sin(yaw1) - math.sin(yaw)), y - r * (math.cos(yaw1) - math.cos(yaw)), wrap_angle(yaw1)])


def wrap_angle(a):
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def to_robot_frame(pose, xy) -> np.ndarray:
    """World points (..., 2) in the frame of a robot at pose: x forward, y left."""
    d = np.asarray(xy, dtype=np.float64) - np.asarray(pose[:2], dtype=np.float64)
    c, s = math.cos(pose[2]), math.sin(pose[2])
    return np.stack([d[..., 0] * c + d[..., 1] * s, -d[..., 0] * s + d[..., 1] * c], axis=-1)


_GL_CONTEXT = None


def _gl_context():
    """One offscreen GL context per process (EGL or OSMesa, from MUJOCO_GL); raises if none can be made."""
    global _GL_CONTEXT
    if _GL_CONTEXT is None:
        backend = getattr(getattr(mujoco, "GLContext", None), "__module__", "") or ""
        if not backend.startswith(("mujoco.egl", "mujoco.osmesa")):
            raise RuntimeError(
                "could not create an offscreen GL context for MuJoCo rendering: mujoco's GL backend is "
                f"{backend or 'disabled'!r}, not EGL or OSMesa. Set MUJOCO_GL=egl (or osmesa) in the environment, or "
                "import dcling_jax.sim before mujoco; install the GL libraries (Debian: libegl1 libegl-mesa0 "
                "libgl1-mesa-dri libgbm1 libopengl0, or libosmesa6 for OSMesa)"
            )
        try:
            ctx = mujoco.GLContext(64, 64)
        except Exception as err:  # the backends raise various types
            raise RuntimeError(
                "could not create an offscreen GL context for MuJoCo rendering; install the GL libraries "
                "(Debian: libegl1 libegl-mesa0 libgl1-mesa-dri libgbm1 libopengl0, or libosmesa6 with "
                f"MUJOCO_GL=osmesa): {err}"
            ) from err
        ctx.make_current()
        _GL_CONTEXT = ctx
        atexit.register(ctx.free)
    _GL_CONTEXT.make_current()
    return _GL_CONTEXT


def fisheye_maps(camera: CameraSpec) -> tuple[np.ndarray, np.ndarray]:
    """cv2.remap maps (float32 (H, W) each) from the wide pinhole render to the equidistant fisheye image."""
    w, h = camera.image_size
    rw, rh, rfov = render_resolution(camera)
    f_fish = (w / 2.0) / math.radians(camera.hfov_deg / 2.0)
    f_pin = (rw / 2.0) / math.tan(math.radians(rfov / 2.0))
    u, v = np.meshgrid(np.arange(w) + 0.5 - w / 2.0, np.arange(h) + 0.5 - h / 2.0)
    r = np.hypot(u, v)
    theta = r / f_fish
    inside = theta <= math.radians(FISHEYE_MAX_THETA_DEG)
    scale = np.where(r > 0, f_pin * np.tan(np.minimum(theta, 1.5)) / np.maximum(r, 1e-12), f_pin / f_fish)
    map_x = np.where(inside, u * scale + rw / 2.0 - 0.5, -1e4).astype(np.float32)
    map_y = np.where(inside, v * scale + rh / 2.0 - 0.5, -1e4).astype(np.float32)
    return map_x, map_y


class World:
    """A compiled scene with the robot in it: pose, people at time t, rendering, collision and clearance."""

    def __init__(self, scene: Scene):
        self.scene = scene
        self.model = mujoco.MjModel.from_xml_string(to_mjcf(scene))
        self.data = mujoco.MjData(self.model)
        self.robot_geom = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_GEOM, "robot")
        self.camera_id = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_CAMERA, "eye")
        self.pose = np.zeros(3)
        self.time = 0.0
        self._renderer = None

    # --- state -------------------------------------------------------------------------------------------
    def set_state(self, pose, time: float | None = None) -> None:
        self.pose = np.array([pose[0], pose[1], wrap_angle(pose[2])], dtype=np.float64)
        if time is not None:
            self.time = float(time)
            for i, person in enumerate(self.scene.people):
                self.data.mocap_pos[i, :2] = person.position(self.time)
        self.data.qpos[:3] = self.pose
        mujoco.mj_forward(self.model, self.data)

    def people_positions(self, t: float | None = None) -> np.ndarray:
        t = self.time if t is None else t
        return np.array([p.position(t) for p in self.scene.people]).reshape(-1, 2)

    # --- geometry ----------------------------------------------------------------------------------------
    def contacts(self) -> list[tuple[str, float]]:
        """(other geom name, signed distance in metres) for every object within CLEARANCE_RANGE_M of the robot."""
        geoms, dists = self._robot_contacts()
        return [(self.model.geom(g).name, float(d)) for g, d in zip(geoms, dists)]

    def _robot_contacts(self) -> tuple[np.ndarray, np.ndarray]:
        n = self.data.ncon
        if n == 0:
            return np.zeros(0, np.int64), np.zeros(0)
        pairs = self.data.contact.geom[:n]
        dist = self.data.contact.dist[:n]
        mine = ((pairs[:, 0] == self.robot_geom) | (pairs[:, 1] == self.robot_geom)) & (dist <= CLEARANCE_RANGE_M)
        # the broad phase also passes pairs just beyond the range; those are dropped
        other = np.where(pairs[:, 0] == self.robot_geom, pairs[:, 1], pairs[:, 0])
        return other[mine], dist[mine]

    def clearance(self) -> float:
        """Distance (metres) from the robot's body to the nearest object, capped at CLEARANCE_RANGE_M;
        negative when they overlap."""
        _, dists = self._robot_contacts()
        return float(dists.min()) if len(dists) else CLEARANCE_RANGE_M

    def colliding(self) -> list[str]:
        """Names of the geoms the robot's body overlaps."""
        return [name for name, d in self.contacts() if d < 0.0]

    # --- camera ------------------------------------------------------------------------------------------
    def render(self) -> tuple[np.ndarray, np.ndarray]:
        """(rgb uint8 (H, W, 3), depth_m float32 (H, W)) from the robot's camera at the current state."""
        if self._renderer is None:
            self._renderer = _Renderer(self.model, self.scene.camera, self.camera_id)
        return self._renderer.render(self.data)

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None


class _Renderer:
    """One pass of mjr_render, then RGB and depth read back together; depth converted to metres."""

    def __init__(self, model: mujoco.MjModel, camera: CameraSpec, camera_id: int):
        _gl_context()
        self.model = model
        self.camera = camera
        self.width, self.height, _ = render_resolution(camera)
        self.scene = mujoco.MjvScene(model, maxgeom=max(100, 4 * model.ngeom))
        self.option = mujoco.MjvOption()
        self.option.geomgroup[ROBOT_GEOM_GROUP] = 0
        self.cam = mujoco.MjvCamera()
        self.cam.type = mujoco.mjtCamera.mjCAMERA_FIXED
        self.cam.fixedcamid = camera_id
        self.context = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_50)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self.context)
        self.context.readDepthMap = mujoco.mjtDepthMap.mjDEPTH_ZEROFAR
        self.rect = mujoco.MjrRect(0, 0, self.width, self.height)
        self.rgb = np.empty((self.height, self.width, 3), np.uint8)
        self.zbuf = np.empty((self.height, self.width), np.float32)
        extent = model.stat.extent
        near, far = model.vis.map.znear * extent, model.vis.map.zfar * extent
        self.near, self.far = float(near), float(far)
        self.maps = fisheye_maps(camera) if camera.kind == "fisheye" else None

    def render(self, data: mujoco.MjData) -> tuple[np.ndarray, np.ndarray]:
        _gl_context()
        mujoco.mjv_updateScene(self.model, data, self.option, None, self.cam, mujoco.mjtCatBit.mjCAT_ALL, self.scene)
        mujoco.mjr_render(self.rect, self.scene, self.context)
        mujoco.mjr_readPixels(self.rgb, self.zbuf, self.rect, self.context)
        rgb = np.flipud(self.rgb)
        depth = self._metric(np.flipud(self.zbuf))
        if self.maps is not None:
            import cv2

            rgb = cv2.remap(rgb, *self.maps, interpolation=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
            depth = cv2.remap(depth, *self.maps, interpolation=cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        return np.ascontiguousarray(rgb), np.ascontiguousarray(depth)

    def _metric(self, z: np.ndarray) -> np.ndarray:
        """Reversed-Z depth buffer value -> planar depth in metres (MuJoCo's projection with its near/far)."""
        near, far = self.near, self.far
        # In reversed Z the buffer holds near * (far - d) / (d * (far - near)) solved for the view depth d.
        z64 = z.astype(np.float64)
        depth = (far * near) / (near + z64 * (far - near))
        return np.minimum(depth, DEPTH_FAR_M).astype(np.float32)

    def close(self) -> None:
        self.context.free()


@dataclass
class Frame:
    """One camera frame with the pose it was taken at: rgb uint8 (H, W, 3), depth_m float32 (H, W), pose (3,)."""

    rgb: np.ndarray
    depth_m: np.ndarray
    pose: np.ndarray

"""ROS 1 / ROS 2 bags -> one trajectory of the dataset format, with the pure-Python `rosbags` package.

Topics: an image topic (`sensor_msgs/Image` rgb8/bgr8/rgba8/bgra8/mono8, or `sensor_msgs/CompressedImage` jpeg/png),
an odometry topic (`nav_msgs/Odometry`: x, y of pose.pose.position, yaw from its quaternion) and optionally a depth
topic (`sensor_msgs/Image` 16UC1 millimetres or 32FC1 metres, or a 16-bit PNG `CompressedImage`).
Sampling follows the public `process_bags`: messages are read in log-time order keeping the latest of each
topic; once 1/rate_hz seconds have passed since the last kept sample (the bag's first message at the start)
and every topic has a message, the latest messages form a sample.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

from dcling_jax.data.format import DatasetError, is_trajectory_folder, write_trajectory
from dcling_jax.errors import atomic_directory, check_output

_CHANNELS = {"rgb8": 3, "bgr8": 3, "rgba8": 4, "bgra8": 4, "mono8": 1, "16UC1": 1, "mono16": 1, "32FC1": 1}
_DTYPES = {"16UC1": np.uint16, "mono16": np.uint16, "32FC1": np.float32}


def _raw_image(msg) -> np.ndarray:
    encoding = msg.encoding
    if encoding not in _CHANNELS:
        raise ValueError(f"image encoding {encoding!r} is not supported; use one of {sorted(_CHANNELS)}")
    dtype = np.dtype(_DTYPES.get(encoding, np.uint8)).newbyteorder(">" if msg.is_bigendian else "<")
    rows = np.frombuffer(bytes(msg.data), dtype=np.uint8).reshape(msg.height, msg.step)
    pixels = rows[:, : msg.width * _CHANNELS[encoding] * dtype.itemsize].copy().view(dtype)
    return pixels.reshape(msg.height, msg.width, _CHANNELS[encoding]).astype(dtype.newbyteorder("="))


def decode_rgb(msg) -> np.ndarray:
    """An Image or CompressedImage message -> uint8 (H, W, 3) RGB."""
    if hasattr(msg, "format"):
        image = cv2.imdecode(np.frombuffer(bytes(msg.data), np.uint8), cv2.IMREAD_COLOR)
        if image is None:
            raise ValueError(f"could not decode a compressed image of format {msg.format!r}")
        return cv2.cvtColor(image, cv2.COLOR_BGR2RGB)
    image = _raw_image(msg)
    conversions = {"bgr8": cv2.COLOR_BGR2RGB, "rgba8": cv2.COLOR_RGBA2RGB, "bgra8": cv2.COLOR_BGRA2RGB, "mono8": cv2.COLOR_GRAY2RGB}
    if msg.encoding == "rgb8":
        return image
    if msg.encoding not in conversions:
        raise ValueError(f"image encoding {msg.encoding!r} is not a colour image")
    return cv2.cvtColor(image, conversions[msg.encoding])


def decode_depth_m(msg) -> np.ndarray:
    """A depth Image (16UC1 mm, 32FC1 m) or 16-bit PNG CompressedImage (mm) -> float32 (H, W) metres, 0 = none."""
    if hasattr(msg, "format"):
        depth = cv2.imdecode(np.frombuffer(bytes(msg.data), np.uint8), cv2.IMREAD_UNCHANGED)
        if depth is None or depth.dtype != np.uint16:
            raise ValueError(f"compressed depth must be a 16-bit PNG in millimetres, got format {msg.format!r}")
        return depth.astype(np.float32) / 1000.0
    depth = _raw_image(msg)[..., 0]
    if msg.encoding == "32FC1":
        return np.nan_to_num(depth, nan=0.0, posinf=0.0, neginf=0.0)
    if msg.encoding in ("16UC1", "mono16"):
        return depth.astype(np.float32) / 1000.0
    raise ValueError(f"depth encoding {msg.encoding!r} is not supported; use 16UC1 (mm) or 32FC1 (m)")


def odometry_xy_yaw(msg) -> tuple[float, float, float]:
    """nav_msgs/Odometry -> (x, y, yaw) in metres and radians."""
    p, q = msg.pose.pose.position, msg.pose.pose.orientation
    yaw = np.arctan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))
    return float(p.x), float(p.y), float(yaw)


def import_bag(bag: str | Path, out_folder: str | Path, image_topic: str, odom_topic: str, depth_topic: str | None = None,
               rate_hz: float = 4.0, name: str | None = None, progress: bool = True, force: bool = False) -> Path:
    """Read `bag` (a ROS 1 .bag file or a ROS 2 bag folder) and write it as trajectory `name` (default: the bag's
    name) under `out_folder`. Returns the trajectory folder.

    An existing trajectory folder of that name is refused (UserError) unless `force`, and even then replaced only
    when it holds just what `write_trajectory` writes. The new trajectory is written beside it and swapped in
    whole (`atomic_directory`): no frame of the old one stays beside the new, and a failed write keeps the old."""
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    bag = Path(bag)
    traj_dir = Path(out_folder) / (name or bag.stem)
    check_output(traj_dir, force, what="trajectory folder", ours=is_trajectory_folder)  # before the long read
    topics = [image_topic, odom_topic] + ([depth_topic] if depth_topic else [])
    latest: dict[str, object] = {}
    frames, poses, depths = [], [], []
    with AnyReader([bag], default_typestore=get_typestore(Stores.ROS2_HUMBLE)) as reader:
        connections = [c for c in reader.connections if c.topic in topics]
        absent = sorted(set(topics) - {c.topic for c in connections})
        if absent:
            raise DatasetError(bag, f"no topics {absent}; the bag has {sorted({c.topic for c in reader.connections})}")
        last_sample_ns = None
        for connection, timestamp, raw in tqdm(reader.messages(connections=connections), desc=bag.name, unit="msg", disable=not progress):
            latest[connection.topic] = reader.deserialize(raw, connection.msgtype)
            if last_sample_ns is None:
                last_sample_ns = timestamp
            if timestamp - last_sample_ns >= 1e9 / rate_hz and len(latest) == len(topics):
                frames.append(decode_rgb(latest[image_topic]))
                poses.append(odometry_xy_yaw(latest[odom_topic]))
                if depth_topic:
                    depths.append(decode_depth_m(latest[depth_topic]))
                last_sample_ns = timestamp
    if not frames:
        raise DatasetError(bag, f"no samples at {rate_hz} Hz; the bag is too short or a topic never publishes")
    poses = np.array(poses)
    replace = check_output(traj_dir, force, what="trajectory folder", ours=is_trajectory_folder)  # again: the read took a while
    with atomic_directory(traj_dir, replace) as new:
        write_trajectory(new.parent, new.name, np.stack(frames), poses[:, :2], poses[:, 2],
                         np.stack(depths) if depth_topic else None, f"rosbag {depth_topic}" if depth_topic else "")
    return traj_dir

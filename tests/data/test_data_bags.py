"""import-bag on ROS 1 and ROS 2 bags that the test writes itself with rosbags."""

import cv2
import numpy as np
import pytest
from rosbags.typesys import Stores, get_typestore

from dcling_jax.cli import main
from dcling_jax.data import format as fmt
from dcling_jax.data.synthetic import decode_frame_id, frame_colours

TICKS = 30  # 10 Hz for 3 s; image at k/10 s, odometry 10 ms later, depth 20 ms later


def messages(ts, ros1, compressed):
    t = ts.types
    stamp = lambda ns: t["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9)
    header = lambda ns: t["std_msgs/msg/Header"](**({"seq": 0} if ros1 else {}), stamp=stamp(ns), frame_id="base")
    v3 = lambda x=0.0, y=0.0, z=0.0: t["geometry_msgs/msg/Vector3"](x=x, y=y, z=z)
    for k in range(TICKS):
        ns = k * 10**8
        rgb = frame_colours(0, TICKS, 12, 16)[k]
        if compressed:
            image = t["sensor_msgs/msg/CompressedImage"](header=header(ns), format="jpeg",
                                                         data=np.frombuffer(cv2.imencode(".jpg", rgb[..., ::-1])[1].tobytes(), np.uint8))
        else:
            image = t["sensor_msgs/msg/Image"](header=header(ns), height=12, width=16, encoding="rgb8", is_bigendian=0, step=48,
                                               data=rgb.reshape(-1).copy())
        yield "/camera", image, ns
        yaw = 0.05 * k
        pose = t["geometry_msgs/msg/Pose"](position=t["geometry_msgs/msg/Point"](x=0.1 * k, y=-0.2 * k, z=0.0),
                                           orientation=t["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=np.sin(yaw / 2), w=np.cos(yaw / 2)))
        odom = t["nav_msgs/msg/Odometry"](
            header=header(ns), child_frame_id="base",
            pose=t["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=np.zeros(36)),
            twist=t["geometry_msgs/msg/TwistWithCovariance"](twist=t["geometry_msgs/msg/Twist"](linear=v3(), angular=v3()), covariance=np.zeros(36)))
        yield "/odom", odom, ns + 10**7
        depth_mm = np.full((12, 16), 1000 + 10 * k, np.uint16)
        depth = t["sensor_msgs/msg/Image"](header=header(ns), height=12, width=16, encoding="16UC1", is_bigendian=0, step=32,
                                           data=depth_mm.view(np.uint8).reshape(-1).copy())
        yield "/depth", depth, ns + 2 * 10**7


def write_bag(path, ros1, compressed):
    if ros1:
        from rosbags.rosbag1 import Writer

        ts, writer = get_typestore(Stores.ROS1_NOETIC), Writer(path)
    else:
        from rosbags.rosbag2 import StoragePlugin, Writer

        ts, writer = get_typestore(Stores.ROS2_HUMBLE), Writer(path, version=9, storage_plugin=StoragePlugin.SQLITE3)
    serialize = ts.serialize_ros1 if ros1 else ts.serialize_cdr
    connections = {}
    with writer:
        for topic, msg, ns in messages(ts, ros1, compressed):
            if topic not in connections:
                connections[topic] = writer.add_connection(topic, msg.__msgtype__, typestore=ts)
            writer.write(connections[topic], ns, serialize(msg, msg.__msgtype__))


@pytest.mark.parametrize("ros1,compressed", [(True, True), (False, False), (False, True)])
def test_import_bag_samples_at_rate_with_latest_messages(tmp_path, ros1, compressed):
    bag = tmp_path / ("run.bag" if ros1 else "run")
    write_bag(bag, ros1, compressed)
    assert main(["data", "import-bag", str(bag), str(tmp_path / "out"), "--image-topic", "/camera", "--odom-topic", "/odom",
                 "--depth-topic", "/depth", "--rate", "4"]) == 0
    traj = tmp_path / "out" / "run"
    # a sample is due once 0.25 s have passed since the last one: at images 3, 6, ..., 27, when odometry and
    # depth still hold the previous tick
    image_ticks = list(range(3, TICKS, 3))
    positions, yaw = fmt.read_traj_data(traj)
    np.testing.assert_allclose(positions, [[0.1 * (k - 1), -0.2 * (k - 1)] for k in image_ticks], atol=1e-9)
    np.testing.assert_allclose(yaw, [0.05 * (k - 1) for k in image_ticks], atol=1e-9)
    frames = [np.asarray(cv2.imread(str(fmt.frame_path(traj, i)))[..., ::-1]) for i in range(len(image_ticks))]
    assert [decode_frame_id(f)[1] for f in frames] == image_ticks
    assert [int(fmt.read_depth_png(fmt.depth_path(traj, i))[0, 0]) for i in range(len(image_ticks))] == [1000 + 10 * (k - 1) for k in image_ticks]
    assert fmt.validate_dataset(tmp_path / "out", require_depth=True, progress=False) == []


def test_missing_topic_is_named(tmp_path):
    write_bag(tmp_path / "run", ros1=False, compressed=True)
    from dcling_jax.data.bags import import_bag

    with pytest.raises(ValueError, match=r"no topics \['/imu'\]"):
        import_bag(tmp_path / "run", tmp_path / "out", "/camera", "/imu")


def test_import_bag_refuses_an_existing_trajectory_unless_forced_and_then_leaves_no_stale_frame(tmp_path, capsys):
    write_bag(tmp_path / "run", ros1=False, compressed=True)
    traj = tmp_path / "out" / "run"
    fmt.write_trajectory(tmp_path / "out", "run", np.zeros((40, 8, 8, 3), np.uint8), np.zeros((40, 2)), np.zeros(40))
    before = {p.name: p.read_bytes() for p in traj.iterdir()}
    command = ["data", "import-bag", str(tmp_path / "run"), str(tmp_path / "out"), "--image-topic", "/camera", "--odom-topic", "/odom"]
    assert main(command) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("dcling data import-bag: ") and "out/run already exists" in err
    assert {p.name: p.read_bytes() for p in traj.iterdir()} == before
    assert main(command + ["--force"]) == 0
    assert fmt.validate_dataset(tmp_path / "out", progress=False) == []  # 9 samples: frames 9..39 of the old one are gone
    assert len(fmt.read_traj_data(traj)[0]) == 9 and not (traj / "39.jpg").exists()


def test_import_bag_never_replaces_a_folder_it_did_not_write(tmp_path, capsys):
    write_bag(tmp_path / "run", ros1=False, compressed=True)
    (tmp_path / "out" / "run").mkdir(parents=True)
    (tmp_path / "out" / "run" / "notes.txt").write_text("mine")
    assert main(["data", "import-bag", str(tmp_path / "run"), str(tmp_path / "out"), "--image-topic", "/camera", "--odom-topic", "/odom", "--force"]) == 2
    assert "is not a trajectory folder as dcling-jax writes it" in capsys.readouterr().err
    assert [p.name for p in (tmp_path / "out" / "run").iterdir()] == ["notes.txt"]

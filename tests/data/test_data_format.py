"""Dataset format: write/read round trip, splits, and one broken trajectory of each kind in the validator."""

import pickle
import shutil

import cv2
import numpy as np
import pytest

from dcling_jax.cli import main
from dcling_jax.data import format as fmt
from dcling_jax.data.synthetic import write_synthetic_dataset


@pytest.fixture(scope="module")
def clean(tmp_path_factory):
    return write_synthetic_dataset(tmp_path_factory.mktemp("clean"))


@pytest.fixture
def dataset(clean, tmp_path):
    data, splits = clean
    shutil.copytree(data.parent, tmp_path, dirs_exist_ok=True)
    return tmp_path / "data", tmp_path / "splits" / "train"


def rewrite_traj_data(traj, change):
    with open(traj / fmt.TRAJ_DATA, "rb") as f:
        data = pickle.load(f)
    change(data)
    with open(traj / fmt.TRAJ_DATA, "wb") as f:
        pickle.dump(data, f)


def add_nan(d):
    d["position"][4, 1] = np.nan


def add_jump(d):
    d["position"][12:] += 5.0


def add_position(d):
    d["position"] = np.concatenate([d["position"], d["position"][-1:]])
    d["yaw"] = np.concatenate([d["yaw"], d["yaw"][-1:]])


BREAKAGES = {
    "missing frame": (lambda t: (t / "5.jpg").unlink(), ["straight: 39 frames (*.jpg) but 40 positions", "straight: missing frames 5 (1 of 40)"]),
    "unreadable frame": (lambda t: (t / "7.jpg").write_bytes(b"not a jpeg"), ["straight/7.jpg: unreadable frame"]),
    "length mismatch": (lambda t: rewrite_traj_data(t, add_position), ["straight: 40 frames (*.jpg) but 41 positions", "missing frames 40 (1 of 41)"]),
    "nan odometry": (lambda t: rewrite_traj_data(t, add_nan), ["straight/traj_data.pkl: NaN or infinite odometry at frames 4 (1 of 40)"]),
    "odometry jump": (lambda t: rewrite_traj_data(t, add_jump), ["straight/traj_data.pkl: odometry jumps more than 2.5 m at frames 12 (1 of 40)"]),
    "missing traj_data": (lambda t: (t / fmt.TRAJ_DATA).unlink(), ["straight/traj_data.pkl: missing"]),
    "corrupt traj_data": (lambda t: (t / fmt.TRAJ_DATA).write_bytes(b"\x80garbage"), ["straight/traj_data.pkl: unreadable"]),
    "missing depth": (lambda t: (t / "depth" / "3.png").unlink(), ["straight/depth: missing depth for frames 3 (1 of 40)"]),
    "wrong-size depth": (lambda t: cv2.imwrite(str(t / "depth" / "8.png"), np.zeros((10, 10), np.uint16)), ["straight/depth/8.png: depth is 10x10 but frame 8.jpg is 160x120"]),
    "8-bit depth": (lambda t: cv2.imwrite(str(t / "depth" / "9.png"), np.zeros((120, 160), np.uint8)), ["straight/depth/9.png: depth must be 16-bit"]),
    "unreadable depth": (lambda t: (t / "depth" / "2.png").write_bytes(b"nope"), ["straight/depth/2.png: unreadable depth PNG"]),
    "missing depth.json": (lambda t: (t / fmt.DEPTH_META).unlink(), ["straight/depth.json: missing"]),
    "missing folder": (lambda t: shutil.rmtree(t), ["straight: listed in the split but its folder does not exist"]),
}


def test_clean_dataset_has_no_problems(dataset):
    data, split = dataset
    assert fmt.validate_dataset(data, split, require_depth=True, progress=False) == []
    assert fmt.validate_dataset(data, progress=False) == []


@pytest.mark.parametrize("kind", sorted(BREAKAGES))
def test_each_breakage_is_reported_with_trajectory_and_file(dataset, kind):
    data, split = dataset
    breakage, expected = BREAKAGES[kind]
    breakage(data / "straight")
    problems = fmt.validate_dataset(data, split, progress=False)
    report = fmt.format_report(data, problems, split)
    for text in expected:
        assert text in report, report
    assert all(p.trajectory == "straight" for p in problems), report
    with pytest.raises(fmt.InvalidDatasetError) as err:
        fmt.ensure_valid(data, split)
    assert str(err.value) == report


def test_empty_and_missing_split(dataset, tmp_path):
    data, _ = dataset
    fmt.write_split(tmp_path / "empty", [])
    assert "empty split" in str(fmt.validate_dataset(data, tmp_path / "empty", progress=False)[0])
    assert "traj_names.txt: missing" in str(fmt.validate_dataset(data, tmp_path / "none", progress=False)[0])


def test_require_depth_flags_trajectories_without_depth(tmp_path):
    data, split = write_synthetic_dataset(tmp_path, with_depth=False)
    problems = fmt.validate_dataset(data, split / "train", require_depth=True, progress=False)
    assert {p.trajectory for p in problems} == {"straight", "turn_left", "short"}
    assert fmt.validate_dataset(data, split / "train", progress=False) == []


def test_check_command_exit_code_and_report(dataset, capsys):
    data, split = dataset
    assert main(["data", "check", str(data), "--split", str(split)]) == 0
    (data / "turn_left" / "3.jpg").unlink()
    assert main(["data", "check", str(data), "--split", str(split)]) == 1
    assert "turn_left: missing frames 3" in capsys.readouterr().out


def test_write_read_round_trip(tmp_path):
    rng = np.random.default_rng(1)
    frames = rng.integers(0, 256, (3, 12, 16, 3), dtype=np.uint8)
    positions, yaw = rng.normal(size=(3, 2)), rng.normal(size=3)
    depth = np.array([1.2345, np.inf, -1.0])[:, None, None] * np.ones((3, 12, 16))
    traj = fmt.write_trajectory(tmp_path, "t0", frames, positions, yaw, depth, "unit test")
    got_positions, got_yaw = fmt.read_traj_data(traj)
    np.testing.assert_array_equal(got_positions, positions)
    np.testing.assert_array_equal(got_yaw, yaw)
    assert fmt.read_depth_meta(traj) == fmt.DepthMeta("unit test", "metric")
    assert [int(fmt.read_depth_png(fmt.depth_path(traj, i))[0, 0]) for i in range(3)] == [1234, 0, 0]
    with pytest.raises(ValueError, match="t1.*depth_m"):
        fmt.write_trajectory(tmp_path, "t1", frames, positions, yaw, depth[:, :5], "x")


def test_make_split_is_seeded_and_partitions(tmp_path, capsys):
    for i in range(10):
        fmt.write_trajectory(tmp_path / "d", f"traj_{i}", np.zeros((1, 4, 4, 3), np.uint8), np.zeros((1, 2)), np.zeros(1))
    train, test = fmt.make_split(tmp_path / "d", tmp_path / "a", 0.8, seed=3)
    assert (train, test) == fmt.make_split(tmp_path / "d", tmp_path / "b", 0.8, seed=3)
    assert len(train) == 8 and sorted(train + test) == [f"traj_{i}" for i in range(10)]
    assert fmt.read_split(tmp_path / "a" / "test") == test
    assert main(["data", "split", str(tmp_path / "d"), "--out", str(tmp_path / "s"), "--seed", "3"]) == 0
    assert fmt.read_split(tmp_path / "s" / "d" / "train") == train

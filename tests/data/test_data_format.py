"""Dataset format: write/read round trip, splits, and one broken trajectory of each kind in the validator."""

import hashlib
import os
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


def scale_by_1e30(d):
    d["position"] = d["position"] * 1e30


def add_position(d):
    d["position"] = np.concatenate([d["position"], d["position"][-1:]])
    d["yaw"] = np.concatenate([d["yaw"], d["yaw"][-1:]])


BREAKAGES = {
    "missing frame": (lambda t: (t / "5.jpg").unlink(), ["straight: 39 frames (*.jpg) but 40 positions", "straight: missing frames 5 (1 of 40)"]),
    "unreadable frame": (lambda t: (t / "7.jpg").write_bytes(b"not a jpeg"), ["straight/7.jpg: unreadable frame"]),
    "length mismatch": (lambda t: rewrite_traj_data(t, add_position), ["straight: 40 frames (*.jpg) but 41 positions", "missing frames 40 (1 of 41)"]),
    "nan odometry": (lambda t: rewrite_traj_data(t, add_nan), ["straight/traj_data.pkl: NaN or infinite odometry at frames 4 (1 of 40)"]),
    "odometry jump": (lambda t: rewrite_traj_data(t, add_jump), ["straight/traj_data.pkl: odometry jumps more than 2.5 m at frames 12 (1 of 40)"]),
    "scaled odometry": (lambda t: rewrite_traj_data(t, scale_by_1e30), ["straight/traj_data.pkl: median step between frames of 2.5e+29 m, implausible for a robot (at most 5 m); 'position' must be in metres"]),
    "string positions": (lambda t: rewrite_traj_data(t, lambda d: d.update(position=[["north", "east"]] * 40)), ["straight/traj_data.pkl: 'position' does not hold numbers"]),
    "string yaw": (lambda t: rewrite_traj_data(t, lambda d: d.update(yaw=["0.1 rad"] * 40)), ["straight/traj_data.pkl: 'yaw' does not hold numbers"]),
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


class Payload:
    """Pickles as a call that creates `marker` when unpickled by the standard unpickler."""

    def __init__(self, kind, marker):
        self.kind, self.marker = kind, str(marker)

    def __reduce__(self):
        if self.kind == "os.system":
            return os.system, (f"touch '{self.marker}'",)
        return exec, (f"open({self.marker!r}, 'w').close()",)


@pytest.mark.parametrize("kind,name", [("os.system", f"{os.system.__module__}.system"), ("exec", "builtins.exec")])
def test_a_traj_data_that_would_run_code_is_refused_and_never_runs(dataset, tmp_path, capsys, kind, name):
    data, split = dataset
    marker = tmp_path / "ran"
    with open(data / "straight" / fmt.TRAJ_DATA, "wb") as f:
        pickle.dump({"position": Payload(kind, marker), "yaw": np.zeros(40)}, f)
    assert main(["data", "check", str(data), "--split", str(split)]) == 1
    report = capsys.readouterr().out
    assert f"straight/traj_data.pkl: refused to unpickle: it refers to {name}" in report and ": OK" not in report
    with pytest.raises(fmt.DatasetError, match=f"straight/traj_data.pkl: refused to unpickle: it refers to {name}"):
        fmt.read_traj_data(data / "straight")
    assert not marker.exists()


def test_string_values_raise_a_dataset_error_naming_file_and_key(dataset):
    data, _ = dataset
    rewrite_traj_data(data / "straight", lambda d: d.update(position=[["north", "east"]] * 40))
    with pytest.raises(fmt.DatasetError, match=r"straight/traj_data.pkl: 'position' does not hold numbers"):
        fmt.read_traj_data(data / "straight")


@pytest.mark.parametrize("protocol", [2, 3, 4, 5])
@pytest.mark.parametrize("kind", ["arrays", "lists"])
def test_traj_data_of_public_datasets_still_loads(tmp_path, protocol, kind):
    positions, yaw = np.array([[0.0, 0.0], [0.2, 0.1], [0.4, 0.3]]), np.array([0.0, 0.1, 0.2])
    value = {"position": positions, "yaw": yaw[:, None]} if kind == "arrays" else {"position": positions.tolist(), "yaw": yaw.tolist()}
    (tmp_path / "t").mkdir()
    (tmp_path / "t" / fmt.TRAJ_DATA).write_bytes(pickle.dumps(value, protocol=protocol))
    got_positions, got_yaw = fmt.read_traj_data(tmp_path / "t")
    np.testing.assert_array_equal(got_positions, positions)
    np.testing.assert_array_equal(got_yaw, yaw)


def test_traj_data_pickled_by_numpy_1_still_loads(tmp_path):
    """Protocol 2 as numpy 1.x writes it (the public datasets): `numpy.core.multiarray._reconstruct`, `_codecs.encode`."""
    positions = np.array([[1.0, 2.0], [1.5, 2.5]])
    data = pickle.dumps({"position": positions, "yaw": np.zeros(2)}, protocol=2).replace(b"cnumpy._core.", b"cnumpy.core.")
    assert b"cnumpy.core.multiarray\n_reconstruct\n" in data and b"c_codecs\nencode\n" in data
    (tmp_path / "t").mkdir()
    (tmp_path / "t" / fmt.TRAJ_DATA).write_bytes(data)
    np.testing.assert_array_equal(fmt.read_traj_data(tmp_path / "t")[0], positions)


def test_a_simulator_like_trajectory_passes_the_step_bound(tmp_path):
    n = 30
    positions = np.stack([np.arange(n) * 0.15, np.zeros(n)], axis=1)  # the simulator's 0.15 m per frame
    traj = fmt.write_trajectory(tmp_path, "t", np.zeros((n, 4, 4, 3), np.uint8), positions, np.zeros(n))
    assert fmt.validate_trajectory(traj) == []
    traj = fmt.write_trajectory(tmp_path, "fast", np.zeros((n, 4, 4, 3), np.uint8), positions * 30, np.zeros(n))
    assert fmt.validate_trajectory(traj) == []  # 4.5 m per frame: fast, but not flagged


def tree_digest(root):
    """{relative path: sha256} of every file under root (folders as None)."""
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest() if p.is_file() else None for p in sorted(root.rglob("*"))}


def one_line_error(capsys, command):
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith(f"dcling {command}: "), err
    return err


@pytest.mark.parametrize("case", ["missing folder", "fraction 1.5", "no trajectories", "a file"])
def test_split_errors_are_one_line(tmp_path, capsys, case):
    folder = {"missing folder": tmp_path / "none", "no trajectories": tmp_path / "empty", "a file": tmp_path / "file"}.get(case, tmp_path / "d")
    (tmp_path / "empty").mkdir()
    (tmp_path / "file").write_text("x")
    fmt.write_trajectory(tmp_path / "d", "t0", np.zeros((1, 4, 4, 3), np.uint8), np.zeros((1, 2)), np.zeros(1))
    fraction = "1.5" if case == "fraction 1.5" else "0.8"
    assert main(["data", "split", str(folder), "--out", str(tmp_path / "s"), "-s", fraction]) == 2
    err = one_line_error(capsys, "data split")
    assert {"missing folder": "does not exist", "fraction 1.5": "(0, 1], got 1.5", "no trajectories": "no trajectory folders",
            "a file": "is not a folder"}[case] in err
    assert not (tmp_path / "s").exists()


def test_split_refuses_an_existing_split_unless_forced_and_never_replaces_other_files(tmp_path, capsys):
    for i in range(6):
        fmt.write_trajectory(tmp_path / "d", f"traj_{i}", np.zeros((1, 4, 4, 3), np.uint8), np.zeros((1, 2)), np.zeros(1))
    split = ["data", "split", str(tmp_path / "d"), "--out", str(tmp_path / "s")]
    assert main(split + ["--seed", "1"]) == 0
    before = tree_digest(tmp_path / "s")
    assert main(split + ["--seed", "2"]) == 2
    assert "s/d/train already exists; choose another path or pass --force" in one_line_error(capsys, "data split")
    assert tree_digest(tmp_path / "s") == before
    assert main(split + ["--seed", "2", "--force"]) == 0
    assert fmt.read_split(tmp_path / "s" / "d" / "train") == fmt.make_split(tmp_path / "d", tmp_path / "fresh", seed=2)[0]
    (tmp_path / "s" / "d" / "test" / "notes.txt").write_text("mine")
    before = tree_digest(tmp_path / "s")
    assert main(split + ["--seed", "3", "--force"]) == 2
    assert "s/d/test exists and is not a split folder as dcling-jax writes it" in one_line_error(capsys, "data split")
    assert tree_digest(tmp_path / "s") == before  # train/ passed the check but was not written either

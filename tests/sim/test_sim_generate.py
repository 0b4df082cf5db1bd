"""Generated datasets: they pass the dataset check, carry metric depth and a data config, and are reproducible."""

import hashlib
import pickle

import numpy as np
import pytest

from dcling_jax.cli import main as dcling
from dcling_jax.data.config import load_data_config
from dcling_jax.data.format import list_trajectories, read_depth_png, read_split, read_traj_data, validate_dataset
from dcling_jax.data.synthetic import write_synthetic_dataset
from dcling_jax.sim import generate
from dcling_jax.sim.generate import METRIC_WAYPOINT_SPACING_M, Drive, dataset_name, generate_dataset
from dcling_jax.sim.domains import DOMAINS

SIZE = (48, 36)


@pytest.mark.parametrize("domain", DOMAINS)
def test_every_domain_generates_a_valid_dataset_with_depth(domain, tmp_path):
    folder = generate_dataset(domain, 2, seed=3, out_dir=tmp_path, image_size=SIZE, progress=False)
    assert folder.name == dataset_name(domain)
    assert validate_dataset(folder, require_depth=True, progress=False) == []
    names = list_trajectories(folder)
    assert len(names) == 2
    assert sorted(read_split(tmp_path / "splits" / "train") + read_split(tmp_path / "splits" / "test")) == names
    positions, yaw = read_traj_data(folder / names[0])
    steps = np.linalg.norm(np.diff(positions, axis=0), axis=1)
    assert len(positions) >= 12 and steps.max() <= METRIC_WAYPOINT_SPACING_M + 1e-6
    depth_mm = read_depth_png(folder / names[0] / "depth" / "0.png")
    assert depth_mm.shape == (SIZE[1], SIZE[0]) and depth_mm.max() > 300  # metric millimetres, not a relative map
    config = load_data_config(tmp_path / "data_config.yaml")
    assert config.metric_waypoint_spacing == {folder.name: pytest.approx(0.15)}


def test_same_seed_gives_the_same_dataset_and_another_seed_does_not(tmp_path):
    a = generate_dataset("pretrain-crowd", 2, seed=5, out_dir=tmp_path / "a", image_size=SIZE, progress=False)
    b = generate_dataset("pretrain-crowd", 2, seed=5, out_dir=tmp_path / "b", image_size=SIZE, progress=False)
    c = generate_dataset("pretrain-crowd", 2, seed=6, out_dir=tmp_path / "c", image_size=SIZE, progress=False)
    files_a = sorted(p.relative_to(a) for p in a.rglob("*") if p.is_file())
    assert files_a == sorted(p.relative_to(b) for p in b.rglob("*") if p.is_file())
    for rel in files_a:
        assert (a / rel).read_bytes() == (b / rel).read_bytes(), rel
    name = list_trajectories(a)[0]
    with open(a / name / "traj_data.pkl", "rb") as fa, open(c / name / "traj_data.pkl", "rb") as fc:
        pa, pc = pickle.load(fa)["position"], pickle.load(fc)["position"]
    assert pa.shape != pc.shape or not np.allclose(pa, pc)


def test_cli_generate_writes_a_checked_dataset(tmp_path, capsys):
    rc = dcling(["sim", "generate", "--domain", "office", "--trajectories", "1", "--seed", "0", "--out", str(tmp_path), "--image-size", "48", "36"])
    assert rc == 0
    assert "wrote 1 trajectories" in capsys.readouterr().out
    folder = tmp_path / "sim_office"
    assert dcling(["data", "check", str(folder), "--split", str(tmp_path / "splits" / "train"), "--require-depth"]) == 0
    (folder / list_trajectories(folder)[0] / "depth" / "0.png").unlink()
    assert dcling(["data", "check", str(folder), "--require-depth"]) != 0  # the check does look at the files


def tree_digest(root):
    """{relative path: sha256} of every file under root (folders as None)."""
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest() if p.is_file() else None for p in sorted(root.rglob("*"))}


def generate_command(out, *extra):
    return ["sim", "generate", "--domain", "office", "--trajectories", "1", "--out", str(out), "--image-size", "48", "36", *extra]


def test_generate_refuses_an_existing_folder_and_leaves_it_byte_identical(tmp_path, capsys):
    write_synthetic_dataset(tmp_path / "out", size=(16, 12))
    (tmp_path / "out" / "data_config.yaml").write_text("data: {metric_waypoint_spacing: 0.25}\n")
    before = tree_digest(tmp_path / "out")
    assert dcling(generate_command(tmp_path / "out")) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("dcling sim generate: ") and "out already exists and is not an empty folder" in err
    assert tree_digest(tmp_path / "out") == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]  # no staging folder either
    (tmp_path / "file").write_text("mine")
    assert dcling(generate_command(tmp_path / "file")) == 2
    assert (tmp_path / "file").read_text() == "mine"


@pytest.mark.parametrize("extra,expected", [(("--trajectories", "0"), "at least 1, got 0"), (("--train-fraction", "1.5"), "(0, 1], got 1.5")])
def test_generate_bad_counts_are_one_line(tmp_path, capsys, extra, expected):
    assert dcling(generate_command(tmp_path / "out", *extra)) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and expected in err
    assert list(tmp_path.iterdir()) == []


def fake_drive(n=12, size=SIZE):
    poses = np.stack([np.arange(n) * METRIC_WAYPOINT_SPACING_M, np.zeros(n), np.zeros(n)], axis=1)
    return Drive(poses, np.zeros((n, size[1], size[0], 3), np.uint8), np.ones((n, size[1], size[0]), np.float32), True, 1.0)


def test_an_interrupted_generation_leaves_nothing_and_a_rerun_completes(tmp_path, monkeypatch):
    def interrupted(domain, seed, index, image_size):
        if index == 1:
            raise KeyboardInterrupt
        return fake_drive()

    monkeypatch.setattr(generate, "record_trajectory", interrupted)
    (tmp_path / "out").mkdir()  # an empty folder is accepted
    with pytest.raises(KeyboardInterrupt):
        generate_dataset("office", 2, 0, tmp_path / "out", SIZE, progress=False)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"] and list((tmp_path / "out").iterdir()) == []
    monkeypatch.setattr(generate, "record_trajectory", lambda domain, seed, index, image_size: fake_drive())
    folder = generate_dataset("office", 2, 0, tmp_path / "out", SIZE, progress=False)  # as experiments/reproduce.py reruns a stage
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == ["data_config.yaml", "sim_office", "splits"]
    assert validate_dataset(folder, tmp_path / "out" / "splits" / "train", require_depth=True, progress=False) == []

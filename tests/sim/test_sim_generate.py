"""Generated datasets: they pass the dataset check, carry metric depth and a data config, and are reproducible."""

import pickle

import numpy as np
import pytest

from dcling_jax.cli import main as dcling
from dcling_jax.data.config import load_data_config
from dcling_jax.data.format import list_trajectories, read_depth_png, read_split, read_traj_data, validate_dataset
from dcling_jax.sim.generate import METRIC_WAYPOINT_SPACING_M, dataset_name, generate_dataset
from dcling_jax.sim.scenes import DOMAINS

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

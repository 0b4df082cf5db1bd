"""experiments/bench_public.py compares only like with like: it reads the checkout's nomad.yaml and refuses a
public model that is not this project's default NoMaD. (The benchmark itself needs the public checkouts and their
packages, which the tests do not have; its figures are in BENCHMARKS.md.)"""

from pathlib import Path

import pytest
import yaml

from dcling_jax.models.config import NomadConfig
from tests.helpers.experiments import experiment_script


@pytest.fixture(scope="module")
def bench():
    with experiment_script("bench_public") as module:
        yield module


def fake_checkout(root: Path, **changes) -> Path:
    """The two public config files the benchmark reads, with the public values (nomad.yaml's) and `changes`."""
    c = NomadConfig()
    config = {"encoding_size": c.encoding_size, "context_size": c.context_size,
              "mha_num_attention_heads": c.mha_num_attention_heads, "mha_num_attention_layers": c.mha_num_attention_layers,
              "mha_ff_dim_factor": c.mha_ff_dim_factor, "down_dims": list(c.down_dims), "cond_predict_scale": False,
              "num_diffusion_iters": c.num_diffusion_iters, "len_traj_pred": c.len_traj_pred,
              "image_size": list(c.image_size), "lr": "1e-4", "alpha": "1e-4", "goal_mask_prob": 0.5} | changes
    (root / "train" / "config").mkdir(parents=True)
    (root / "train" / "vint_train" / "data").mkdir(parents=True)
    (root / "train" / "config" / "nomad.yaml").write_text(yaml.safe_dump(config))
    (root / "train" / "vint_train" / "data" / "data_config.yaml").write_text(
        yaml.safe_dump({"action_stats": {"min": [-2.5, -4], "max": [5, 4]}}))
    return root


def test_the_public_default_model_is_accepted(bench, tmp_path):
    checkout = fake_checkout(tmp_path)
    bench.check_same_model(str(checkout))
    config, stats = bench.public_config(str(checkout))
    assert config["encoding_size"] == NomadConfig().encoding_size and stats["max"] == [5, 4]


@pytest.mark.parametrize("changes", [{"down_dims": [64, 128]}, {"context_size": 5}, {"image_size": [85, 64]}])
def test_another_public_model_is_refused_naming_the_key(bench, tmp_path, changes):
    checkout = fake_checkout(tmp_path, **changes)
    with pytest.raises(SystemExit, match=next(iter(changes))):
        bench.check_same_model(str(checkout))

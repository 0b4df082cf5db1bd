"""experiments/bench_public.py compares only like with like: it reads the checkout's nomad.yaml (vint.yaml,
gnm.yaml) and refuses a public model that is not this project's default NoMaD (ViNT, GNM). (The benchmark
itself needs the public checkouts and their packages, which the tests do not have; its figures are in
BENCHMARKS.md.)"""

from pathlib import Path

import pytest
import yaml

from dcling_jax.models.config import MODEL_CONFIGS
from tests.helpers.experiments import experiment_script


@pytest.fixture(scope="module")
def bench():
    with experiment_script("bench_public") as module:
        yield module


def fake_checkout(root: Path, model: str = "nomad", **changes) -> Path:
    """The two public config files the benchmark reads, with the public values (<model>.yaml's) and `changes`."""
    ours = {k: list(v) if isinstance(v, tuple) else v for k, v in MODEL_CONFIGS[model]().to_dict().items()}
    public = {"lr": "1e-4", "alpha": "1e-4"} | {k: v for k, v in ours.items() if k not in ("width_mult", "depth_mult",
                                                                                        "diffusion_step_embed_dim")}
    (root / "train" / "config").mkdir(parents=True)
    (root / "train" / "vint_train" / "data").mkdir(parents=True)
    (root / "train" / "config" / f"{model}.yaml").write_text(yaml.safe_dump(public | changes))
    (root / "train" / "vint_train" / "data" / "data_config.yaml").write_text(
        yaml.safe_dump({"action_stats": {"min": [-2.5, -4], "max": [5, 4]}}))
    return root


@pytest.mark.parametrize("model", ["nomad", "vint", "gnm"])
def test_the_public_default_model_is_accepted(bench, tmp_path, model):
    checkout = fake_checkout(tmp_path, model)
    bench.check_same_model(str(checkout), model)
    config, stats = bench.public_config(str(checkout), model)
    assert config["context_size"] == MODEL_CONFIGS[model]().context_size and stats["max"] == [5, 4]


@pytest.mark.parametrize("model, changes", [
    ("nomad", {"down_dims": [64, 128]}), ("nomad", {"context_size": 5}), ("nomad", {"image_size": [85, 64]}),
    ("vint", {"obs_encoding_size": 256}), ("vint", {"learn_angle": False}), ("gnm", {"goal_encoding_size": 512}),
    ("gnm", {"len_traj_pred": None}),  # a key the checkout leaves empty
])
def test_another_public_model_is_refused_naming_the_key(bench, tmp_path, model, changes):
    checkout = fake_checkout(tmp_path, model, **changes)
    with pytest.raises(SystemExit, match=next(iter(changes))):
        bench.check_same_model(str(checkout), model)


def test_each_of_ours_follows_the_public_side_equally_often(bench):
    sides = ["public", "nomad_ft", "dcling", "nomad_ef"]
    orders = [bench.turn_order(sides, repeat) for repeat in range(6)]
    assert orders[0] == sides and orders[1] == ["public", "dcling", "nomad_ef", "nomad_ft"]
    assert all(sorted(order) == sorted(sides) and order[0] == "public" for order in orders)
    assert sorted(order[1] for order in orders) == ["dcling", "dcling", "nomad_ef", "nomad_ef", "nomad_ft", "nomad_ft"]
    assert bench.turn_order(["public"], 3) == ["public"]

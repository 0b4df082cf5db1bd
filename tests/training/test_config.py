"""Loading, checking and round-tripping training configs, and the configs shipped in experiments/configs."""

import dataclasses
import json
from pathlib import Path

import pytest
import yaml

from dcling_jax.data.config import DatasetSpec
from dcling_jax.data.format import DatasetError
from dcling_jax.models.config import MODEL_PRESETS, NomadConfig
from dcling_jax.training.config import (
    ConfigError,
    TrainConfig,
    config_from_dict,
    load_config,
)

CONFIG_DIR = Path(__file__).resolve().parents[2] / "experiments" / "configs"
CONFIGS = sorted(CONFIG_DIR.glob("*.yaml"))
DATASET = {"data_folder": "data/x", "train": "splits/train", "test": "splits/test", "metric_waypoint_spacing": 0.25}


def _write(tmp_path, text):
    path = tmp_path / "run.yaml"
    path.write_text(text)
    return path


def _minimal(**extra):
    return {"method": "dcling", "datasets": {"recon": dict(DATASET)}, **extra}


def test_one_fine_tuning_config_per_scale_and_one_pre_training_config_per_size():
    assert {p.name for p in CONFIGS} == {"finetune.yaml", "finetune_small.yaml", "finetune_tiny.yaml", "pretrain.yaml",
                                         "pretrain_small.yaml"}


@pytest.mark.parametrize("path", CONFIGS, ids=lambda p: p.name)
def test_shipped_config_loads_and_says_how_to_run_it(path):
    text = path.read_text()
    assert text.startswith("# ") and "Cost:" in text and "python -c" not in text
    assert f"--config experiments/configs/{path.name}" in text
    if path.stem.startswith("pretrain"):
        assert load_config(path).method == "nomad_ft"  # pre-training is full training from a random start
    else:
        with pytest.raises(ConfigError, match="names no method; pass one"):
            load_config(path)
        for method in ("nomad_ft", "dcling", "dcling_zd"):
            assert load_config(path, method=method).method == method
        assert "--method" in text


def test_full_size_fine_tuning_config_uses_the_papers_settings():
    config = load_config(CONFIG_DIR / "finetune.yaml", method="dcling")
    assert (config.epochs, config.batch_size, config.lr) == (30, 256, 2.5e-5)
    assert (config.optimizer, config.scheduler, config.warmup) == ("adamw", "cosine", True)
    assert config.weight_decay == 0.01
    assert config.model == NomadConfig() == MODEL_PRESETS["nomad"]


def test_configs_of_a_size_share_its_model_preset():
    from tests.helpers.tiny import BATCH, TINY

    assert load_config(CONFIG_DIR / "pretrain_small.yaml").model == MODEL_PRESETS["small"]
    assert load_config(CONFIG_DIR / "finetune_small.yaml", method="dcling").model == MODEL_PRESETS["small"]
    assert load_config(CONFIG_DIR / "pretrain.yaml").model == MODEL_PRESETS["nomad"]
    tiny = load_config(CONFIG_DIR / "finetune_tiny.yaml", method="nomad_ft")
    assert (tiny.model, tiny.batch_size) == (TINY, BATCH)  # the tests compile this one tiny architecture


def test_a_model_preset_can_be_changed_by_keys_beside_it(tmp_path):
    config = config_from_dict(_minimal(model="small", image_size=[96, 96]))
    assert config.model == dataclasses.replace(MODEL_PRESETS["small"], image_size=(96, 96))
    path = _write(tmp_path, yaml.safe_dump(_minimal(model="tiny")))
    assert load_config(path, ["encoding_size=32"]).model.encoding_size == 32
    with pytest.raises(ConfigError, match="model: 'smal' is not one of.*did you mean 'small'"):
        config_from_dict(_minimal(model="smal"))


def test_misspelt_keys_name_the_key_and_the_closest_valid_one(tmp_path):
    cases = {
        "bach_size: 8": "unknown key 'bach_size'; did you mean 'batch_size'?",
        "encodng_size: 8": "did you mean 'encoding_size'?",
        "model: {down_dim: [8]}": "unknown key 'model.down_dim'; did you mean 'model.down_dims'?",
        "checkpoint: {keep_last: 2}": "unknown key 'checkpoint.keep_last'; did you mean 'checkpoint.keep'?",
    }
    for line, message in cases.items():
        path = _write(tmp_path, yaml.safe_dump(_minimal()) + line + "\n")
        with pytest.raises(ConfigError) as err:
            load_config(path)
        assert message in str(err.value)
        assert str(path) in str(err.value)
    bad = _minimal()
    bad["datasets"]["recon"]["end_slak"] = 3
    with pytest.raises(ConfigError, match=r"'datasets\.recon\.end_slak'; did you mean 'datasets\.recon\.end_slack'"):
        config_from_dict(bad)


def test_unused_nomad_yaml_keys_are_refused_with_the_reason():
    with pytest.raises(ConfigError, match="use_wandb.*TensorBoard"):
        config_from_dict(_minimal(use_wandb=True))


def test_wrong_values_and_types_name_the_key():
    cases = [
        (_minimal(method="dclin"), "did you mean 'dcling'"),
        (_minimal(batch_size="big"), "batch_size: expected an integer"),
        (_minimal(batch_size=0), "batch_size must be positive"),
        (_minimal(warmup="yes please"), "warmup: expected true or false"),
        (_minimal(image_size=[96]), "model.image_size: expected a list of 2"),
        (_minimal(goal_mask_prob=1.5), "goal_mask_prob must be in"),
        (_minimal(scheduler="cyclic"), "scheduler: 'cyclic' is not one of"),
        ({"method": "dcling", "datasets": {"r": {"data_folder": "x", "test": "t"}}}, "nothing to train on"),
        ({"method": "dcling"}, "missing required key"),
        (_minimal(dist_head_init={"hidden": 3.0, "output_bias": 10.0}), "did you mean 'dist_head_init.hidden_bias'"),
        (_minimal(dist_head_init={"hidden_bias": 3.0}), r"dist_head_init: missing required key\(s\) \['output_bias'\]"),
    ]
    for values, message in cases:
        with pytest.raises(ConfigError, match=message):
            config_from_dict(values)


def test_nomad_yaml_style_values_are_read(tmp_path):
    text = yaml.safe_dump(_minimal()) + "lr: 1e-4\nalpha: 1e-4\ncontext_size: 5\ndown_dims: [32, 64]\n"
    config = load_config(_write(tmp_path, text))
    assert config.lr == 1e-4 and config.alpha == 1e-4
    assert config.model.context_size == 5 and config.model.down_dims == (32, 64)


def test_a_model_key_given_twice_must_agree():
    assert config_from_dict(_minimal(context_size=2, model={"context_size": 2})).model.context_size == 2
    with pytest.raises(ConfigError, match="'context_size' is given at the top level"):
        config_from_dict(_minimal(context_size=2, model={"context_size": 3}))


def test_overrides_replace_values_and_reach_nested_and_model_keys(tmp_path):
    path = _write(tmp_path, yaml.safe_dump(_minimal(model={"context_size": 3})))
    config = load_config(
        path, ["max_steps=2", "context_size=1", "checkpoint.keep=1", "datasets.recon.data_folder=/elsewhere"]
    )
    assert config.max_steps == 2 and config.model.context_size == 1 and config.checkpoint.keep == 1
    assert config.datasets["recon"].data_folder == "/elsewhere"
    with pytest.raises(ConfigError, match="key=value"):
        load_config(path, ["max_steps"])
    with pytest.raises(ConfigError, match="did you mean 'max_steps'"):
        load_config(path, ["max_step=2"])


def test_to_dict_round_trips_through_json():
    config = load_config(CONFIG_DIR / "finetune_small.yaml", method="dcling")
    again = config_from_dict(json.loads(json.dumps(config.to_dict())))
    assert again == config
    assert isinstance(again.model.down_dims, tuple)


def test_schedule_and_eval_intervals_are_counted_in_steps():
    config = config_from_dict(_minimal(epochs=3, warmup_epochs=0.5, eval_freq=2))
    assert config.schedule_steps(10) == (30, 5)
    assert config.eval_interval_steps(10) == 20
    short = config_from_dict(_minimal(max_steps=7, warmup=False, eval_every_steps=3))
    assert short.schedule_steps(10) == (7, 0)
    assert short.eval_interval_steps(10) == 3
    with pytest.raises(ConfigError, match="batches per epoch"):
        config.schedule_steps(0)


def test_dataset_entries_are_dataset_specs_named_by_their_keys(tmp_path):
    data_config = tmp_path / "data_config.yaml"
    data_config.write_text("go_stanford: {metric_waypoint_spacing: 0.12}\naction_stats: {min: [-1, -2], max: [3, 2]}\n")
    values = _minimal(data_config=str(data_config))
    values["datasets"]["go_stanford"] = {"data_folder": "g", "train": "gt", "end_slack": 2, "weight": 2.0}
    config = config_from_dict(values)
    assert config.datasets["go_stanford"] == DatasetSpec("go_stanford", "g", "gt", end_slack=2, weight=2.0)
    recon, go = config.dataset_specs()
    assert (recon.name, recon.train, recon.metric_waypoint_spacing) == ("recon", "splits/train", 0.25)
    assert (go.name, go.test, go.metric_waypoint_spacing, go.end_slack, go.weight) == ("go_stanford", None, 0.12, 2, 2.0)
    assert config_from_dict(config.to_dict()) == config
    values["datasets"]["go_stanford"]["name"] = "other"
    with pytest.raises(ConfigError, match="datasets.go_stanford.name: 'other' differs from the entry's key"):
        config_from_dict(values)
    del values["datasets"]["go_stanford"]["name"], values["data_config"]
    with pytest.raises(DatasetError, match="go_stanford.*no metric_waypoint_spacing"):
        config_from_dict(values).dataset_specs()
    assert config.action_stats().min == (-1.0, -2.0)
    assert config_from_dict(_minimal()).action_stats().max == (5.0, 4.0)


def test_a_train_config_can_be_built_directly_and_is_checked():
    config = TrainConfig(method="nomad_ft", datasets={"r": DatasetSpec("r", data_folder="x", train="t")})
    assert config.lr == 2.5e-5 and config.weight_decay == 0.01
    with pytest.raises(ConfigError, match="final_lr"):
        TrainConfig(method="nomad_ft", datasets=config.datasets, final_lr=1.0)

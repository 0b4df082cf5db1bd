"""Typed training configuration, loaded from YAML whose keys follow the public NoMaD `nomad.yaml`.

A config file is one mapping. Its keys are the fields of `TrainConfig` below, plus the architecture keys of
`dcling_jax.models.config.NomadConfig` (encoding_size, context_size, down_dims, len_traj_pred, image_size,
num_diffusion_iters, ...), which may be given at the top level as in nomad.yaml or under a nested `model:`
mapping; both end up in `TrainConfig.model` (giving one key in both places with different values is an
error). `model:` may instead name a preset (`MODEL_PRESETS`: nomad, small, tiny), whose keys the top-level ones
then change. The method may be left to the command line (`load_config(..., method=)`, `dcling train --method`):
one file describes a protocol at one scale, for every method. Every value is checked against its field's type; an unknown or misspelt key anywhere is an error that
names the key and the closest valid one. PyYAML reads `1e-4` (no dot) as a string; float fields accept it.

Units and conventions:
- `batch_size` is the global batch: all devices and all hosts together.
- Run length: `epochs * steps_per_epoch` optimiser steps, or `max_steps` when it is set (the loop then stops
  after `max_steps` steps, whatever the epoch). `steps_per_epoch` is the number of batches in one pass over the
  training data; the fit loop knows it, see `schedule_steps`.
- `warmup_epochs` (may be fractional) is converted to optimiser steps; `final_lr` is the cosine's floor.
- `print_log_freq` and `image_log_freq` count optimiser steps (as nomad.yaml's "iterations"); `eval_freq`
  counts epochs (as nomad.yaml), unless `eval_every_steps` > 0, which then sets the interval in steps.
  A frequency of 0 turns that output off.
- `eval_fraction` is the fraction of each test split's batches used per evaluation (the reference's 0.25);
  `eval_max_batches` caps that number when set.
- `clipping: true` clamps every gradient element to [-max_norm, max_norm], as the public train.py does with
  these keys; `global_clip_norm` (not a public key) clips the global gradient norm instead or as well.
- `max_depth_m`: depth maps are in metres and are clipped to [0, max_depth_m] and divided by it.
- A dataset without a `train` split is used for evaluation only (for example a pre-training dataset on
  which forgetting is measured).
- `data_config`: a `data_config.yaml` (metric waypoint spacing per dataset name, `action_stats`), as the
  reference's and as the simulator writes; without it every dataset gives its `metric_waypoint_spacing` and the
  reference's action statistics are used.
- Paths are used as written; relative paths are relative to the working directory.
"""

from __future__ import annotations

import dataclasses
import difflib
import types
import typing
from collections.abc import Mapping, Sequence
from pathlib import Path

import yaml

from dcling_jax.actions import ActionStats
from dcling_jax.data.config import DatasetSpec, dataset_specs, load_data_config
from dcling_jax.errors import UserError
from dcling_jax.methods import METHODS
from dcling_jax.models.config import MODEL_PRESETS, NomadConfig

OPTIMIZERS = ("adamw",)
SCHEDULERS = ("cosine",)

# Keys of the public nomad.yaml that have no meaning here, and why; a config that sets them is refused
# with this reason instead of a spelling suggestion.
NOMAD_KEYS_NOT_USED = {
    "project_name": "use run_name",
    "use_wandb": "logging is TensorBoard only",
    "wandb_log_freq": "logging is TensorBoard only; print_log_freq sets the scalar interval",
    "train": "the `dcling train` command always trains",
    "gpu_ids": "every local device is used (data parallelism over a jax.sharding mesh)",
    "load_run": "pass --init to `dcling train`",
    "model_type": "the model follows from `method`",
    "vision_encoder": "the model follows from `method`",
    "obs_encoder": "the encoder is always EfficientNet-B0, scaled by width_mult / depth_mult",
    "attn_unet": "the public model has attn_unet False, the only supported value",
    "cond_predict_scale": "the public model has cond_predict_scale False, the only supported value",
    "cyclic_period": "only the cosine scheduler is supported",
    "plateau_patience": "only the cosine scheduler is supported",
    "plateau_factor": "only the cosine scheduler is supported",
    "context_type": "only temporal context (the reference's only supported type) exists",
    "learn_angle": "waypoints are (x, y) only, as the public model (learn_angle False)",
    "goal_type": "goals are always images",
    "pairwise_test_freq": "pairwise distance tests are not part of this project",
}


class ConfigError(UserError, ValueError):
    """A config file or mapping that cannot be used as it is; the message names the key and the fix."""


@dataclasses.dataclass(frozen=True)
class DistCatConfig:
    """A range of temporal distances (in frames), as nomad.yaml's `distance:` and `action:` mappings."""

    min_dist_cat: int
    max_dist_cat: int


@dataclasses.dataclass(frozen=True)
class DatasetConfig:
    """One dataset in the public format; keys as nomad.yaml's `datasets:` entries and `data_config.yaml`.

    `train` / `test` are split folders holding `traj_names.txt` (None: the dataset has no such split).
    `end_slack`: frames dropped at the end of each trajectory. `waypoint_spacing`: frames between waypoints.
    `metric_waypoint_spacing`: metres per frame, the unit of normalised waypoints (None: taken from the run's
    `data_config` file). `weight`: how many times per epoch the dataset is seen on average. This is the YAML
    form of `dcling_jax.data.config.DatasetSpec`; `TrainConfig.dataset_specs()` converts it.
    """

    data_folder: str
    train: str | None = None
    test: str | None = None
    metric_waypoint_spacing: float | None = None
    end_slack: int = 0
    goals_per_obs: int = 1
    negative_mining: bool = True
    waypoint_spacing: int = 1
    weight: float = 1.0


@dataclasses.dataclass(frozen=True)
class CheckpointConfig:
    """Checkpoints: one every `save_every_steps` optimiser steps and one at the end; the newest `keep` kept."""

    save_every_steps: int = 1000
    keep: int = 3


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """A training run. Defaults are the paper's fine-tuning settings where it gives them, else nomad.yaml's."""

    method: str
    datasets: dict[str, DatasetConfig]
    data_config: str | None = None
    run_name: str = ""
    seed: int = 0
    batch_size: int = 256
    epochs: int = 30
    max_steps: int | None = None
    num_workers: int = 4
    lr: float = 2.5e-5
    optimizer: str = "adamw"
    weight_decay: float = 0.01
    scheduler: str = "cosine"
    final_lr: float = 0.0
    warmup: bool = True
    warmup_epochs: float = 4.0
    clipping: bool = False
    max_norm: float = 1.0
    global_clip_norm: float | None = None
    goal_mask_prob: float = 0.5
    alpha: float = 1e-4
    normalize: bool = True
    distance: DistCatConfig = dataclasses.field(default_factory=lambda: DistCatConfig(0, 20))
    action: DistCatConfig = dataclasses.field(default_factory=lambda: DistCatConfig(3, 20))
    max_depth_m: float = 10.0
    model: NomadConfig = dataclasses.field(default_factory=NomadConfig)
    print_log_freq: int = 100
    image_log_freq: int = 1000
    num_images_log: int = 8
    eval_freq: int = 1
    eval_every_steps: int = 0
    eval_fraction: float = 0.25
    eval_max_batches: int | None = None
    checkpoint: CheckpointConfig = dataclasses.field(default_factory=CheckpointConfig)

    def __post_init__(self):
        _check_choice("method", self.method, tuple(METHODS))
        _check_choice("optimizer", self.optimizer, OPTIMIZERS)
        _check_choice("scheduler", self.scheduler, SCHEDULERS)
        if not self.datasets:
            raise ConfigError("datasets: give at least one dataset")
        if not any(d.train for d in self.datasets.values()):
            raise ConfigError("datasets: no dataset has a `train` split, so there is nothing to train on")
        positive = {
            "batch_size": self.batch_size,
            "epochs": self.epochs,
            "lr": self.lr,
            "max_norm": self.max_norm,
            "max_depth_m": self.max_depth_m,
            "checkpoint.save_every_steps": self.checkpoint.save_every_steps,
            "checkpoint.keep": self.checkpoint.keep,
        }
        if self.max_steps is not None:
            positive["max_steps"] = self.max_steps
        if self.eval_max_batches is not None:
            positive["eval_max_batches"] = self.eval_max_batches
        if self.global_clip_norm is not None:
            positive["global_clip_norm"] = self.global_clip_norm
        for key, value in positive.items():
            if value <= 0:
                raise ConfigError(f"{key} must be positive, got {value}")
        non_negative = {
            "num_workers": self.num_workers,
            "weight_decay": self.weight_decay,
            "final_lr": self.final_lr,
            "warmup_epochs": self.warmup_epochs,
            "print_log_freq": self.print_log_freq,
            "image_log_freq": self.image_log_freq,
            "num_images_log": self.num_images_log,
            "eval_freq": self.eval_freq,
            "eval_every_steps": self.eval_every_steps,
        }
        for key, value in non_negative.items():
            if value < 0:
                raise ConfigError(f"{key} must not be negative, got {value}")
        for key, value in {"goal_mask_prob": self.goal_mask_prob, "alpha": self.alpha}.items():
            if not 0.0 <= value <= 1.0:
                raise ConfigError(f"{key} must be in [0, 1], got {value}")
        if not 0.0 < self.eval_fraction <= 1.0:
            raise ConfigError(f"eval_fraction must be in (0, 1], got {self.eval_fraction}")
        if self.final_lr > self.lr:
            raise ConfigError(f"final_lr ({self.final_lr}) must not exceed lr ({self.lr})")

    def schedule_steps(self, steps_per_epoch: int) -> tuple[int, int]:
        """(total optimiser steps, warm-up steps) for a loader giving `steps_per_epoch` batches per epoch."""
        if steps_per_epoch < 1:
            raise ConfigError(
                f"the training data gives {steps_per_epoch} batches per epoch at batch_size {self.batch_size}; "
                "add data or lower batch_size"
            )
        total = self.max_steps if self.max_steps is not None else self.epochs * steps_per_epoch
        warmup = round(self.warmup_epochs * steps_per_epoch) if self.warmup else 0
        return total, warmup

    def eval_interval_steps(self, steps_per_epoch: int) -> int:
        """Optimiser steps between evaluations (0: no evaluation during training)."""
        if self.eval_every_steps > 0:
            return self.eval_every_steps
        return self.eval_freq * steps_per_epoch

    def dataset_specs(self) -> list[DatasetSpec]:
        """The datasets as `dcling_jax.data.config.DatasetSpec`s, in config order (metric spacing from `data_config`)."""
        blocks = {
            name: {k: v for k, v in dataclasses.asdict(d).items() if v is not None} for name, d in self.datasets.items()
        }
        return dataset_specs(blocks, load_data_config(self.data_config) if self.data_config else None)

    def action_stats(self) -> ActionStats:
        """Bounds of the waypoint deltas: `data_config`'s `action_stats`, else the reference's."""
        return load_data_config(self.data_config).action_stats if self.data_config else ActionStats()

    def to_dict(self) -> dict:
        """A plain mapping (JSON- and YAML-safe) that `config_from_dict` turns back into this config."""
        return dataclasses.asdict(self)


def load_config(path: str | Path, overrides: Sequence[str] = (), method: str | None = None) -> TrainConfig:
    """Read a YAML config. Each override is `dotted.key=value`, the value read as YAML (`max_steps=2`). `method`
    (the command line's `--method`) sets the method, which one protocol file per scale leaves open."""
    path = Path(path)
    try:
        raw = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError) as err:
        raise ConfigError(f"{path}: cannot read the config: {err}") from None
    if raw is None:
        raw = {}
    try:
        raw = _route_model_keys(_expect_mapping(raw, ""))
        for override in overrides:
            _apply_override(raw, override)
        if method is not None:
            raw["method"] = method
        if "method" not in raw:
            raise ConfigError(f"the config names no method; pass one (--method), one of {list(METHODS)}")
        return _build(TrainConfig, raw, "")
    except ConfigError as err:
        raise ConfigError(f"{path}: {err}") from None


def config_from_dict(values: Mapping) -> TrainConfig:
    """A config from a mapping, for example `TrainConfig.to_dict()` stored beside a checkpoint."""
    return _build(TrainConfig, _route_model_keys(_expect_mapping(values, "")), "")


def _check_choice(key: str, value: str, choices: Sequence[str]) -> None:
    if value not in choices:
        close = difflib.get_close_matches(value, choices, n=1)
        hint = f"; did you mean '{close[0]}'?" if close else ""
        raise ConfigError(f"{key}: '{value}' is not one of {list(choices)}{hint}")


def _field_names(cls) -> list[str]:
    return [f.name for f in dataclasses.fields(cls)]


MODEL_KEYS = tuple(k for k in _field_names(NomadConfig) if k not in _field_names(TrainConfig))


def _route_model_keys(raw: Mapping) -> dict:
    """Move nomad.yaml's top-level architecture keys into the `model` mapping; a preset name (`model: small`)
    becomes that preset's keys, which top-level keys may then change."""
    raw = dict(raw)
    model = raw.pop("model", {}) or {}
    preset = isinstance(model, str)
    if preset:
        if model not in MODEL_PRESETS:
            close = difflib.get_close_matches(model, list(MODEL_PRESETS), n=1)
            hint = f"; did you mean '{close[0]}'?" if close else ""
            raise ConfigError(f"model: '{model}' is not a preset ({list(MODEL_PRESETS)}) or a mapping{hint}")
        model = MODEL_PRESETS[model].to_dict()
    model = dict(_expect_mapping(model, "model"))
    for key in MODEL_KEYS:
        if key in raw:
            value = raw.pop(key)
            if not preset and key in model and model[key] != value:
                raise ConfigError(
                    f"'{key}' is given at the top level ({value!r}) and under model: ({model[key]!r}); keep one"
                )
            model[key] = value
    raw["model"] = model
    return raw


def _apply_override(raw: dict, override: str) -> None:
    key, sep, text = override.partition("=")
    if not sep or not key:
        raise ConfigError(f"override '{override}' is not of the form key=value")
    parts = key.strip().split(".")
    if parts[0] in MODEL_KEYS:
        parts = ["model", *parts]
    target = raw
    for part in parts[:-1]:
        child = target.get(part)
        if child is None:
            child = target[part] = {}
        if not isinstance(child, dict):
            raise ConfigError(f"override '{override}': '{part}' is not a mapping")
        target = child
    try:
        target[parts[-1]] = yaml.safe_load(text)
    except yaml.YAMLError as err:
        raise ConfigError(f"override '{override}': the value is not valid YAML: {err}") from None


def _join(where: str, key: str) -> str:
    return f"{where}.{key}" if where else key


def _expect_mapping(value, where: str) -> Mapping:
    if not isinstance(value, Mapping):
        raise ConfigError(f"{where or 'the config'}: expected a mapping, got {type(value).__name__} {value!r}")
    return value


def _unknown_key(key, valid: Sequence[str], where: str) -> ConfigError:
    name = _join(where, str(key))
    if not where and key in NOMAD_KEYS_NOT_USED:
        return ConfigError(f"key '{name}' (from nomad.yaml) is not used here: {NOMAD_KEYS_NOT_USED[key]}; remove it")
    close = difflib.get_close_matches(str(key), valid, n=1)
    hint = f"did you mean '{_join(where, close[0])}'?" if close else f"valid keys are {sorted(valid)}"
    return ConfigError(f"unknown key '{name}'; {hint}")


def _build(cls, values: Mapping, where: str):
    values = _expect_mapping(values, where)
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    valid = list(fields) + list(MODEL_KEYS) if cls is TrainConfig else list(fields)
    kwargs = {}
    for key, value in values.items():
        if key not in fields:
            raise _unknown_key(key, valid, where)
        kwargs[key] = _coerce(hints[key], value, _join(where, key))
    missing = [
        name
        for name, f in fields.items()
        if name not in kwargs and f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING
    ]
    if missing:
        raise ConfigError(f"{where or 'the config'}: missing required key(s) {missing}")
    try:
        return cls(**kwargs)
    except ConfigError as err:
        raise ConfigError(f"{where}: {err}" if where else str(err)) from None


def _coerce(tp, value, where: str):
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        (inner,) = [a for a in args if a is not type(None)]
        return _coerce(inner, value, where)
    if dataclasses.is_dataclass(tp):
        return _build(tp, value, where)
    if origin is dict:
        return {str(k): _coerce(args[1], v, _join(where, str(k))) for k, v in _expect_mapping(value, where).items()}
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{where}: expected a list, got {value!r}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_coerce(args[0], v, f"{where}[{i}]") for i, v in enumerate(value))
        if len(value) != len(args):
            raise ConfigError(f"{where}: expected a list of {len(args)} values, got {value!r}")
        return tuple(_coerce(a, v, f"{where}[{i}]") for i, (a, v) in enumerate(zip(args, value)))
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{where}: expected true or false, got {value!r}")
        return value
    if tp is int:
        integral = isinstance(value, int) or (isinstance(value, float) and value.is_integer())
        if isinstance(value, bool) or not integral:
            raise ConfigError(f"{where}: expected an integer, got {value!r}")
        return int(value)
    if tp is float:
        if isinstance(value, str):
            try:
                return float(value)
            except ValueError:
                pass
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{where}: expected a number, got {value!r}")
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"{where}: expected a string, got {value!r}")
        return value
    raise TypeError(f"{where}: no rule to read a value of type {tp}")

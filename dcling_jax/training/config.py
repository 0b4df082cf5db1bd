"""Typed training configuration, loaded from YAML whose keys follow the public NoMaD `nomad.yaml`.

A config file is one mapping. Its keys are the fields of `TrainConfig` below, plus the architecture keys of the
method's model (`dcling_jax.models.config`: NoMaD's `NomadConfig`, encoding_size, context_size, down_dims,
len_traj_pred, image_size, num_diffusion_iters, ...; ViNT's `ViNTConfig` and GNM's `GNMConfig` for the vint_* and
gnm_* methods), which may be given at the top level as in nomad.yaml or under a nested `model:` mapping; both end
up in `TrainConfig.model` (giving one key in both places with different values is an error). `model:` may instead
name a preset (`MODEL_PRESETS`: nomad, small, tiny; vint, vint_small, vint_tiny; gnm, gnm_small, gnm_tiny), whose
keys the top-level ones then change. The method may be left to the command line (`load_config(..., method=)`,
`dcling train --method`): one file describes a protocol at one scale, for every method. The project's one config reader
(`dcling_jax.config_reader`) checks every value against its field's type; an unknown or misspelt key anywhere is
an error that names the key and the closest valid one.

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
- `dist_head_init` (`DistHeadInit`) applies only to a run that starts from random weights (no `--init`).
- `alpha` weighs the distance loss against the action loss; a config file without it gets its model's public
  value (`DEFAULT_ALPHA`: NoMaD 1e-4, ViNT and GNM 0.5). `goal_mask_prob` is NoMaD's (ViNT and GNM always see the
  goal).
- Paths are used as written; relative paths are relative to the working directory.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from pathlib import Path

from dcling_jax.actions import ActionStats
from dcling_jax.config_reader import ConfigError, apply_override, check_choice, expect_mapping, read, read_yaml
from dcling_jax.data.config import DatasetSpec, load_data_config, with_spacing
from dcling_jax.methods import METHODS
from dcling_jax.models.config import MODEL_CONFIGS, MODEL_PRESETS, ModelConfig, NomadConfig, model_type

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
    "goal_type": "goals are always images",
    "pairwise_test_freq": "pairwise distance tests are not part of this project",
}


@dataclasses.dataclass(frozen=True)
class DistCatConfig:
    """A range of temporal distances (in frames), as nomad.yaml's `distance:` and `action:` mappings."""

    min_dist_cat: int
    max_dist_cat: int


@dataclasses.dataclass(frozen=True)
class CheckpointConfig:
    """Checkpoints: one every `save_every_steps` optimiser steps and one at the end; the newest `keep` kept."""

    save_every_steps: int = 1000
    keep: int = 3


@dataclasses.dataclass(frozen=True)
class DistHeadInit:
    """Biases of a freshly initialised distance head (pre-training from scratch; not a public key): every hidden
    ReLU unit's `hidden_bias` and the output's `output_bias` (frames). NoMaD's small head (128 -> 32 -> 8 -> 1 in
    the small preset) started with zero biases loses all its 8-unit layer's units within the first ~150 steps,
    before the encoder carries the goal, and then predicts a constant for good (BENCHMARKS.md, the distance head).
    Hidden biases well above the pre-activations' spread (about 0.2) keep the units alive while the features
    learn (3.0: the goal encoder alone then learns the distance as fast as with a linear head); the output bias at
    the labels' middle spares the head the climb from 0. What it does in the whole model: BENCHMARKS.md."""

    hidden_bias: float
    output_bias: float


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """A training run. Defaults are the paper's fine-tuning settings where it gives them, else nomad.yaml's."""

    method: str
    datasets: dict[str, DatasetSpec]  # the entry's key is the dataset's name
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
    model: ModelConfig = dataclasses.field(default_factory=NomadConfig)  # the method's model_type's config
    print_log_freq: int = 100
    image_log_freq: int = 1000
    num_images_log: int = 8
    eval_freq: int = 1
    eval_every_steps: int = 0
    eval_fraction: float = 0.25
    eval_max_batches: int | None = None
    checkpoint: CheckpointConfig = dataclasses.field(default_factory=CheckpointConfig)
    dist_head_init: DistHeadInit | None = None  # None: the model's own initialisation

    def __post_init__(self):
        check_choice("method", self.method, tuple(METHODS))
        wanted = METHODS[self.method].model_type
        if model_type(self.model) != wanted:
            raise ConfigError(f"model: method {self.method} trains a {wanted} model, got a {type(self.model).__name__}")
        check_choice("optimizer", self.optimizer, OPTIMIZERS)
        check_choice("scheduler", self.scheduler, SCHEDULERS)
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
        """The datasets in config order, each with its metric spacing (from `data_config` where not given)."""
        return with_spacing(list(self.datasets.values()), load_data_config(self.data_config) if self.data_config else None)

    def action_stats(self) -> ActionStats:
        """Bounds of the waypoint deltas: `data_config`'s `action_stats`, else the reference's."""
        return load_data_config(self.data_config).action_stats if self.data_config else ActionStats()

    def to_dict(self) -> dict:
        """A plain mapping (JSON- and YAML-safe) that `config_from_dict` turns back into this config."""
        return dataclasses.asdict(self)


def load_config(path: str | Path, overrides: Sequence[str] = (), method: str | None = None) -> TrainConfig:
    """Read a YAML config. Each override is `dotted.key=value`, the value read as YAML (`max_steps=2`). `method`
    (the command line's `--method`) sets the method, which one protocol file per scale leaves open."""
    raw = read_yaml(path)
    presets = [o for o in overrides if o.partition("=")[0].strip() == "model"]  # `model=vint_tiny`: before routing
    try:
        for override in presets:
            apply_override(raw, override)
        raw = _route_model_keys(raw)
        for override in (o for o in overrides if o not in presets):
            apply_override(raw, override, prefix={key: "model" for key in MODEL_KEYS})
        if method is not None:
            raw["method"] = method
        if "method" not in raw:
            raise ConfigError(f"the config names no method; pass one (--method), one of {list(METHODS)}")
        return _read(raw)
    except ConfigError as err:
        raise ConfigError(f"{path}: {err}") from None


def config_from_dict(values: Mapping) -> TrainConfig:
    """A config from a mapping, for example `TrainConfig.to_dict()` stored beside a checkpoint."""
    return _read(_route_model_keys(expect_mapping(values, "")))


def _read(raw: Mapping) -> TrainConfig:
    """The config of a mapping whose architecture keys are under `model` (`_route_model_keys`), read as the
    config of the method's model."""
    retired = {k: f"{why} (a nomad.yaml key)" for k, why in NOMAD_KEYS_NOT_USED.items()}
    raw = dict(raw)
    check_choice("method", str(raw.get("method")), tuple(METHODS))
    method = METHODS[raw["method"]]
    nomad_only = {"learn_angle": "NoMaD's waypoints are (x, y) only, as the public model (learn_angle False)"}
    try:
        raw["model"] = read(MODEL_CONFIGS[method.model_type], raw.get("model", {}), "model",
                            retired=nomad_only if method.model_type == "nomad" else {})
    except ConfigError as err:
        presets = [name for name, preset in MODEL_PRESETS.items() if model_type(preset) == method.model_type]
        raise ConfigError(f"{err} (method {method.name} trains a {method.model_type} model; its presets are "
                          f"{presets})") from None
    raw.setdefault("alpha", DEFAULT_ALPHA[method.model_type])
    return read(TrainConfig, raw, extra_keys=MODEL_KEYS, retired=retired)


DEFAULT_ALPHA = {"nomad": 1e-4, "vint": 0.5, "gnm": 0.5}
"""The distance loss's weight where a config gives none: each model's public config (nomad.yaml, vint.yaml, gnm.yaml)."""


def _field_names(cls) -> list[str]:
    return [f.name for f in dataclasses.fields(cls)]


MODEL_KEYS = tuple(dict.fromkeys(k for cls in MODEL_CONFIGS.values() for k in _field_names(cls)
                                 if k not in _field_names(TrainConfig)))


def _route_model_keys(raw: Mapping) -> dict:
    """Move nomad.yaml's top-level architecture keys into the `model` mapping; a preset name (`model: small`)
    becomes that preset's keys, which top-level keys may then change."""
    raw = dict(raw)
    model = raw.pop("model", {}) or {}
    preset = isinstance(model, str)
    if preset:
        check_choice("model", model, list(MODEL_PRESETS))
        model = MODEL_PRESETS[model].to_dict()
    model = dict(expect_mapping(model, "model"))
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



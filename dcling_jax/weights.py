"""Every way weights come into this project, in one place.

Sources:
- a model checkpoint (`models/store.py`; `dcling convert` writes one): parameters, the method, the model config,
  the action statistics, and the source file's buffers when it was converted from a `.pth`;
- a training work directory or its `checkpoints/` folder (`training/checkpoint.py`): the newest step that
  restores, its EMA weights merged with the frozen ones;
- a PyTorch NoMaD `.pth` (through `convert/`, imported only then: torch is an optional extra).

`read_checkpoint` reads the first two as a `PolicyCheckpoint` (what `navigation.Policy` runs);
`read_nomad_checkpoint` and `load_nomad_params` are the same for NoMaD alone (what `dcling export-torch`
writes back); `load_init` is the pre-trained model (NoMaD, ViNT or GNM) that `dcling train --init` and the
experiments start from. Weights come back as numpy trees in the method's form (`Method.weights`: NoMaD's
parameters; ViNT's and GNM's with their BatchNorm statistics); every refusal is a UserError naming the file.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import jax
import numpy as np

from dcling_jax.actions import ActionStats
from dcling_jax.config_reader import read
from dcling_jax.errors import UserError
from dcling_jax.methods import get_method
from dcling_jax.models.config import MODEL_CONFIGS, ModelConfig, NomadConfig, model_type
from dcling_jax.models.store import is_model_checkpoint, load_buffers, load_model

DEFAULT_MAX_DEPTH_M = 10.0


@dataclasses.dataclass(frozen=True)
class PolicyCheckpoint:
    """What a checkpoint holds for inference. params: the method's weights (numpy; `Method.weights`); buffers: the
    converted source file's buffers by state_dict key (NoMaD's `pos_enc`), empty when the checkpoint keeps none."""

    method: str
    config: ModelConfig
    params: dict
    action_stats: ActionStats
    max_depth_m: float
    source: str
    buffers: dict = dataclasses.field(default_factory=dict)


def read_checkpoint(ckpt_dir: str | Path) -> PolicyCheckpoint:
    """A model checkpoint, a training work directory or its `checkpoints/` folder (newest step that restores, EMA
    weights) -> PolicyCheckpoint. Reading moves nothing: a damaged step is skipped with a warning, and only
    training sets it aside."""
    path = Path(ckpt_dir).absolute()
    if is_model_checkpoint(path):
        params, meta = load_model(path)
        if get_method(meta.method).model_type != meta.model:
            raise UserError(f"{path}/model.json: method {meta.method!r} is not a method of its model {meta.model!r}")
        max_depth_m = float(meta.extra.get("max_depth_m", DEFAULT_MAX_DEPTH_M))
        return PolicyCheckpoint(
            meta.method,
            meta.config,
            params,
            ActionStats.from_dict(meta.action_stats) if meta.action_stats else ActionStats(),  # {}: a regressor's
            max_depth_m,
            str(path),
            load_buffers(path),
        )
    return _read_training_run(path / "checkpoints" if (path / "checkpoints").is_dir() else path)


def _read_training_run(path: Path) -> PolicyCheckpoint:
    from dcling_jax.training.checkpoint import Checkpointer, CheckpointError, saved_steps

    if not path.is_dir():
        raise CheckpointError(f"{path} does not exist; give a model checkpoint or a training work directory")
    if not saved_steps(path):
        raise CheckpointError(
            f"{path} is neither a model checkpoint (no model.json) nor a training run (no checkpoints/ or step "
            "folders); give the folder `dcling convert` or `dcling train --workdir` wrote"
        )
    with Checkpointer(path, save_every_steps=1, keep=1, metadata={}) as checkpointer:
        restored = checkpointer.restore_latest(set_aside=False, weights_only=True)
    for key in ("method", "model", "action_stats"):
        if key not in restored.metadata:
            raise CheckpointError(f"checkpoint {path}/{restored.step}: metadata lacks {key!r}; was it written by `dcling train`?")
    method = get_method(restored.metadata["method"])
    params = method.merge(restored.frozen or {}, restored.state["ema"])
    weights = method.weights(params, restored.state.get("batch_stats", {}))
    max_depth_m = float(restored.metadata.get("config", {}).get("max_depth_m", DEFAULT_MAX_DEPTH_M))
    return PolicyCheckpoint(
        method.name,
        read(MODEL_CONFIGS[method.model_type], restored.metadata["model"], "model"),
        jax.tree.map(np.asarray, weights),
        ActionStats.from_dict(restored.metadata["action_stats"]),
        max_depth_m,
        f"{path}/{restored.step}",
    )


def read_nomad_checkpoint(ckpt_dir: str | Path) -> PolicyCheckpoint:
    """`read_checkpoint` of a checkpoint of method nomad or nomad_ft; any other method is refused (for
    export-torch, which writes a PyTorch NoMaD state_dict)."""
    ckpt = read_checkpoint(ckpt_dir)
    if get_method(ckpt.method).model_type != "nomad" or not get_method(ckpt.method).is_base:
        raise UserError(
            f"{ckpt.source} holds a {ckpt.method!r} model; only NoMaD checkpoints (methods nomad, nomad_ft) "
            "can be written as a PyTorch NoMaD state_dict"
        )
    return ckpt


def load_nomad_params(ckpt_dir: str | Path) -> tuple[dict, NomadConfig]:
    """NoMaD parameters (numpy tree) and config of a checkpoint of method nomad or nomad_ft."""
    ckpt = read_nomad_checkpoint(ckpt_dir)
    return ckpt.params, ckpt.config


def load_init(path: Path, model_config: ModelConfig) -> dict:
    """The pre-trained base model's weights for a run whose model config is `model_config`: NoMaD's from a .pth,
    a model checkpoint or a nomad / nomad_ft training run; ViNT's or GNM's from a model checkpoint (`dcling
    convert` of the public file) or a vint / vint_ft (gnm / gnm_ft) training run."""
    path = Path(path)
    model = model_type(model_config)
    if path.suffix in (".pth", ".pt"):
        if model != "nomad":
            raise UserError(f"--init {path}: convert the {model} file first (`dcling convert {path} DIR`) and "
                            "pass DIR")
        from convert.torch_nomad import load_state_dict, state_dict_to_params

        params, _ = state_dict_to_params(load_state_dict(path), model_config, source=str(path))
        return params
    ckpt = read_checkpoint(path)
    method = get_method(ckpt.method)
    if method.model_type != model or not method.is_base:
        raise UserError(
            f"--init {ckpt.source} holds a {ckpt.method!r} model; this run starts from a pre-trained {model} (a "
            f"checkpoint of method {model} or {model}_ft)"
        )
    if ckpt.config != model_config:
        raise UserError(
            f"--init {path} holds a {model} with model config {dataclasses.asdict(ckpt.config)}, but this run's config "
            f"asks for {dataclasses.asdict(model_config)}; make the run's model keys match the checkpoint"
        )
    return ckpt.params

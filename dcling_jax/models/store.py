"""A model checkpoint: a directory that holds everything needed to run a model, and nothing for training.

Layout: `<dir>/params/` (an orbax PyTree checkpoint of the model's variables: NoMaD's parameter tree; for
ViNT and GNM, which keep BatchNorm, `{"params": ..., "batch_stats": ...}`), `<dir>/model.json` with the
architecture (`model`: nomad, vint or gnm), the method name, the model config (`NomadConfig`, `ViNTConfig`,
`GNMConfig`), the action statistics (NoMaD's; empty for the regression models) and free-form provenance, and,
for a model converted from another framework's file, `<dir>/buffers/` (an orbax checkpoint of the source file's
entries the model does not compute with, by their keys there: NoMaD's `pos_enc`; ViNT's and GNM's unused
entries and `num_batches_tracked`), which a conversion back writes bitwise.
`dcling convert` writes one; `dcling_jax.weights` reads it (for `Policy.from_checkpoint`, `dcling train --init`,
`dcling export-torch`).

Writing is atomic: the checkpoint is built in a temporary sibling directory and renamed into place, so a
failure never leaves a partial directory behind. An existing output is replaced only by the rule of
`errors.check_output`: with `force`, and only when it is a folder exactly as `save_model` leaves it
(`is_saved_model`); a folder of the user's is never removed. The writing is `errors.atomic_directory`;
`errors.atomic_file` is the same for the commands whose output is one file (`dcling export-torch`, `dcling
export`; `check_output(..., file=True)` decides first).
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import jax
import numpy as np
import orbax.checkpoint as ocp

from dcling_jax.errors import UserError, atomic_directory, check_output
from dcling_jax.config_reader import read
from dcling_jax.models.config import MODEL_CONFIGS, ModelConfig

META_FILE = "model.json"
PARAMS_DIR = "params"
BUFFERS_DIR = "buffers"


class ModelCheckpointError(UserError):
    """A folder that is not a readable model checkpoint; the message names the file and the problem."""


@dataclasses.dataclass(frozen=True)
class ModelMeta:
    """What a model checkpoint says about itself. action_stats: {"min": [dx, dy], "max": [dx, dy]} (NoMaD's
    diffusion range; {} for ViNT and GNM). model: the architecture, a key of MODEL_CONFIGS (a model.json
    written before ViNT and GNM existed has none: NoMaD)."""

    method: str
    config: ModelConfig
    action_stats: dict
    extra: dict = dataclasses.field(default_factory=dict)
    model: str = "nomad"

    def to_json(self) -> dict:
        return {
            "model": self.model,
            "method": self.method,
            "config": dataclasses.asdict(self.config),
            "action_stats": self.action_stats,
            "extra": self.extra,
        }

    @classmethod
    def from_json(cls, data: dict) -> "ModelMeta":
        model = data.get("model", "nomad")
        if model not in MODEL_CONFIGS:
            raise ValueError(f"model {model!r} is none of {', '.join(MODEL_CONFIGS)}")
        config = read(MODEL_CONFIGS[model], data["config"], "model")
        return cls(data["method"], config, data["action_stats"], data.get("extra", {}), model)


def is_model_checkpoint(path: str | Path) -> bool:
    return (Path(path) / META_FILE).is_file()


def is_saved_model(path: str | Path) -> bool:
    """Whether `path` is a folder exactly as `save_model` leaves it: nothing but `model.json` (a JSON object
    with one key per `ModelMeta` field, `model` optional), the `params/` folder and, if buffers were kept, the `buffers/` folder.
    The test for replacing an output, so it is strict: anything else in the folder may be the user's."""
    path = Path(path)
    meta, params, buffers = path / META_FILE, path / PARAMS_DIR, path / BUFFERS_DIR
    names = {p.name for p in path.iterdir()} if path.is_dir() and not path.is_symlink() else None
    if names not in ({META_FILE, PARAMS_DIR}, {META_FILE, PARAMS_DIR, BUFFERS_DIR}):
        return False
    if meta.is_symlink() or not meta.is_file() or params.is_symlink() or not params.is_dir():
        return False
    if BUFFERS_DIR in names and (buffers.is_symlink() or not buffers.is_dir()):
        return False
    try:
        data = json.loads(meta.read_text())
    except (OSError, UnicodeDecodeError, ValueError):
        return False
    fields = {f.name for f in dataclasses.fields(ModelMeta)}
    return isinstance(data, dict) and set(data) in (fields, fields - {"model"})


def check_model_output(out_dir: str | Path, force: bool) -> bool:
    """`check_output` for a model checkpoint: True if `out_dir` is one `save_model` wrote and will be replaced."""
    return check_output(out_dir, force, what="model checkpoint", ours=is_saved_model)


def save_model(
    out_dir: str | Path, params: dict, meta: ModelMeta, force: bool = False, buffers: dict | None = None
) -> Path:
    """Write `params` and `meta` (and `buffers`, {state_dict key: array} of a converted file, if any) as a
    model checkpoint at `out_dir` (atomically). An existing `out_dir` is replaced only with `force` and only if
    `save_model` wrote it (`check_model_output`)."""
    replace = check_model_output(out_dir, force)
    params = jax.tree.map(np.asarray, params)
    with atomic_directory(out_dir, replace) as tmp:
        with ocp.PyTreeCheckpointer() as ckptr:
            ckptr.save(tmp / PARAMS_DIR, params)
            if buffers:
                ckptr.save(tmp / BUFFERS_DIR, {k: np.asarray(v) for k, v in buffers.items()})
        (tmp / META_FILE).write_text(json.dumps(meta.to_json(), indent=2))
    return Path(out_dir)


def load_meta(path: str | Path) -> ModelMeta:
    """A model checkpoint's `model.json`. A folder without one, or one that cannot be read, raises
    ModelCheckpointError naming the file and the reason."""
    path = Path(path).absolute()
    if not is_model_checkpoint(path):
        raise ModelCheckpointError(
            f"{path} is not a model checkpoint (no {META_FILE}); convert nomad.pth with `dcling convert`"
        )
    try:
        return ModelMeta.from_json(json.loads((path / META_FILE).read_text()))
    except (UnicodeDecodeError, ValueError, KeyError, TypeError) as err:
        raise ModelCheckpointError(
            f"{path / META_FILE}: not the model description dcling-jax writes ({_reason(err)}); "
            "convert or save the model again"
        ) from err


def load_model(path: str | Path) -> tuple[dict, ModelMeta]:
    """Read a model checkpoint -> (variables as numpy arrays, meta). A folder without `model.json`, or whose
    `model.json` or `params/` cannot be read, raises ModelCheckpointError naming the file and the reason."""
    path = Path(path).absolute()
    meta = load_meta(path)
    try:
        with ocp.PyTreeCheckpointer() as ckptr:
            params = ckptr.restore(path / PARAMS_DIR)
    except Exception as err:  # orbax and tensorstore raise many types for missing or damaged files
        raise ModelCheckpointError(
            f"{path / PARAMS_DIR}: the parameters cannot be read ({_reason(err)}); convert or save the model again"
        ) from err
    return jax.tree.map(np.asarray, params), meta


def load_buffers(path: str | Path) -> dict[str, np.ndarray]:
    """The source file's buffers a model checkpoint keeps ({state_dict key: array}); {} for one without them
    (models not converted from a file, or converted before buffers were kept). An unreadable `buffers/`
    raises ModelCheckpointError."""
    folder = Path(path).absolute() / BUFFERS_DIR
    if not folder.is_dir():
        return {}
    try:
        with ocp.PyTreeCheckpointer() as ckptr:
            buffers = ckptr.restore(folder)
    except Exception as err:  # orbax and tensorstore raise many types for missing or damaged files
        raise ModelCheckpointError(
            f"{folder}: the buffers cannot be read ({_reason(err)}); convert the model again"
        ) from err
    return {k: np.asarray(v) for k, v in buffers.items()}


def _reason(err: Exception, limit: int = 200) -> str:
    """The error's type and the first line of its message, cut to `limit` characters."""
    lines = str(err).strip().splitlines()
    return f"{type(err).__name__}: {lines[0][:limit]}" if lines else type(err).__name__

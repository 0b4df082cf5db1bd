"""A model checkpoint: a directory that holds everything needed to run a model, and nothing for training.

Layout: `<dir>/params/` (an orbax PyTree checkpoint of the parameter tree) and `<dir>/model.json` with the
method name, the model config (`NomadConfig`), the action statistics and free-form provenance. `dcling convert`
writes one; `Policy.from_checkpoint` and `dcling train --init` read it.

Writing is atomic: the checkpoint is built in a temporary sibling directory and renamed into place, so a
failure never leaves a partial directory behind.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import shutil
import tempfile
from pathlib import Path

import jax
import numpy as np
import orbax.checkpoint as ocp

from dcling_jax.models.config import NomadConfig

META_FILE = "model.json"
PARAMS_DIR = "params"


@dataclasses.dataclass(frozen=True)
class ModelMeta:
    """What a model checkpoint says about itself. action_stats: {"min": [dx, dy], "max": [dx, dy]}."""

    method: str
    config: NomadConfig
    action_stats: dict
    extra: dict = dataclasses.field(default_factory=dict)

    def to_json(self) -> dict:
        return {
            "method": self.method,
            "config": self.config.to_dict(),
            "action_stats": self.action_stats,
            "extra": self.extra,
        }

    @classmethod
    def from_json(cls, data: dict) -> "ModelMeta":
        return cls(data["method"], NomadConfig.from_dict(data["config"]), data["action_stats"], data.get("extra", {}))


def is_model_checkpoint(path: str | Path) -> bool:
    return (Path(path) / META_FILE).is_file()


@contextlib.contextmanager
def atomic_directory(out_dir: str | Path, force: bool = False):
    """Yield a temporary directory that becomes `out_dir` only if the block succeeds."""
    out_dir = Path(out_dir).absolute()
    if out_dir.exists() and not force:
        raise FileExistsError(f"{out_dir} already exists; choose another directory or pass --force to replace it")
    out_dir.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out_dir.name}.tmp-", dir=out_dir.parent))
    try:
        yield tmp
        if out_dir.exists():
            shutil.rmtree(out_dir)
        tmp.rename(out_dir)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp)


def save_model(out_dir: str | Path, params: dict, meta: ModelMeta, force: bool = False) -> Path:
    """Write `params` and `meta` as a model checkpoint at `out_dir` (atomically)."""
    params = jax.tree.map(np.asarray, params)
    with atomic_directory(out_dir, force) as tmp:
        with ocp.PyTreeCheckpointer() as ckptr:
            ckptr.save(tmp / PARAMS_DIR, params)
        (tmp / META_FILE).write_text(json.dumps(meta.to_json(), indent=2))
    return Path(out_dir)


def load_model(path: str | Path) -> tuple[dict, ModelMeta]:
    """Read a model checkpoint -> (params as numpy arrays, meta)."""
    path = Path(path).absolute()
    if not is_model_checkpoint(path):
        raise FileNotFoundError(f"{path} is not a model checkpoint (no {META_FILE}); convert nomad.pth with `dcling convert`")
    meta = ModelMeta.from_json(json.loads((path / META_FILE).read_text()))
    with ocp.PyTreeCheckpointer() as ckptr:
        params = ckptr.restore(path / PARAMS_DIR)
    return jax.tree.map(np.asarray, params), meta

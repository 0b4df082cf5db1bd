"""The one tiny model of the tests: its config, random parameters, a random training batch, a model checkpoint.

`TINY` is the tiny model preset, the architecture of `experiments/configs/finetune_tiny.yaml` (checked by
tests/training/test_config.py), so the model functions, train steps and policies of every test compile for one
set of shapes. `BATCH` is those configs' batch size. Parameters are numpy draws into the shapes of
`jax.eval_shape(model.init)` (`Method.random_params`), which compiles nothing.

Shapes: images (B, T, H, W, 3) uint8 with T = TINY.num_obs_frames and (W, H) = TINY.image_size; depth
(B, T, H, W) in [0, 1]; actions (B, 8, 2), cumulative, in normalised units.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from dcling_jax.actions import NOMAD_ACTION_STATS
from dcling_jax.data import synthetic
from dcling_jax.methods import get_method
from dcling_jax.models.config import MODEL_PRESETS, NomadConfig
from dcling_jax.models.store import ModelMeta, save_model

TINY = MODEL_PRESETS["tiny"]
BATCH = 4


def random_params(method_name: str, seed: int, config: NomadConfig = TINY) -> dict:
    """Random parameters of `method_name`; D-CLING's zero projections random too (as after training)."""
    return get_method(method_name).random_params(config, seed)


def random_batch(seed: int, batch: int = BATCH, config: NomadConfig = TINY) -> dict[str, np.ndarray]:
    """A training batch as the data loader gives it: every goal and action present (`data.synthetic.random_batch`)."""
    return synthetic.random_batch(config, batch, seed)


def write_tiny_checkpoint(path: Path, method_name: str, seed: int = 0, extra: dict | None = None) -> Path:
    """A random model of `method_name` with the TINY config, saved as a model checkpoint at `path`."""
    meta = ModelMeta(method_name, TINY, NOMAD_ACTION_STATS.to_dict(), extra or {})
    return save_model(path, random_params(method_name, seed), meta)

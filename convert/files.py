"""Conversion of files: a public NoMaD `.pth` into a model checkpoint (`dcling convert`), and NoMaD parameters
back into a `.pth` (`dcling export-torch`, which reads the checkpoint through `dcling_jax.weights`).

The model checkpoint keeps the file's `pos_enc` buffer (`models/store.py`, `buffers/`), so exporting it gives
back every tensor the forward pass uses and the buffer bit for bit.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from convert.torch_nomad import load_state_dict, params_to_state_dict, state_dict_buffers, state_dict_to_params
from dcling_jax.actions import NOMAD_ACTION_STATS
from dcling_jax.models.config import NomadConfig
from dcling_jax.errors import atomic_file
from dcling_jax.models.store import ModelMeta, check_model_output, save_model


def convert_file(pth: Path, out_dir: Path, force: bool = False) -> dict:
    """nomad.pth -> model checkpoint at out_dir, its buffers kept. Returns the conversion report. An existing
    out_dir is replaced only with `force` and only if it is a model checkpoint (`store.check_model_output`),
    checked before the conversion starts."""
    pth = Path(pth)
    check_model_output(out_dir, force)
    config = NomadConfig()
    state = load_state_dict(pth)
    params, report = state_dict_to_params(state, config, source=str(pth))
    meta = ModelMeta("nomad", config, NOMAD_ACTION_STATS.to_dict(), {"converted_from": pth.name, **report})
    save_model(out_dir, params, meta, force=force, buffers=state_dict_buffers(state, config))
    return report


def write_pth(out: Path, params: dict, config: NomadConfig, buffers: dict[str, np.ndarray] | None = None) -> Path:
    """NoMaD parameters (and the buffers a converted checkpoint kept) -> a .pth state_dict at `out`, written
    atomically. Whether an existing `out` may be replaced is the caller's decision: `errors.check_output(out,
    force, ours=torch_nomad.is_torch_archive, file=True)` first."""
    import torch

    state = params_to_state_dict(params, config, buffers)
    with atomic_file(out) as tmp:
        torch.save(state, tmp)
    return Path(out)

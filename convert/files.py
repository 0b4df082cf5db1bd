"""Conversion of files: a public NoMaD `.pth`, ViNT or GNM checkpoint into a model checkpoint (`dcling convert`),
and a model checkpoint back into a `.pth` state_dict (`dcling export-torch`, which reads NoMaD through
`dcling_jax.weights`).

What a file holds is told from the classes its pickle names, read without unpickling (`identify`): the public
ViNT and GNM training checkpoints pickle the model object (`vint_train.models.vint.vint.ViNT`,
`vint_train.models.gnm.gnm.GNM`) and are read by the allow-list reader (`convert.torch_pickle`); anything else goes
to the NoMaD reader (`torch.load(weights_only=True)`), whose errors name what is wrong with the file.

The model checkpoint keeps the entries the model does not compute with (`models/store.py`, `buffers/`: NoMaD's
`pos_enc`; ViNT's and GNM's unused template layers, heads and `num_batches_tracked`), and for ViNT and GNM the
file's entry order, shapes and dtypes, so exporting it gives back every tensor of the source bit for bit.
"""

from __future__ import annotations

import zipfile
from pathlib import Path

import numpy as np

from convert.torch_nomad import ConversionError, load_state_dict, params_to_state_dict, state_dict_buffers, state_dict_to_params
from convert.torch_pickle import CheckpointReadError, pickle_globals, read_model_state_dict
from dcling_jax.actions import NOMAD_ACTION_STATS
from dcling_jax.errors import atomic_file
from dcling_jax.models.config import MODEL_CONFIGS, NomadConfig
from dcling_jax.models.store import ModelMeta, check_model_output, save_model

MODEL_NAMES = {"nomad": "NoMaD", "vint": "ViNT", "gnm": "GNM"}
PUBLIC_CLASSES = {"ViNT": "vint", "GNM": "gnm"}  # the public model classes' names -> our model names


def identify(pth: Path) -> str:
    """"vint" or "gnm" for a file whose pickle names the public model class (a whole-model training checkpoint),
    else "nomad". Reads the pickle's opcodes only: nothing is unpickled."""
    try:
        globals_, _ = pickle_globals(pth)
    except (OSError, zipfile.BadZipFile, ValueError, EOFError):
        return "nomad"  # not a readable torch zip: the NoMaD reader says what it is
    found = {PUBLIC_CLASSES[g.rsplit(".", 1)[-1]] for g in globals_ if g.rsplit(".", 1)[-1] in PUBLIC_CLASSES}
    return found.pop() if len(found) == 1 else "nomad"


def convert_file(pth: Path, out_dir: Path, force: bool = False, model: str | None = None) -> dict:
    """A NoMaD .pth, or a public ViNT / GNM checkpoint -> model checkpoint at out_dir. `model` (nomad, vint,
    gnm), when given, is what the file must hold. Returns the conversion report, with `model` what was found. An
    existing out_dir is replaced only with `force` and only if it is a model checkpoint
    (`store.check_model_output`), checked before the conversion starts."""
    pth = Path(pth)
    check_model_output(out_dir, force)
    found = identify(pth)
    if model is not None and found != model:
        holds = "a NoMaD state_dict or another file" if found == "nomad" else f"a {MODEL_NAMES[found]} training checkpoint"
        raise ConversionError(f"{pth}: holds {holds}, not the {MODEL_NAMES[model]} checkpoint asked for; pass the "
                              f"{MODEL_NAMES[model]} file, or leave the model out to convert what the file holds")
    if found == "nomad":
        config = NomadConfig()
        state = load_state_dict(pth)
        params, report = state_dict_to_params(state, config, source=str(pth))
        meta = ModelMeta("nomad", config, NOMAD_ACTION_STATS.to_dict(), {"converted_from": pth.name, **report})
        save_model(out_dir, params, meta, force=force, buffers=state_dict_buffers(state, config))
        return {"model": found, **report}
    from convert.nfm_layout import state_dict_to_variables

    try:
        model_class, state = read_model_state_dict(pth)
    except CheckpointReadError as err:
        raise ConversionError(str(err)) from None
    variables, kept, report = state_dict_to_variables(state, found, source=str(pth))
    meta = ModelMeta(found, MODEL_CONFIGS[found](), {}, {"converted_from": pth.name, "model_class": model_class, **report},
                     model=found)
    save_model(out_dir, variables, meta, force=force, buffers=kept)
    return {"model": found, "model_class": model_class, "entries": len(state), **report}


def nfm_state_dict(variables: dict, meta: ModelMeta, kept: dict) -> dict[str, np.ndarray]:
    """The state_dict (numpy arrays, the source file's order) of a ViNT / GNM model checkpoint's variables, its
    kept entries and the layout its model.json recorded."""
    from convert.nfm_layout import variables_to_state_dict

    layout = meta.extra.get("torch_layout")
    if not layout:
        raise ConversionError(f"this {MODEL_NAMES[meta.model]} checkpoint does not record its source file's "
                              "layout (model.json extra.torch_layout); convert the file again")
    return variables_to_state_dict(variables, kept, layout, meta.model)


def write_pth(out: Path, state: dict) -> Path:
    """A state_dict ({key: numpy array or torch tensor}) -> a .pth at `out`, written atomically. Whether an
    existing `out` may be replaced is the caller's decision: `errors.check_output(out, force,
    ours=torch_nomad.is_torch_archive, file=True)` first."""
    import torch

    # np.require, not np.ascontiguousarray, which makes a 0-d array (num_batches_tracked) 1-d
    tensors = {k: v if isinstance(v, torch.Tensor) else torch.from_numpy(np.require(v, requirements="C")) for k, v in state.items()}
    with atomic_file(out) as tmp:
        torch.save(tensors, tmp)
    return Path(out)


def write_nomad_pth(out: Path, params: dict, config: NomadConfig, buffers: dict[str, np.ndarray] | None = None) -> Path:
    """NoMaD parameters (and the buffers a converted checkpoint kept) -> a .pth state_dict at `out` (`write_pth`)."""
    return write_pth(out, params_to_state_dict(params, config, buffers))

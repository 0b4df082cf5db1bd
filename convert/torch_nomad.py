"""PyTorch NoMaD checkpoints <-> Flax parameters. The only module of the project that imports torch.

`load_state_dict(path)` reads a `.pth` safely (`weights_only=True`: a checkpoint is untrusted input) into numpy
arrays of the tensors' own dtypes; `state_dict_to_params` converts strictly: every key consumed or knowingly
dropped (`sa_layer.*`, both `_fc` heads), every shape checked against `NoMaD.init`, every value floating point
and finite (float16, bfloat16 and float64 are cast to float32, and the report says so), `pos_enc` checked
against its sinusoid table. `state_dict_buffers` gives that checked buffer for the model checkpoint to keep.
`params_to_state_dict` goes back to a state_dict that the public code loads with `strict=True`, with the kept
buffer written back bitwise (recomputed where none was kept).
"""

from __future__ import annotations

import collections
import zipfile
from pathlib import Path

import jax
import jax.numpy as jnp
import ml_dtypes
import numpy as np

from convert.layout import POS_ENC_KEY, Entry, to_flax, to_torch, torch_layout
from convert.torch_pickle import pickle_globals
from dcling_jax.errors import UserError
from dcling_jax.models.config import NomadConfig
from dcling_jax.models.nomad import init_params
from dcling_jax.nn.transformer import sinusoid_table

POS_ENC_ATOL = 1e-6
MAX_LISTED = 8


class ConversionError(UserError, ValueError):
    """A checkpoint that cannot be converted; the message names the file and what is wrong with it."""


def listing(items: list[str]) -> str:
    """The first MAX_LISTED items, comma-separated, and how many more."""
    shown = ", ".join(items[:MAX_LISTED])
    return shown + (f" and {len(items) - MAX_LISTED} more" if len(items) > MAX_LISTED else "")


def problems(*groups: tuple[str, list[str]]) -> list[str]:
    """(what, items) -> "N what: listing" for each group that has items."""
    return [f"{len(items)} {what}: {listing(items)}" for what, items in groups if items]


def _torch_archive_root(path: Path) -> str | None:
    """The one top folder of a torch.save zip file (it holds `data.pkl` and `version`), or None if `path` is not
    one."""
    if not path.is_file() or not zipfile.is_zipfile(path):
        return None
    try:
        with zipfile.ZipFile(path) as zf:
            names = set(zf.namelist())
    except (zipfile.BadZipFile, OSError):
        return None
    roots = {n.split("/", 1)[0] for n in names}
    root = roots.pop() if len(roots) == 1 else None
    return root if root is not None and {f"{root}/data.pkl", f"{root}/version"} <= names else None


def is_torch_archive(path: str | Path) -> bool:
    """Whether `path` is a regular file in torch.save's zip format: what `dcling export-torch --force` may
    replace, and what tells a zip that is not a torch file from a damaged checkpoint."""
    return _torch_archive_root(Path(path)) is not None


def load_state_dict(path: str | Path) -> dict[str, np.ndarray]:
    """Read a NoMaD `.pth` (a plain state_dict) into numpy arrays of the tensors' own dtypes, with clear errors.
    The values are checked by `state_dict_to_params`; here only what has no array form is refused."""
    import torch

    path = Path(path)
    if path.is_dir():
        raise ConversionError(f"{path}: is a directory; a .pth file is expected (the state_dict saved with torch.save)")
    if not path.exists():
        raise ConversionError(f"{path}: no such file")
    if not path.is_file():
        raise ConversionError(f"{path}: not a regular file (a device, pipe or socket); a .pth file is expected")
    try:
        obj = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:  # torch raises several types for damaged or unsafe files
        raise ConversionError(_describe_load_failure(path, err)) from err
    if isinstance(obj, dict) and "model" in obj and not all(hasattr(v, "shape") for v in obj.values()):
        raise ConversionError(_vint_message(path))
    if not isinstance(obj, dict) or not all(isinstance(v, torch.Tensor) for v in obj.values()):
        kind = type(obj).__name__
        raise ConversionError(
            f"{path}: expected a state_dict (a dict of tensors, as the public nomad.pth is), got a {kind}"
            + (" with non-tensor values" if isinstance(obj, dict) else "")
            + ". Pass the model's state_dict file."
        )
    state = {k: _as_array(v) for k, v in obj.items()}
    unreadable = [f"{k} ({v.dtype}, {v.layout}, on {v.device})" for k, v in obj.items() if state[k] is None]
    if unreadable:
        raise ConversionError(
            f"{path}: {len(unreadable)} tensor(s) cannot be read as dense arrays: {listing(unreadable)}. "
            "A NoMaD checkpoint holds ordinary dense float tensors; save the model's state_dict again."
        )
    if state and all(k.startswith("module.") for k in state):
        state = {k[len("module."):]: v for k, v in state.items()}
    return state


def _as_array(tensor) -> np.ndarray | None:
    """A tensor's values as a numpy array of its own dtype (bfloat16 and float8 as their `ml_dtypes` types), or
    None for what has none: sparse, meta (no data) and quantised tensors, dtypes numpy cannot hold."""
    import torch

    if tensor.layout != torch.strided or tensor.is_meta or tensor.is_quantized:
        return None
    tensor = tensor.detach().cpu()
    name = str(tensor.dtype).removeprefix("torch.")
    if tensor.is_floating_point() and not hasattr(np, name) and hasattr(ml_dtypes, name):
        return tensor.float().numpy().astype(getattr(ml_dtypes, name))  # exact: float32 holds every such value
    try:
        return tensor.numpy()
    except TypeError:  # complex32, packed float4, bit types
        return None


def _vint_message(path: Path) -> str:
    """Which whole-model checkpoint this is, as far as the safe reader (`convert.torch_pickle`) can tell."""
    from convert.torch_pickle import CheckpointReadError, read_model_state_dict

    try:
        model_class, state = read_model_state_dict(path)
        found = (f"a ViNT/GNM-style training checkpoint of a {model_class} ({len(state)} state_dict entries, read "
                 "without running its code)")
    except CheckpointReadError as err:
        found = f"a ViNT/GNM-style checkpoint (a dict whose 'model' entry is a pickled module) that the safe reader refuses ({err})"
    return (
        f"{path}: this is {found}, not a NoMaD state_dict. `dcling convert --model vint` (or gnm) converts "
        "the public ViNT and GNM checkpoints into model checkpoints, but only NoMaD runs as a policy and starts "
        "training so far; NoMaD's released nomad.pth is a plain state_dict, and for your own training output save "
        "`model.state_dict()`."
    )


def _first_line(err: Exception) -> str:
    lines = str(err).strip().splitlines()
    return lines[0] if lines else type(err).__name__


def _describe_load_failure(path: Path, err: Exception) -> str:
    if not zipfile.is_zipfile(path):
        return (
            f"{path}: not a readable PyTorch checkpoint (torch.load with weights_only=True raised "
            f"{type(err).__name__}). The file may be truncated or not a torch file (download or copy it again), "
            "or a pickle of arbitrary objects, which is refused because loading it could run code; a NoMaD "
            "checkpoint is a dict of tensors saved with torch.save."
        )
    if not is_torch_archive(path):
        return (
            f"{path}: not a PyTorch checkpoint: a zip archive without the data.pkl that torch.save writes. "
            "A NoMaD checkpoint is a dict of tensors saved with torch.save; pass that .pth file."
        )
    try:
        globals_, strings = pickle_globals(path)
    except (zipfile.BadZipFile, ValueError, EOFError) as inner:
        return f"{path}: damaged PyTorch checkpoint ({type(inner).__name__}: {_first_line(inner)}); copy it again."
    if "model" in strings and any(not g.startswith(("torch.", "collections.")) for g in globals_):
        return _vint_message(path)
    classes = sorted(g for g in globals_ if not g.startswith(("torch._utils", "collections.OrderedDict")))
    return (
        f"{path}: refused to load with weights_only=True: the pickle references {listing(classes) or 'objects'} "
        f"({type(err).__name__}). A NoMaD checkpoint is a plain dict of tensors; a file that needs arbitrary "
        "classes could run code when loaded."
    )


def _expected_shapes(config: NomadConfig) -> dict[tuple[str, ...], tuple[int, ...]]:
    shapes = jax.eval_shape(lambda: init_params(config, jax.random.key(0)))
    flat = jax.tree_util.tree_flatten_with_path(shapes)[0]
    return {tuple(k.key for k in path): tuple(leaf.shape) for path, leaf in flat}


def _unflatten(flat: dict[tuple[str, ...], np.ndarray]) -> dict:
    tree: dict = {}
    for path, value in flat.items():
        node = tree
        for p in path[:-1]:
            node = node.setdefault(p, {})
        node[path[-1]] = value
    return tree


def state_dict_to_params(
    state: dict[str, np.ndarray], config: NomadConfig = NomadConfig(), source: str = "state_dict"
) -> tuple[dict, dict]:
    """Convert strictly -> (Flax params, report). The report lists the dropped keys by group, the checked
    buffers (`buffers`, kept by `state_dict_buffers`) and, under `cast_to_float32`, how many tensors of each other
    floating dtype were cast to float32."""
    layout = {e.key: e for e in torch_layout(config)}
    missing = [k for k in layout if k not in state]
    unexpected = [k for k in state if k not in layout]
    wrong = [
        f"{k} {tuple(state[k].shape)} (expected {layout[k].shape})"
        for k in layout
        if k in state and tuple(state[k].shape) != layout[k].shape
    ]
    found = problems(("missing key(s)", missing), ("unexpected key(s)", unexpected), ("wrong shape(s)", wrong))
    if found:
        raise ConversionError(
            f"{source}: does not match the NoMaD architecture "
            f"(encoding_size {config.encoding_size}, context_size {config.context_size}, "
            f"down_dims {list(config.down_dims)}): " + "; ".join(found) + ". "
            "Check that the file is a NoMaD checkpoint and that the model config matches the one it was trained with."
        )
    not_float = [f"{k} ({state[k].dtype})" for k in layout if not jnp.issubdtype(state[k].dtype, jnp.floating)]
    if not_float:
        raise ConversionError(
            f"{source}: {len(not_float)} tensor(s) are not floating point: {listing(not_float)}. NoMaD's weights "
            "are float tensors (float32; float16, bfloat16 and float64 are cast), so the file is damaged or not NoMaD."
        )
    cast = collections.Counter(str(state[k].dtype) for k in layout if state[k].dtype != np.float32)
    with np.errstate(over="ignore"):  # a float64 value beyond float32's range becomes inf, refused just below
        values = {k: np.asarray(state[k], np.float32) for k in layout}
    not_finite = [k for k, v in values.items() if not np.isfinite(v).all()]
    if not_finite:
        raise ConversionError(
            f"{source}: {len(not_finite)} tensor(s) hold NaN or infinite values (as float32): {listing(not_finite)}. "
            "The file is damaged or comes from a diverged training run; use another checkpoint."
        )
    pos_enc = np.asarray(sinusoid_table(config.num_obs_frames + 1, config.encoding_size))
    err = float(np.max(np.abs(values[POS_ENC_KEY] - pos_enc)))
    atol = max(POS_ENC_ATOL, float(jnp.finfo(state[POS_ENC_KEY].dtype).eps))  # the table rounded to the file's dtype
    if err > atol:
        raise ConversionError(
            f"{source}: {POS_ENC_KEY} differs from the sinusoid table by {err:.3g} (> {atol:.3g}); "
            "the positional encoding is a constant of the architecture, so the file is damaged or not NoMaD."
        )
    flat: dict[tuple[str, ...], np.ndarray] = {}
    for e in layout.values():
        if e.kind == "param":
            for path, value in to_flax(e.key, values[e.key], config.mha_num_attention_heads):
                flat[path] = np.ascontiguousarray(value, dtype=np.float32)
    expected = _expected_shapes(config)
    mismatched = [f"{'/'.join(p)} {flat[p].shape} vs {s}" for p, s in expected.items() if p not in flat or flat[p].shape != s]
    if mismatched or len(flat) != len(expected):
        raise ConversionError(f"{source}: converted parameters do not match NoMaD.init: {listing(mismatched)}")
    dropped = collections.defaultdict(list)
    for e in layout.values():
        if e.kind == "unused":
            dropped[e.key.split(".")[1] if "sa_layer" in e.key else e.key.rsplit(".", 1)[0]].append(e.key)
    report = {
        "dropped": {k: len(v) for k, v in dropped.items()},
        "buffers": [e.key for e in layout.values() if e.kind == "buffer"],
        "pos_enc_max_error": err,
        "cast_to_float32": dict(cast),
    }
    return _unflatten(flat), report


def state_dict_buffers(state: dict[str, np.ndarray], config: NomadConfig = NomadConfig()) -> dict[str, np.ndarray]:
    """The state_dict's buffers (`pos_enc`) as float32 arrays by key: what a model checkpoint keeps so that
    `params_to_state_dict` gives them back bitwise. For a state that `state_dict_to_params` accepted (which
    checks them against the sinusoid table)."""
    return {e.key: np.ascontiguousarray(state[e.key], dtype=np.float32) for e in torch_layout(config) if e.kind == "buffer"}


def params_to_state_dict(
    params: dict, config: NomadConfig = NomadConfig(), buffers: dict[str, np.ndarray] | None = None
) -> "collections.OrderedDict":
    """Flax params -> an OrderedDict of torch tensors in the reference's key order, loadable with strict=True.

    `pos_enc` is the converted file's buffer where `buffers` (`state_dict_buffers`) holds it, bit for bit,
    else the sinusoid table computed by this machine's torch (which can differ from another CPU's by an ulp).
    Entries the forward pass never uses get well-defined values: `sa_layer.*` a copy of transformer layer 0
    (what torch's deep copy of the template holds at construction), the `_fc` heads zeros.
    """
    import torch

    heads = config.mha_num_attention_heads
    buffers = buffers or {}
    out = collections.OrderedDict()
    for e in torch_layout(config):
        if e.kind == "buffer" and e.key in buffers:
            value = np.asarray(buffers[e.key])
        elif e.kind == "buffer":
            value = _torch_pos_enc(config.num_obs_frames + 1, config.encoding_size)
        elif "sa_layer." in e.key:
            value = to_torch(e.key.replace("sa_layer.", "sa_encoder.layers.0."), params, heads)
        elif e.kind == "unused":
            value = np.zeros(e.shape, np.float32)
        else:
            value = to_torch(e.key, params, heads)
        _check_shape(e, value)
        out[e.key] = torch.from_numpy(np.ascontiguousarray(value, dtype=np.float32))
    return out


def _torch_pos_enc(length: int, dim: int) -> np.ndarray:
    """The positional-encoding buffer exactly as the reference constructs it (torch float32 arithmetic)."""
    import math

    import torch

    position = torch.arange(0, length, dtype=torch.float).unsqueeze(1)
    div_term = torch.exp(torch.arange(0, dim, 2).float() * (-math.log(10000.0) / dim))
    table = torch.zeros(length, dim)
    table[:, 0::2] = torch.sin(position * div_term)
    table[:, 1::2] = torch.cos(position * div_term)
    return table.unsqueeze(0).numpy()


def _check_shape(entry: Entry, value: np.ndarray) -> None:
    if tuple(value.shape) != entry.shape:
        raise ConversionError(f"parameter for {entry.key} has shape {value.shape}, expected {entry.shape}")

"""The correspondence between the public ViNT and GNM state_dicts and the Flax variables of
`dcling_jax.models.vint.ViNT` and `dcling_jax.models.gnm.GNM`.

ViNT: NoMaD's mapping (`convert.layout.to_flax`: EfficientNet, attention, linear layers), plus the BatchNorms'
running_mean / running_var -> `batch_stats` `mean` / `var`. Not used by the forward pass, so not converted:
`decoder.sa_layer.*` (the template layer the transformer copies), both EfficientNet `_fc` heads, and
`decoder.positional_encoding.pos_enc` (the model computes the sinusoid table).

GNM encoders (`obs_mobilenet`, `goal_mobilenet`; torchvision's `features[i]`):
- `<enc>.<i>.0.weight` / `<enc>.<i>.1.*` (i = 0, the stem, and 18, the last 1x1 conv) -> `<enc>/features_<i>/conv`
  and `/bn`;
- block i (1..17): `<enc>.<i>.conv.<j>...`, j counting expand (when the block has one), depthwise (each a conv
  and a BatchNorm), then the projection's conv and its BatchNorm -> `features_<i>/{expand,depthwise,project}/{conv,bn}`.
The heads' keys map mechanically (`compress_goal.2.weight` -> `compress_goal_2/kernel`).

Values: Conv2d (O, I, kh, kw) -> kernel (kh, kw, I, O) (depthwise (C, 1, 3, 3) -> (3, 3, 1, C)); Linear (O, I)
-> kernel (I, O); BatchNorm weight / bias -> params `scale` / `bias`, running_mean / running_var -> `batch_stats`
`mean` / `var`. `num_batches_tracked` has no Flax counterpart (the momentum is fixed) and is not converted.

Files: `state_dict_to_variables` converts strictly (every entry mapped to a leaf of a fresh `init` of the public
config with its shape, or kept as it is: the entries above that are not converted; every leaf filled; values
floating point and finite); `variables_to_state_dict` goes back. The way back is the way there run on element
indices: each entry's index array goes through the same mapping, which only moves elements, so it says where
every Flax element came from and the inverse is exact (bitwise) by construction, with no second mapping to keep
in step.
"""

from __future__ import annotations

import collections
import dataclasses
import re

import jax
import numpy as np

from convert import layout
from convert.torch_nomad import ConversionError, listing, problems
from dcling_jax.models.config import GNMConfig, ViNTConfig
from dcling_jax.models.gnm import GNM
from dcling_jax.models.vint import ViNT
from dcling_jax.nn.mobilenet import block_settings

MODELS = {"vint": (ViNT, ViNTConfig), "gnm": (GNM, GNMConfig)}  # the public class's name, lower case

GNM_ENCODERS = ("obs_mobilenet", "goal_mobilenet")
VINT_UNUSED = (r"^decoder\.sa_layer\.", r"^(obs|goal)_encoder\._fc\.", r"^decoder\.positional_encoding\.pos_enc$")
BN_LEAVES = {"weight": ("params", "scale"), "bias": ("params", "bias"), "running_mean": ("batch_stats", "mean"),
             "running_var": ("batch_stats", "var")}


def _block_part(block: int, j: int) -> tuple[str, ...]:
    """Flax path of `conv.<j>` in inverted-residual block `block` (1-based, as torchvision's features index)."""
    parts = ["expand"] if block_settings()[block - 1][3] != 1 else []
    parts += ["depthwise", ("project", "conv"), ("project", "bn")]
    part = parts[j]
    return part if isinstance(part, tuple) else (part,)


def vint_to_flax(key: str, value: np.ndarray, num_heads: int) -> list[tuple[str, tuple[str, ...], np.ndarray]]:
    """One ViNT torch entry -> its (collection, Flax path, array) items (none for an unused one or
    `num_batches_tracked`; three for a packed attention projection)."""
    leaf = key.rsplit(".", 1)[-1]
    if any(re.match(p, key) for p in VINT_UNUSED) or leaf == "num_batches_tracked":
        return []
    if leaf in ("running_mean", "running_var"):
        module = layout.module_path(key.rsplit(".", 1)[0])
        return [("batch_stats", module + (BN_LEAVES[leaf][1],), value)]
    return [("params", path, array) for path, array in layout.to_flax(key, value, num_heads)]


def gnm_to_flax(key: str, value: np.ndarray) -> list[tuple[str, tuple[str, ...], np.ndarray]]:
    """One GNM torch entry -> its (collection, Flax path, array) item (none for `num_batches_tracked`)."""
    parts = key.split(".")
    leaf = parts[-1]
    if leaf == "num_batches_tracked":
        return []
    if parts[0] not in GNM_ENCODERS:  # the heads: Linear layers inside nn.Sequential
        path = layout.module_path(key.rsplit(".", 1)[0])
        return [("params", path + ("kernel",), value.T) if leaf == "weight" else ("params", path + ("bias",), value)]
    encoder, index = parts[0], int(parts[1])
    if parts[2] == "conv":  # an inverted-residual block
        module = _block_part(index, int(parts[3]))
        rest = parts[4:-1]
    else:  # the stem or the last conv: <enc>.<i>.<0 conv | 1 bn>.<leaf>
        module, rest = (), parts[2:-1]
    if rest:  # inside a Conv2dNormActivation: 0 = conv, 1 = bn
        module = module + (("conv", "bn")[int(rest[0])],)
    path = (encoder, f"features_{index}") + module
    if path[-1] == "conv":
        return [("params", path + ("kernel",), value.transpose(2, 3, 1, 0))]
    collection, name = BN_LEAVES[leaf]
    return [(collection, path + (name,), value)]


def attention_heads(config) -> int:
    """ViNT's attention head count (GNM has no attention: 0)."""
    return getattr(config, "mha_num_attention_heads", 0)


def to_flax(key: str, value: np.ndarray, model: str, num_heads: int = 4) -> list[tuple[str, tuple[str, ...], np.ndarray]]:
    """One entry of a `model` (vint, gnm) state_dict -> its (collection, Flax path, array) items."""
    return vint_to_flax(key, value, num_heads) if model == "vint" else gnm_to_flax(key, value)


def expected_shapes(model: str, config) -> dict[tuple[str, ...], tuple[int, ...]]:
    """(collection, *path) -> shape of every variable of a fresh `init` of `model` with `config`."""
    module = MODELS[model][0](config)
    w, h = config.image_size
    obs = jax.ShapeDtypeStruct((1, config.num_obs_frames, h, w, 3), np.float32)
    goal = jax.ShapeDtypeStruct((1, h, w, 3), np.float32)
    shapes = jax.eval_shape(module.init, jax.random.key(0), obs, goal)
    return {tuple(k.key for k in path): tuple(leaf.shape)
            for path, leaf in jax.tree_util.tree_flatten_with_path(dict(shapes))[0]}


def state_dict_to_variables(state: dict[str, np.ndarray], model: str, source: str) -> tuple[dict, dict, dict]:
    """A public ViNT / GNM state_dict (`model`), checked strictly against the public config -> (Flax variables,
    the entries kept as they are (by key), report). The report: `torch_layout` (every entry's key, shape and
    dtype in the file's order, what `variables_to_state_dict` writes back), `kept` (how many entries were kept),
    `cast_to_float32` (tensors of other floating dtypes, by dtype)."""
    config = MODELS[model][1]()
    expected = expected_shapes(model, config)
    filled: dict[tuple[str, ...], np.ndarray] = {}
    refused: set[tuple[str, ...]] = set()  # variables an entry of the wrong shape or dtype was meant for
    kept, unexpected, wrong, not_float = {}, [], [], []
    for key, value in state.items():
        value = np.asarray(value)
        try:
            items = to_flax(key, value, model, attention_heads(config))
        except (ValueError, IndexError, KeyError):  # a key or shape the mapping does not know
            unexpected.append(f"{key} {value.shape}")
            continue
        if not items:
            kept[key] = value
        for collection, path, array in items:
            where = (collection,) + path
            if where not in expected or where in filled:
                unexpected.append(f"{key} {value.shape}")
            elif array.shape != expected[where]:
                wrong.append(f"{key} {value.shape} (-> {'/'.join(where)} {array.shape}, expected {expected[where]})")
                refused.add(where)
            elif not np.issubdtype(array.dtype, np.floating):
                not_float.append(f"{key} ({array.dtype})")
                refused.add(where)
            else:
                filled[where] = array
    missing = ["/".join(p) for p in expected if p not in filled and p not in refused]
    found = problems(("variable(s) no entry fills", missing), ("unexpected entries", unexpected),
                     ("wrong shape(s)", wrong), ("entries not floating point", not_float))
    if found:
        fields = ", ".join(f"{k} {v}" for k, v in dataclasses.asdict(config).items())
        raise ConversionError(f"{source}: does not match the public {model} architecture ({fields}): "
                              + "; ".join(found) + ".")
    cast = collections.Counter(str(a.dtype) for a in filled.values() if a.dtype != np.float32)
    with np.errstate(over="ignore"):
        values = {p: np.ascontiguousarray(a, dtype=np.float32) for p, a in filled.items()}
    not_finite = sorted({"/".join(p) for p, a in values.items() if not np.isfinite(a).all()})
    if not_finite:
        raise ConversionError(f"{source}: {len(not_finite)} variable(s) hold NaN or infinite values: "
                              f"{listing(not_finite)}; the file is damaged or comes from a diverged run.")
    variables: dict = {}
    for where, array in values.items():
        node = variables
        for p in where[:-1]:
            node = node.setdefault(p, {})
        node[where[-1]] = array
    report = {
        "torch_layout": [[k, list(np.shape(v)), str(np.asarray(v).dtype)] for k, v in state.items()],
        "kept": len(kept),
        "cast_to_float32": dict(cast),
    }
    return variables, kept, report


def variables_to_state_dict(variables: dict, kept: dict, torch_layout: list, model: str) -> dict:
    """Flax variables and the kept entries -> the state_dict of `torch_layout` ([key, shape, dtype] in order,
    as `state_dict_to_variables` reported it), numpy arrays; every converted element put back where the forward
    mapping took it from."""
    heads = attention_heads(MODELS[model][1]())
    out = {}
    for key, shape, dtype in torch_layout:
        shape = tuple(shape)
        if key in kept:  # as the file held it (a stored scalar comes back from orbax as shape (1,))
            out[key] = np.asarray(kept[key]).astype(dtype, copy=False).reshape(shape)
            continue
        size = int(np.prod(shape))
        flat, seen = np.zeros(size, dtype), np.zeros(size, bool)
        for collection, path, index in to_flax(key, np.arange(size).reshape(shape), model, heads):
            node = variables[collection]
            for p in path:
                node = node[p]
            flat[np.asarray(index).reshape(-1)] = np.asarray(node).reshape(-1)
            seen[np.asarray(index).reshape(-1)] = True
        if not seen.all():
            raise ConversionError(f"{key}: {int((~seen).sum())} of its {size} elements have no Flax variable")
        out[key] = flat.reshape(shape)
    return out

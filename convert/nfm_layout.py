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
"""

from __future__ import annotations

import re

import numpy as np

from convert import layout
from dcling_jax.nn.mobilenet import block_settings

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


def to_variables(state_dict: dict[str, np.ndarray], model: str, num_heads: int = 4) -> dict[str, dict]:
    """A ViNT or GNM (`model`) state_dict -> {"params": ..., "batch_stats": ...} nested as the Flax module's
    variables. `num_heads` is ViNT's attention head count."""
    variables: dict[str, dict] = {"params": {}, "batch_stats": {}}
    for key, value in state_dict.items():
        value = np.asarray(value)
        items = vint_to_flax(key, value, num_heads) if model == "vint" else gnm_to_flax(key, value)
        for collection, path, array in items:
            node = variables[collection]
            for p in path[:-1]:
                node = node.setdefault(p, {})
            if path[-1] in node:
                raise ValueError(f"{key}: maps to {'/'.join(path)}, which another entry already filled")
            node[path[-1]] = array
    return variables

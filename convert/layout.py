"""The correspondence between the public NoMaD state_dict and this project's Flax parameter tree.

Names: a torch key maps to a Flax path by splitting on '.', dropping each segment's leading underscores and
joining list indices to the segment before them:
`vision_encoder.obs_encoder._blocks.3._bn1.weight` -> `vision_encoder/obs_encoder/blocks_3/bn1/scale`.

Values (torch layout -> Flax layout):
- Conv2d weight (O, I, kh, kw) -> kernel (kh, kw, I, O); depthwise (C, 1, k, k) -> (k, k, 1, C).
- Linear weight (O, I) -> kernel (I, O). Conv1d weight (O, I, k) -> kernel (k, I, O).
- ConvTranspose1d weight (I, O, k) -> kernel (k, I, O) flipped along k (see `nn.ops.conv_transpose1d`).
- GroupNorm / LayerNorm weight -> scale. Biases unchanged.
- MultiheadAttention in_proj_weight (3D, D) -> query/key/value kernels (D, heads, D/heads); in_proj_bias ->
  (heads, D/heads) biases; out_proj.weight (D, D) -> out kernel (heads, D/heads, D).

Order: `torch_layout(config)` lists every state_dict entry in the reference's order (which is module
registration order: the U-Net's mid block precedes its down path), including the entries the forward pass
never uses (`sa_layer.*`, the EfficientNet `_fc` heads) and the `pos_enc` buffer.
"""

from __future__ import annotations

import dataclasses
import re

import numpy as np

from dcling_jax.models.config import NomadConfig
from dcling_jax.nn.efficientnet import block_specs, round_filters

UNUSED_PATTERNS = (r"^vision_encoder\.sa_layer\.", r"^vision_encoder\.(obs|goal)_encoder\._fc\.")
POS_ENC_KEY = "vision_encoder.positional_encoding.pos_enc"
ATTENTION_KEYS = ("in_proj_weight", "in_proj_bias", "out_proj.weight", "out_proj.bias")
IMAGENET_CLASSES = 1000


@dataclasses.dataclass(frozen=True)
class Entry:
    """One state_dict entry: its key, torch shape and kind (`param`, `unused` or `buffer`)."""

    key: str
    shape: tuple[int, ...]
    kind: str = "param"


def is_unused(key: str) -> bool:
    """Stored in the reference state_dict but never used by its forward pass."""
    return any(re.match(p, key) for p in UNUSED_PATTERNS)


def _linear(prefix: str, fan_in: int, fan_out: int) -> list[Entry]:
    return [Entry(f"{prefix}.weight", (fan_out, fan_in)), Entry(f"{prefix}.bias", (fan_out,))]


def _norm(prefix: str, c: int) -> list[Entry]:
    return [Entry(f"{prefix}.weight", (c,)), Entry(f"{prefix}.bias", (c,))]


def _efficientnet(prefix: str, in_channels: int, config: NomadConfig) -> list[Entry]:
    stem = round_filters(32, config.width_mult)
    head = round_filters(1280, config.width_mult)
    out = [Entry(f"{prefix}._conv_stem.weight", (stem, in_channels, 3, 3)), *_norm(f"{prefix}._bn0", stem)]
    for i, s in enumerate(block_specs(config.width_mult, config.depth_mult)):
        p = f"{prefix}._blocks.{i}"
        exp = s.input_filters * s.expand_ratio
        if s.expand_ratio != 1:
            out += [Entry(f"{p}._expand_conv.weight", (exp, s.input_filters, 1, 1)), *_norm(f"{p}._bn0", exp)]
        k = s.kernel_size
        out += [Entry(f"{p}._depthwise_conv.weight", (exp, 1, k, k)), *_norm(f"{p}._bn1", exp)]
        out += [Entry(f"{p}._se_reduce.weight", (s.se_filters, exp, 1, 1)), Entry(f"{p}._se_reduce.bias", (s.se_filters,))]
        out += [Entry(f"{p}._se_expand.weight", (exp, s.se_filters, 1, 1)), Entry(f"{p}._se_expand.bias", (exp,))]
        out += [Entry(f"{p}._project_conv.weight", (s.output_filters, exp, 1, 1)), *_norm(f"{p}._bn2", s.output_filters)]
    last = block_specs(config.width_mult, config.depth_mult)[-1].output_filters
    out += [Entry(f"{prefix}._conv_head.weight", (head, last, 1, 1)), *_norm(f"{prefix}._bn1", head)]
    out += _linear(f"{prefix}._fc", head, IMAGENET_CLASSES)
    return out


def _transformer_layer(prefix: str, d: int, ff: int) -> list[Entry]:
    return [
        Entry(f"{prefix}.self_attn.in_proj_weight", (3 * d, d)),
        Entry(f"{prefix}.self_attn.in_proj_bias", (3 * d,)),
        *_linear(f"{prefix}.self_attn.out_proj", d, d),
        *_linear(f"{prefix}.linear1", d, ff),
        *_linear(f"{prefix}.linear2", ff, d),
        *_norm(f"{prefix}.norm1", d),
        *_norm(f"{prefix}.norm2", d),
    ]


def _conv1d(prefix: str, cin: int, cout: int, k: int) -> list[Entry]:
    return [Entry(f"{prefix}.weight", (cout, cin, k)), Entry(f"{prefix}.bias", (cout,))]


def _residual_block(prefix: str, cin: int, cout: int, cond_dim: int) -> list[Entry]:
    out = _conv1d(f"{prefix}.blocks.0.block.0", cin, cout, 3) + _norm(f"{prefix}.blocks.0.block.1", cout)
    out += _conv1d(f"{prefix}.blocks.1.block.0", cout, cout, 3) + _norm(f"{prefix}.blocks.1.block.1", cout)
    out += _linear(f"{prefix}.cond_encoder.1", cond_dim, cout)
    if cin != cout:
        out += _conv1d(f"{prefix}.residual_conv", cin, cout, 1)
    return out


def _unet(prefix: str, config: NomadConfig) -> list[Entry]:
    dims = [2, *config.down_dims]
    step = config.diffusion_step_embed_dim
    cond = step + config.encoding_size
    pairs = list(zip(dims[:-1], dims[1:]))
    mid = dims[-1]
    out = []
    for i in range(2):
        out += _residual_block(f"{prefix}.mid_modules.{i}", mid, mid, cond)
    out += _linear(f"{prefix}.diffusion_step_encoder.1", step, 4 * step)
    out += _linear(f"{prefix}.diffusion_step_encoder.3", 4 * step, step)
    for i, (dim_in, dim_out) in enumerate(reversed(pairs[1:])):
        p = f"{prefix}.up_modules.{i}"
        out += _residual_block(f"{p}.0", 2 * dim_out, dim_in, cond) + _residual_block(f"{p}.1", dim_in, dim_in, cond)
        out += [Entry(f"{p}.2.conv.weight", (dim_in, dim_in, 4)), Entry(f"{p}.2.conv.bias", (dim_in,))]
    for i, (dim_in, dim_out) in enumerate(pairs):
        p = f"{prefix}.down_modules.{i}"
        out += _residual_block(f"{p}.0", dim_in, dim_out, cond) + _residual_block(f"{p}.1", dim_out, dim_out, cond)
        if i < len(pairs) - 1:
            out += _conv1d(f"{p}.2.conv", dim_out, dim_out, 3)
    first = config.down_dims[0]
    out += _conv1d(f"{prefix}.final_conv.0.block.0", first, first, 3) + _norm(f"{prefix}.final_conv.0.block.1", first)
    out += _conv1d(f"{prefix}.final_conv.1", first, 2, 1)
    return out


def torch_layout(config: NomadConfig = NomadConfig()) -> list[Entry]:
    """Every entry of the reference NoMaD state_dict for `config`, in state_dict order."""
    d = config.encoding_size
    head = round_filters(1280, config.width_mult)
    ff = config.mha_ff_dim_factor * d
    entries = _efficientnet("vision_encoder.obs_encoder", 3, config)
    entries += _efficientnet("vision_encoder.goal_encoder", 6, config)
    entries += _linear("vision_encoder.compress_obs_enc", head, d) + _linear("vision_encoder.compress_goal_enc", head, d)
    entries.append(Entry(POS_ENC_KEY, (1, config.num_obs_frames + 1, d), "buffer"))
    entries += _transformer_layer("vision_encoder.sa_layer", d, ff)
    for i in range(config.mha_num_attention_layers):
        entries += _transformer_layer(f"vision_encoder.sa_encoder.layers.{i}", d, ff)
    entries += _unet("noise_pred_net", config)
    entries += _linear("dist_pred_net.network.0", d, d // 4)
    entries += _linear("dist_pred_net.network.2", d // 4, d // 16)
    entries += _linear("dist_pred_net.network.4", d // 16, 1)
    return [dataclasses.replace(e, kind="unused") if is_unused(e.key) else e for e in entries]


def module_path(torch_module: str) -> tuple[str, ...]:
    """`a._blocks.3._bn1` -> ('a', 'blocks_3', 'bn1')."""
    path: list[str] = []
    for segment in torch_module.split("."):
        if segment.isdigit():
            path[-1] = f"{path[-1]}_{segment}"
        else:
            path.append(segment.lstrip("_"))
    return tuple(path)


def _is_transposed_conv(path: tuple[str, ...]) -> bool:
    return len(path) >= 2 and path[-1] == "conv" and re.fullmatch(r"up_modules_\d+_2", path[-2]) is not None


def _is_norm(path: tuple[str, ...]) -> bool:
    return re.fullmatch(r"bn\d|norm\d|block_1", path[-1]) is not None


def to_flax(key: str, value: np.ndarray, num_heads: int) -> list[tuple[tuple[str, ...], np.ndarray]]:
    """One torch entry -> the Flax (path, array) pairs it becomes (three for a packed attention projection)."""
    if key.endswith(ATTENTION_KEYS):
        attn = module_path(key.rsplit(".self_attn.", 1)[0]) + ("self_attn",)
        d = value.shape[-1]
        if key.endswith("in_proj_weight"):
            blocks = np.split(value, 3, axis=0)
            return [(attn + (n, "kernel"), w.T.reshape(d, num_heads, d // num_heads)) for n, w in zip(("query", "key", "value"), blocks)]
        if key.endswith("in_proj_bias"):
            d = value.shape[0] // 3
            blocks = np.split(value, 3)
            return [(attn + (n, "bias"), b.reshape(num_heads, d // num_heads)) for n, b in zip(("query", "key", "value"), blocks)]
        if key.endswith("out_proj.weight"):
            return [(attn + ("out", "kernel"), value.T.reshape(num_heads, d // num_heads, d))]
        return [(attn + ("out", "bias"), value)]
    module, leaf = key.rsplit(".", 1)
    path = module_path(module)
    if leaf == "bias":
        return [(path + ("bias",), value)]
    if value.ndim == 1 and _is_norm(path):
        return [(path + ("scale",), value)]
    if value.ndim == 4:
        return [(path + ("kernel",), value.transpose(2, 3, 1, 0))]
    if value.ndim == 3 and _is_transposed_conv(path):
        return [(path + ("kernel",), value.transpose(2, 0, 1)[::-1])]
    if value.ndim == 3:
        return [(path + ("kernel",), value.transpose(2, 1, 0))]
    if value.ndim == 2:
        return [(path + ("kernel",), value.T)]
    raise ValueError(f"no Flax layout known for {key} with shape {value.shape}")


def to_torch(key: str, params: dict, num_heads: int) -> np.ndarray:
    """The torch value of state_dict entry `key`, read from a Flax parameter tree (inverse of `to_flax`)."""

    def get(path: tuple[str, ...]) -> np.ndarray:
        node = params
        for p in path:
            node = node[p]
        return np.asarray(node)

    if key.endswith(ATTENTION_KEYS):
        attn = module_path(key.rsplit(".self_attn.", 1)[0]) + ("self_attn",)
        names = ("query", "key", "value")
        if key.endswith("in_proj_weight"):
            return np.concatenate([get(attn + (n, "kernel")).reshape(get(attn + (n, "kernel")).shape[0], -1).T for n in names])
        if key.endswith("in_proj_bias"):
            return np.concatenate([get(attn + (n, "bias")).reshape(-1) for n in names])
        if key.endswith("out_proj.weight"):
            w = get(attn + ("out", "kernel"))
            return w.reshape(-1, w.shape[-1]).T
        return get(attn + ("out", "bias"))
    module, leaf = key.rsplit(".", 1)
    path = module_path(module)
    if leaf == "bias":
        return get(path + ("bias",))
    if _is_norm(path) and "scale" in _children(params, path):
        return get(path + ("scale",))
    kernel = get(path + ("kernel",))
    if kernel.ndim == 4:
        return kernel.transpose(3, 2, 0, 1)
    if kernel.ndim == 3 and _is_transposed_conv(path):
        return kernel[::-1].transpose(1, 2, 0)
    if kernel.ndim == 3:
        return kernel.transpose(2, 1, 0)
    return kernel.T


def _children(params: dict, path: tuple[str, ...]) -> dict:
    node = params
    for p in path:
        node = node[p]
    return node

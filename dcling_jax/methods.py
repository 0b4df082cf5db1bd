"""The methods of the paper: which model, how it starts from NoMaD, and which parameters train.

    nomad       zero-shot NoMaD as converted; nothing trains
    nomad_ft    full fine-tuning: every NoMaD parameter trains
    nomad_ef    early-fusion RGB-D (NoMaD + a fresh depth EfficientNet and fusion projection); all train
    dcling      D-CLING: frozen NoMaD (`rgb`) + a trainable RGB-D copy (`depth`) joined by zero projections
    dcling_rgb  the same with a 3-channel (RGB-only) copy, the paper's RGB vs RGB-D ablation
    dcling_zd   D-CLING whose distance head also reads the copy, through one more zero projection Z_d (the paper
                leaves the distance head unmentioned; `dcling` keeps it NoMaD's, see models/dcling.py)

Freezing is data: `rules` is an ordered list of (regex on the '/'-joined parameter path, "frozen" or
"trainable"); the first match decides. `split` divides a parameter tree into the `frozen` and `trainable`
trees that the train step takes as separate arguments; `merge` puts them back together.

Every model has the same three entry points (`encode`, `predict_noise`, `predict_distance`; see
models/nomad.py), which `Method.encode` / `predict_noise` / `predict_distance` apply to a parameter tree.
"""

from __future__ import annotations

import dataclasses
import logging
import re
from collections.abc import Callable

import flax.linen as nn
import jax
import jax.extend
import numpy as np
from flax import traverse_util

from dcling_jax.models.config import NomadConfig
from dcling_jax.models.dcling import DCLING
from dcling_jax.models.early_fusion import EarlyFusionNoMaD
from dcling_jax.models.nomad import NoMaD, example_inputs

log = logging.getLogger(__name__)

FROZEN, TRAINABLE = "frozen", "trainable"


@dataclasses.dataclass(frozen=True)
class Method:
    """One method. `nomad_prefix` is where a pre-trained NoMaD's parameters go in this model's tree
    (`()` = the tree is NoMaD's); `copies` are further prefixes that start as a copy of it."""

    name: str
    build: Callable[[NomadConfig], nn.Module]
    rules: tuple[tuple[str, str], ...]
    needs_depth: bool
    nomad_prefix: tuple[str, ...] = ()
    copies: tuple[tuple[str, ...], ...] = ()
    description: str = ""
    needs_pretrained: bool = False
    """Training it from a random initialisation is a wrong experiment (it freezes or fuses with a random
    "NoMaD"), so `fit` refuses to start it without pre-trained NoMaD parameters."""

    def model(self, config: NomadConfig) -> nn.Module:
        return self.build(config)

    def init(self, config: NomadConfig, key: jax.Array, nomad_params: dict | None = None) -> dict:
        """Fresh parameters with `nomad_params`, the pre-trained NoMaD, put in place; without it, the fresh NoMaD
        part. Either way the copies start equal to the NoMaD part.

        Only the leaves that nothing replaces are drawn: the model's initialisation is traced once and the
        compiled program keeps just their outputs (XLA drops the rest), so a fine-tuning start does not compile
        NoMaD's whole initialisation (tens of seconds on a CPU) to throw it away. Each leaf's value is the one the
        full initialisation gives.
        """
        obs, goal, mask, actions, step = example_inputs(config)
        depth = obs[..., 0] if self.needs_depth else None
        model = self.model(config)
        traced, shapes = jax.make_jaxpr(
            lambda k: model.init(k, obs, goal, mask, actions, step, depth)["params"], return_shape=True
        )(key)
        paths, treedef = jax.tree_util.tree_flatten_with_path(shapes)
        replaced = self.copies + ((self.nomad_prefix,) if nomad_params is not None else ())
        fresh = [i for i, (path, _) in enumerate(paths)
                 if not any(tuple(k.key for k in path[: len(p)]) == p for p in replaced)]
        leaves = [leaf for _, leaf in paths]  # shapes only, until drawn or replaced
        if fresh:
            def draw(k):
                outputs = jax.extend.core.jaxpr_as_fun(traced)(k)
                return [outputs[i] for i in fresh]

            drawn = jax.jit(draw)(key)
            for i, value in zip(fresh, drawn):
                leaves[i] = np.asarray(value)
        params = jax.tree.unflatten(treedef, leaves)
        if nomad_params is None:
            nomad_params = _subtree(params, self.nomad_prefix)
        params = _replace_subtree(params, self.nomad_prefix, nomad_params, self.name, partial_ok=False)
        for prefix in self.copies:
            params = _replace_subtree(params, prefix, nomad_params, self.name, partial_ok=True)
        return params

    def param_shapes(self, config: NomadConfig) -> dict:
        """The parameter tree's shapes and dtypes (`jax.ShapeDtypeStruct` leaves), without computing anything."""
        obs, goal, mask, actions, step = example_inputs(config)
        depth = obs[..., 0] if self.needs_depth else None
        return jax.eval_shape(self.model(config).init, jax.random.key(0), obs, goal, mask, actions, step, depth)["params"]

    def random_params(self, config: NomadConfig, seed: int) -> dict:
        """Random float32 parameters drawn with numpy, without compiling `init` (benchmarks and tests, where only
        shapes matter): kernels N(0, 1 / fan_in), biases 0.1 N(0, 1), norm scales 1 + 0.1 N(0, 1). Unlike `init`,
        D-CLING's zero projections come out random too (as after training)."""
        rng = np.random.default_rng(seed)
        flat = {}
        for name, leaf in traverse_util.flatten_dict(self.param_shapes(config), sep="/").items():
            z = rng.standard_normal(leaf.shape)
            if name.endswith("scale"):
                value = 1.0 + 0.1 * z
            elif name.endswith("bias"):
                value = 0.1 * z
            else:
                value = z / np.sqrt(max(int(np.prod(leaf.shape[:-1])), 1))
            flat[name] = value.astype(np.float32)
        return traverse_util.unflatten_dict(flat, sep="/")

    def is_frozen(self, path: str) -> bool:
        for pattern, rule in self.rules:
            if re.search(pattern, path):
                return rule == FROZEN
        raise ValueError(f"method {self.name}: no freezing rule matches parameter {path}")

    def split(self, params: dict) -> tuple[dict, dict]:
        """params -> (frozen, trainable), two trees with the same nesting, each holding its own leaves."""
        flat = traverse_util.flatten_dict(params, sep="/")
        frozen = {k: v for k, v in flat.items() if self.is_frozen(k)}
        trainable = {k: v for k, v in flat.items() if not self.is_frozen(k)}
        return traverse_util.unflatten_dict(frozen, sep="/"), traverse_util.unflatten_dict(trainable, sep="/")

    @staticmethod
    def merge(frozen: dict, trainable: dict) -> dict:
        flat = {**traverse_util.flatten_dict(frozen, sep="/"), **traverse_util.flatten_dict(trainable, sep="/")}
        return traverse_util.unflatten_dict(flat, sep="/")

    def log_parameter_counts(self, frozen: dict, trainable: dict) -> tuple[int, int]:
        n_frozen = sum(int(np.size(x)) for x in jax.tree.leaves(frozen))
        n_train = sum(int(np.size(x)) for x in jax.tree.leaves(trainable))
        log.info("method %s: %s trainable and %s frozen parameters", self.name, f"{n_train:,}", f"{n_frozen:,}")
        return n_train, n_frozen

    def encode(self, config, params, obs_frames, goal_image, goal_mask, obs_depth=None, train=False, rngs=None):
        model = self.model(config)
        return model.apply({"params": params}, obs_frames, goal_image, goal_mask, obs_depth, train, method=model.encode, rngs=rngs)

    def predict_noise(self, config, params, noisy_actions, timestep, context):
        model = self.model(config)
        return model.apply({"params": params}, noisy_actions, timestep, context, method=model.predict_noise)

    def predict_distance(self, config, params, context):
        model = self.model(config)
        return model.apply({"params": params}, context, method=model.predict_distance)


def _subtree(params: dict, prefix: tuple[str, ...]) -> dict:
    for key in prefix:
        params = params[key]
    return params


def _replace_subtree(params: dict, prefix: tuple[str, ...], subtree: dict, method: str, partial_ok: bool) -> dict:
    """Copy of `params` with the subtree at `prefix` taken from `subtree`; shapes must match exactly.

    With `partial_ok`, `subtree` may hold entries the target lacks (a copy that never calls NoMaD's distance
    head has none); every entry of the target must still be supplied.
    """
    flat = traverse_util.flatten_dict(params)
    want = {k[len(prefix):]: np.shape(v) for k, v in flat.items() if k[: len(prefix)] == prefix}
    source = traverse_util.flatten_dict(subtree)
    got = {k: np.shape(v) for k, v in source.items()}
    if partial_ok:
        got = {k: s for k, s in got.items() if k in want}
    if want != got:
        diff = sorted(("/".join(k), s) for k, s in set(want.items()) ^ set(got.items()))[:6]
        raise ValueError(
            f"method {method}: the NoMaD parameters do not fit {'/'.join(prefix) or 'the model'}: "
            f"differing entries (path, shape) include {diff}; was the checkpoint made with the same model config?"
        )
    for k in want:
        flat[prefix + k] = np.asarray(source[k])
    return traverse_util.unflatten_dict(flat)


def _dcling(name: str, in_channels: int, depth_distance: bool, description: str) -> Method:
    """A D-CLING variant: the frozen NoMaD `rgb`, its trainable copy `depth` reading `in_channels` (4: RGB-D)."""
    return Method(
        name,
        lambda c: DCLING(c, in_channels=in_channels, depth_distance=depth_distance),
        ((r"^rgb/", FROZEN), (r".*", TRAINABLE)),
        needs_depth=in_channels == 4,
        nomad_prefix=("rgb",),
        copies=(("depth",),),
        description=description,
        needs_pretrained=True,
    )


METHODS: dict[str, Method] = {
    m.name: m
    for m in (
        Method("nomad", NoMaD, ((r".*", FROZEN),), needs_depth=False, description="zero-shot NoMaD"),
        Method("nomad_ft", NoMaD, ((r".*", TRAINABLE),), needs_depth=False, description="full fine-tuning"),
        Method(
            "nomad_ef",
            EarlyFusionNoMaD,
            ((r".*", TRAINABLE),),
            needs_depth=True,
            nomad_prefix=("nomad",),
            description="early-fusion RGB-D",
            needs_pretrained=True,
        ),
        _dcling("dcling", 4, False, "D-CLING (RGB-D control copy)"),
        _dcling("dcling_zd", 4, True, "D-CLING with a depth-conditioned distance head (c + Z_d(c'))"),
        _dcling("dcling_rgb", 3, False, "D-CLING, RGB-only control copy"),
    )
}


def get_method(name: str) -> Method:
    if name not in METHODS:
        raise ValueError(f"unknown method {name!r}; choose one of {sorted(METHODS)}")
    return METHODS[name]

"""The methods of the paper, for NoMaD and for ViNT and GNM: which model, how it starts from the pre-trained
one, and which parameters train.

    nomad       zero-shot NoMaD as converted; nothing trains
    nomad_ft    full fine-tuning: every NoMaD parameter trains
    nomad_ef    early-fusion RGB-D (NoMaD + a fresh depth EfficientNet and fusion projection); all train
    dcling      D-CLING: frozen NoMaD (`rgb`) + a trainable RGB-D copy (`depth`) joined by zero projections
    dcling_rgb  the same with a 3-channel (RGB-only) copy, the paper's RGB vs RGB-D ablation
    dcling_zd   D-CLING whose distance head also reads the copy, through one more zero projection Z_d (the paper
                leaves the distance head unmentioned; `dcling` keeps it NoMaD's, see models/dcling.py)
    vint, vint_ft, vint_ef, vint_dcling, vint_dcling_rgb, and the same five for gnm: zero-shot, full
                fine-tuning, early fusion (`models/early_fusion.py`) and D-CLING (RGB-D, RGB-only copy;
                `models/dcling.py`: where the projections sit) of ViNT and GNM

Freezing is data: `rules` is an ordered list of (regex on the '/'-joined parameter path, "frozen" or
"trainable"); the first match decides. `split` divides a parameter tree into the `frozen` and `trainable`
trees that the train step takes as separate arguments; `merge` puts them back together.

Weights. A NoMaD model's weights are its parameter tree. ViNT and GNM keep BatchNorm, so theirs are
`{"params": ..., "batch_stats": ...}` (as a model checkpoint stores them, `models/store.py`); `weights` builds
them and `unpack` takes them apart. BatchNorm in fine-tuning, the public training's choice: every BatchNorm that
trains normalises with batch statistics and updates its running ones (the train state carries them,
`training/state.py`); D-CLING's frozen `rgb` runs in inference mode, so its statistics stay the pre-trained ones.
Evaluation and policies pair them with the EMA parameters, as for NoMaD (the public ViNT / GNM training has no
EMA; here every method has one).

Entry points, applied to a method's weights: NoMaD's models have `encode` / `predict_noise` / `predict_distance`
(see models/nomad.py), which `Method.encode` / `predict_noise` / `predict_distance` apply. ViNT and GNM regress
distance and actions in one pass (`Method.regress`, training); for the sampler their `encode` runs that pass and
its context is the result, {"distance": (B, 1), "actions": (B, len_traj_pred, 4)}, so `predict_distance` reads
it and no noise is predicted (`regresses`: no sampler).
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

from dcling_jax.models.config import MODEL_CONFIGS, ModelConfig
from dcling_jax.models.dcling import DCLING, GNMDCLING, ViNTDCLING
from dcling_jax.models.early_fusion import EarlyFusionNoMaD, GNMEarlyFusion, ViNTEarlyFusion
from dcling_jax.models.gnm import GNM
from dcling_jax.models.nomad import NoMaD, example_inputs
from dcling_jax.models.vint import ViNT

log = logging.getLogger(__name__)

FROZEN, TRAINABLE = "frozen", "trainable"


@dataclasses.dataclass(frozen=True)
class Method:
    """One method. `model_type` is the pre-trained model it starts from (nomad, vint, gnm: a key of
    `MODEL_CONFIGS`, whose config `build` takes); `base_prefix` is where that model's parameters go in this
    model's tree (`()` = the tree is the base model's); `copies` are further prefixes that start as a copy of it."""

    name: str
    build: Callable[[ModelConfig], nn.Module]
    rules: tuple[tuple[str, str], ...]
    needs_depth: bool
    base_prefix: tuple[str, ...] = ()
    copies: tuple[tuple[str, ...], ...] = ()
    description: str = ""
    needs_pretrained: bool = False
    """Training it from a random initialisation is a wrong experiment (it freezes or fuses with a random
    base model), so `fit` refuses to start it without pre-trained weights."""
    model_type: str = "nomad"

    @property
    def is_base(self) -> bool:
        """Zero-shot or full fine-tuning: the model is the base model itself (what `--init` may start from)."""
        return self.base_prefix == () and not self.copies

    @property
    def regresses(self) -> bool:
        """ViNT and GNM regress their actions (no diffusion, no sampler)."""
        return self.model_type != "nomad"

    def model(self, config: ModelConfig) -> nn.Module:
        if type(config) is not MODEL_CONFIGS[self.model_type]:
            raise ValueError(f"method {self.name} builds a {self.model_type} model; got a {type(config).__name__}")
        return self.build(config)

    def init_args(self, config: ModelConfig) -> tuple:
        """Zero inputs for the model's `init` (after the key)."""
        obs, goal, mask, actions, step = example_inputs(config)
        depth = obs[..., 0] if self.needs_depth else None
        return (obs, goal, depth) if self.regresses else (obs, goal, mask, actions, step, depth)

    def init(self, config: ModelConfig, key: jax.Array, pretrained: dict | None = None) -> dict:
        """Fresh parameters with `pretrained`, the pre-trained base model's parameters, put in place; without
        it, the fresh base part. Either way the copies start equal to the base part.

        Only the leaves that nothing replaces are drawn: the model's initialisation is traced once and the
        compiled program keeps just their outputs (XLA drops the rest), so a fine-tuning start does not compile
        NoMaD's whole initialisation (tens of seconds on a CPU) to throw it away. Each leaf's value is the one the
        full initialisation gives.
        """
        model, args = self.model(config), self.init_args(config)
        traced, shapes = jax.make_jaxpr(lambda k: model.init(k, *args)["params"], return_shape=True)(key)
        paths, treedef = jax.tree_util.tree_flatten_with_path(shapes)
        replaced = self.copies + ((self.base_prefix,) if pretrained is not None else ())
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
        return self._place(params, pretrained)

    def init_batch_stats(self, config: ModelConfig, pretrained: dict | None = None) -> dict:
        """The BatchNorm statistics ({} for NoMaD, which has none): the pre-trained base model's in the base part
        and the copies, the constructor's (mean 0, variance 1) elsewhere."""
        if not self.regresses:
            return {}
        shapes = self.variable_shapes(config)["batch_stats"]
        flat = {k: (np.ones if k[-1] == "var" else np.zeros)(v.shape, v.dtype)
                for k, v in traverse_util.flatten_dict(shapes).items()}
        return self._place(traverse_util.unflatten_dict(flat), pretrained)

    def _place(self, tree: dict, pretrained: dict | None) -> dict:
        """`tree` with `pretrained` (the base model's, or without it the base part) at the base and the copies."""
        if pretrained is None:
            pretrained = _subtree(tree, self.base_prefix)
        tree = _replace_subtree(tree, self.base_prefix, pretrained, self.name, partial_ok=False)
        for prefix in self.copies:
            tree = _replace_subtree(tree, prefix, pretrained, self.name, partial_ok=True)
        return tree

    def variable_shapes(self, config: ModelConfig) -> dict:
        """The model's variables' shapes and dtypes (`jax.ShapeDtypeStruct` leaves), without computing anything."""
        return jax.eval_shape(self.model(config).init, jax.random.key(0), *self.init_args(config))

    def param_shapes(self, config: ModelConfig) -> dict:
        return self.variable_shapes(config)["params"]

    def weights(self, params: dict, batch_stats: dict) -> dict:
        """Parameters and BatchNorm statistics -> the model's weights (see the module docstring)."""
        return {"params": params, "batch_stats": batch_stats} if self.regresses else params

    def unpack(self, weights: dict) -> tuple[dict, dict]:
        """The model's weights -> (parameters, BatchNorm statistics)."""
        return (weights["params"], weights["batch_stats"]) if self.regresses else (weights, {})

    def random_params(self, config: ModelConfig, seed: int) -> dict:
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

    def encode(self, config, weights, obs_frames, goal_image, goal_mask, obs_depth=None, train=False, rngs=None):
        """-> the context. ViNT and GNM always see the goal (`goal_mask` plays no part): their context is the
        regressed {"distance", "actions"}, in inference mode."""
        model = self.model(config)
        if self.regresses:
            distance, actions = model.apply(weights, obs_frames, goal_image, obs_depth)
            return {"distance": distance, "actions": actions}
        return model.apply({"params": weights}, obs_frames, goal_image, goal_mask, obs_depth, train, method=model.encode, rngs=rngs)

    def predict_noise(self, config, weights, noisy_actions, timestep, context):
        model = self.model(config)
        return model.apply({"params": weights}, noisy_actions, timestep, context, method=model.predict_noise)

    def predict_distance(self, config, weights, context):
        if self.regresses:
            return context["distance"]
        model = self.model(config)
        return model.apply({"params": weights}, context, method=model.predict_distance)

    def regress(self, config, params, batch_stats, obs_frames, goal_image, obs_depth=None, train=False, rngs=None):
        """ViNT / GNM: -> ((distance (B, 1), actions (B, len_traj_pred, 4)), the BatchNorm statistics after this
        pass: updated in training by every BatchNorm that trains, unchanged in inference)."""
        model = self.model(config)
        variables = {"params": params, "batch_stats": batch_stats}
        if not train:
            return model.apply(variables, obs_frames, goal_image, obs_depth), batch_stats
        outputs, updates = model.apply(variables, obs_frames, goal_image, obs_depth, train=True, rngs=rngs,
                                       mutable=["batch_stats"])
        return outputs, updates["batch_stats"]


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


def _dcling(name: str, in_channels: int, depth_distance: bool, description: str, adapter=DCLING,
            model_type: str = "nomad") -> Method:
    """A D-CLING variant: the frozen base model `rgb`, its trainable copy `depth` reading `in_channels` (4: RGB-D)."""
    return Method(
        name,
        lambda c: adapter(c, in_channels=in_channels, depth_distance=depth_distance),
        ((r"^rgb/", FROZEN), (r".*", TRAINABLE)),
        needs_depth=in_channels == 4,
        base_prefix=("rgb",),
        copies=(("depth",),),
        description=description,
        needs_pretrained=True,
        model_type=model_type,
    )


def _regression_methods(model_type: str, base: type, early_fusion: type, adapter: type) -> tuple[Method, ...]:
    """Zero-shot, full fine-tuning, early fusion and D-CLING (RGB-D and RGB-only) of ViNT or GNM."""
    label = {"vint": "ViNT", "gnm": "GNM"}[model_type]
    return (
        Method(model_type, base, ((r".*", FROZEN),), needs_depth=False, description=f"zero-shot {label}",
               model_type=model_type),
        Method(f"{model_type}_ft", base, ((r".*", TRAINABLE),), needs_depth=False,
               description=f"full fine-tuning of {label}", model_type=model_type),
        Method(f"{model_type}_ef", early_fusion, ((r".*", TRAINABLE),), needs_depth=True, base_prefix=(model_type,),
               description=f"early-fusion RGB-D {label}", needs_pretrained=True, model_type=model_type),
        _dcling(f"{model_type}_dcling", 4, False, f"D-CLING of {label} (RGB-D control copy)", adapter, model_type),
        _dcling(f"{model_type}_dcling_rgb", 3, False, f"D-CLING of {label}, RGB-only control copy", adapter, model_type),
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
            base_prefix=("nomad",),
            description="early-fusion RGB-D",
            needs_pretrained=True,
        ),
        _dcling("dcling", 4, False, "D-CLING (RGB-D control copy)"),
        _dcling("dcling_zd", 4, True, "D-CLING with a depth-conditioned distance head (c + Z_d(c'))"),
        _dcling("dcling_rgb", 3, False, "D-CLING, RGB-only control copy"),
        *_regression_methods("vint", ViNT, ViNTEarlyFusion, ViNTDCLING),
        *_regression_methods("gnm", GNM, GNMEarlyFusion, GNMDCLING),
    )
}


def get_method(name: str) -> Method:
    if name not in METHODS:
        raise ValueError(f"unknown method {name!r}; choose one of {sorted(METHODS)}")
    return METHODS[name]

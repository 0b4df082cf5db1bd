"""D-CLING for ViNT and GNM (`models/dcling.py`): at initialisation it is the frozen model, for random weights of the
frozen model and of its copy and random inputs; once the zero projections move, the actions follow the copy while
the distance stays the frozen model's (unless `depth_distance`); the frozen branch's BatchNorm statistics never
move in training. NoMaD's D-CLING has the same property in tests/test_methods.py.
ViNT's cases are under `-m slow` (25-40 s each on 2 cores: two full-size EfficientNet-B0 pairs to compile); GNM's
cover the same construction in the default run.
"""

from __future__ import annotations

import functools

import jax
import numpy as np
import pytest
from flax import traverse_util

from dcling_jax.models.config import GNMConfig, ViNTConfig
from dcling_jax.models.dcling import GNMDCLING, ViNTDCLING
from dcling_jax.models.gnm import GNM
from dcling_jax.models.vint import ViNT

# context_size 1 and small widths: the construction does not depend on them, and the programs compile faster
MODELS = {
    "vint": (ViNT, ViNTDCLING, ViNTConfig(context_size=1, obs_encoding_size=32, mha_num_attention_layers=1)),
    "gnm": (GNM, GNMDCLING, GNMConfig(context_size=1, obs_encoding_size=32, goal_encoding_size=32)),
}


def inputs(config, seed: int):
    rng = np.random.default_rng(seed)
    w, h = config.image_size
    obs = rng.standard_normal((2, config.num_obs_frames, h, w, 3)).astype(np.float32)
    goal = rng.standard_normal((2, h, w, 3)).astype(np.float32)
    return obs, goal, rng.uniform(size=(2, config.num_obs_frames, h, w)).astype(np.float32)


def random_variables(model, config, seed: int) -> dict:
    """Every variable of a D-CLING `model` drawn at random (BatchNorm statistics too, so that eval mode is not the
    identity)."""
    shapes = traverse_util.flatten_dict(dict(jax.eval_shape(model.init, jax.random.key(0), *inputs(config, 0))))
    rng = np.random.default_rng(seed)
    out = {path: (rng.uniform(0.5, 1.5, leaf.shape) if path[-1] == "var" else rng.standard_normal(leaf.shape) * 0.1)
           for path, leaf in shapes.items()}
    return traverse_util.unflatten_dict({k: v.astype(np.float32) for k, v in out.items()})


@functools.cache
def forwards(name: str, depth_distance: bool = False):
    base, adapter, config = MODELS[name]
    model = adapter(config, depth_distance=depth_distance)
    return jax.jit(base(config).apply), jax.jit(model.apply), model


def with_zero_projections(variables: dict) -> dict:
    flat = traverse_util.flatten_dict(variables)
    return traverse_util.unflatten_dict({k: np.zeros_like(v) if k[1].startswith("zero_proj_") else v
                                         for k, v in flat.items()})


@pytest.mark.parametrize("name", [pytest.param("vint", marks=pytest.mark.slow), "gnm"])
def test_dcling_at_init_is_the_frozen_model_for_random_weights_and_inputs(name):
    base_apply, apply, model = forwards(name)
    config = MODELS[name][2]
    for seed in (1, 2):
        obs, goal, depth = inputs(config, seed)
        variables = with_zero_projections(random_variables(model, config, seed))
        frozen = {c: tree["rgb"] for c, tree in variables.items()}
        distance, actions = apply(variables, obs, goal, depth)
        ref_distance, ref_actions = base_apply(frozen, obs, goal)
        np.testing.assert_array_equal(np.asarray(distance), np.asarray(ref_distance), err_msg=name)
        np.testing.assert_array_equal(np.asarray(actions), np.asarray(ref_actions), err_msg=name)
        # the copy is different from the frozen model here, so the equality is the zero projections' doing
        moved_distance, moved_actions = apply(random_variables(model, config, seed), obs, goal, depth)
        assert np.abs(np.asarray(moved_actions) - np.asarray(ref_actions)).max() > 1e-4
        np.testing.assert_array_equal(np.asarray(moved_distance), np.asarray(ref_distance), err_msg=name)


@pytest.mark.parametrize("name", [pytest.param("vint", marks=pytest.mark.slow), "gnm"])
def test_depth_distance_lets_the_copy_reach_the_distance(name):
    base_apply, apply, model = forwards(name, depth_distance=True)
    config = MODELS[name][2]
    obs, goal, depth = inputs(config, 3)
    variables = random_variables(model, config, 3)
    frozen = {c: tree["rgb"] for c, tree in variables.items()}
    distance, _ = apply(variables, obs, goal, depth)
    assert np.abs(np.asarray(distance) - np.asarray(base_apply(frozen, obs, goal)[0])).max() > 1e-4
    at_init, _ = apply(with_zero_projections(variables), obs, goal, depth)
    np.testing.assert_array_equal(np.asarray(at_init), np.asarray(base_apply(frozen, obs, goal)[0]))


@pytest.mark.parametrize("name", [pytest.param("vint", marks=pytest.mark.slow), "gnm"])
def test_training_updates_only_the_copys_batchnorm_statistics(name):
    _, _, model = forwards(name)
    config = MODELS[name][2]
    obs, goal, depth = inputs(config, 4)
    variables = random_variables(model, config, 4)
    train = jax.jit(functools.partial(model.apply, train=True, mutable=["batch_stats"]))
    _, updated = train(variables, obs, goal, depth, rngs={"dropout": jax.random.key(0)})
    before, after = (traverse_util.flatten_dict(t, sep="/") for t in (variables["batch_stats"], updated["batch_stats"]))
    assert before.keys() == after.keys()
    for key in before:
        moved = not np.array_equal(before[key], after[key])
        assert moved == key.startswith("depth/"), key

"""One observation window against G goals (a robot localising against its topological map): ViNT, GNM, their
early fusion and their D-CLING encode the window once and broadcast it, with the outputs of the window repeated
for every goal. GNM's early fusion and D-CLING run in the default set (each runs GNM's `encode`), the other four
under `-m slow` (about 10 s each to compile on 2 cores)."""

from __future__ import annotations

import jax
import numpy as np
import pytest
from flax import traverse_util

from dcling_jax.models.config import MODEL_PRESETS
from dcling_jax.models.dcling import GNMDCLING, ViNTDCLING
from dcling_jax.models.early_fusion import GNMEarlyFusion, ViNTEarlyFusion
from dcling_jax.models.gnm import GNM
from dcling_jax.models.vint import ViNT
from dcling_jax.nn import ops

pytestmark = pytest.mark.fast_compile  # shapes and broadcasting, not numerics: XLA optimisation off

GOALS = 4
MODELS = {"vint": ViNT, "vint_ef": ViNTEarlyFusion, "vint_dcling": ViNTDCLING,
          "gnm": GNM, "gnm_ef": GNMEarlyFusion, "gnm_dcling": GNMDCLING}


def window_and_goals(config, seed: int = 0):
    rng = np.random.default_rng(seed)
    w, h = config.image_size
    t = config.num_obs_frames
    obs = rng.standard_normal((1, t, h, w, 3)).astype(np.float32)
    depth = rng.uniform(size=(1, t, h, w)).astype(np.float32)
    return obs, rng.standard_normal((GOALS, h, w, 3)).astype(np.float32), depth


def random_variables(model, args) -> dict:
    """Every variable drawn at random, kernels at He scale so that the signal survives ViNT's deep ReLU decoder
    (at its initialisation the outputs hardly depend on the goal), D-CLING's zero projections included."""
    shapes = traverse_util.flatten_dict(dict(jax.eval_shape(model.init, jax.random.key(0), *args)))
    rng = np.random.default_rng(1)

    def draw(path, shape):
        if path[-1] == "kernel":
            return rng.standard_normal(shape) * np.sqrt(2 / np.prod(shape[:-1]))
        return rng.uniform(0.5, 1.5, shape) if path[-1] in ("var", "scale") else rng.standard_normal(shape) * 0.1

    return traverse_util.unflatten_dict({path: draw(path, leaf.shape).astype(np.float32) for path, leaf in shapes.items()})


def conv_rows(fn, *args) -> int:
    """The images all the convolutions of `fn` read, summed: the vision encoders' work (traced with XLA's own
    convolutions, which the CPU kernels replace by other operations)."""
    with ops.reference_kernels():
        return _conv_rows(jax.make_jaxpr(fn)(*args).jaxpr)


def _conv_rows(jaxpr) -> int:
    return sum(eqn.invars[0].aval.shape[0] for eqn in jaxpr.eqns if eqn.primitive.name == "conv_general_dilated"
               ) + sum(_conv_rows(sub) for eqn in jaxpr.eqns for sub in _subjaxprs(eqn))


def _subjaxprs(eqn):
    for param in eqn.params.values():
        if hasattr(param, "jaxpr"):
            yield param.jaxpr if hasattr(param.jaxpr, "eqns") else param.jaxpr.jaxpr


@pytest.mark.parametrize("name", [name if name in ("gnm_ef", "gnm_dcling") else pytest.param(name, marks=pytest.mark.slow)
                                  for name in sorted(MODELS)])
def test_one_window_against_several_goals_is_encoded_once_and_gives_each_goal_the_tiled_result(name):
    config = MODEL_PRESETS[f"{name.split('_')[0]}_tiny"]
    model = MODELS[name](config)
    obs, goals, depth = window_and_goals(config)
    depth_arg = None if name in ("vint", "gnm") else depth
    variables = random_variables(model, (obs, goals, depth_arg))
    tiled_obs, tiled_depth = np.repeat(obs, GOALS, axis=0), None if depth_arg is None else np.repeat(depth, GOALS, 0)

    distance, actions = jax.jit(model.apply)(variables, obs, goals, depth_arg)
    tiled_distance, tiled_actions = jax.jit(model.apply)(variables, tiled_obs, goals, tiled_depth)
    assert actions.shape == (GOALS, config.len_traj_pred, 4) and distance.shape == (GOALS, 1)
    # float32 rounding differs with the convolutions' batch sizes: up to 1e-4 of a value or 2e-6 of the outputs' scale seen
    for got, tiled in ((actions, tiled_actions), (distance, tiled_distance)):
        np.testing.assert_allclose(np.asarray(got), np.asarray(tiled), rtol=1e-4,
                                   atol=2e-5 * np.abs(np.asarray(tiled)).max())
    assert np.ptp(np.asarray(actions), axis=0).max() > 1e-4  # the goals differ, so the rows must too

    window_rows = conv_rows(model.apply, variables, obs, goals, depth_arg)
    assert window_rows < conv_rows(model.apply, variables, tiled_obs, goals, tiled_depth)

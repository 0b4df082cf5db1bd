"""The jitted train and eval steps on a tiny NoMaD (nomad_ft): learning, every parameter updated, a
deterministic eval step, donated state buffers, and the train step's two programs compiled ahead.

One `make_steps` (AdamW at a constant LR 1e-3, no weight decay, so that a parameter moves only if its gradient
is non-zero; goals always visible, so the goal encoder is in every loss) serves every test here, so the train
and eval steps compile once for the module; the last test builds its own, to see what compiles. Parameters
are random draws in the shapes of `jax.eval_shape(init)`.
"""

from __future__ import annotations

import jax
import numpy as np
import pytest
from flax import traverse_util

from dcling_jax.actions import NOMAD_ACTION_STATS
from dcling_jax.diffusion import ddpm_schedule
from dcling_jax.host_memory import COMPILE_EVENT
from dcling_jax.methods import get_method
from dcling_jax.training.distributed import DataParallel
from dcling_jax.training.loss import LossConfig
from dcling_jax.training.optim import adamw
from dcling_jax.training.state import TrainState
from dcling_jax.training.steps import make_steps
from tests.helpers.tiny import TINY, random_batch, random_params

METHOD = get_method("nomad_ft")

pytestmark = pytest.mark.fast_compile  # plumbing, not numerics: XLA optimisation off (tests/helpers/compile_mode.py)


@pytest.fixture(scope="module")
def setup():
    tx = adamw(1e-3, weight_decay=0.0)
    steps = make_steps(METHOD, TINY, tx, ddpm_schedule(TINY.num_diffusion_iters), NOMAD_ACTION_STATS,
                       LossConfig(goal_mask_prob=0.0))
    frozen, trainable = METHOD.split(random_params(METHOD.name, seed=0))
    return steps, tx, frozen, trainable, random_batch(seed=1)


def mean_eval_loss(steps, frozen, params, batch) -> float:
    keys = jax.random.split(jax.random.key(7), 4)
    return float(np.mean([steps.eval_step(frozen, params, {}, batch, k)["loss"] for k in keys]))


def test_train_step_reduces_the_loss_on_a_fixed_batch(setup):
    steps, tx, frozen, trainable, batch = setup
    state = TrainState.create(trainable, tx, seed=0)
    before = mean_eval_loss(steps, frozen, state.trainable, batch)
    for _ in range(10):
        state, metrics = steps.train_step(frozen, state, batch)
        assert np.isfinite(float(metrics["loss"]))
    after = mean_eval_loss(steps, frozen, state.trainable, batch)
    assert int(state.step) == 10
    assert after < 0.8 * before, (before, after)


def test_nomad_ft_step_updates_every_parameter(setup):
    """Without weight decay an AdamW step moves exactly the entries with a non-zero gradient: every leaf of
    NoMaD (encoders, transformer, U-Net, distance head) must move."""
    steps, tx, frozen, trainable, batch = setup
    assert not jax.tree.leaves(frozen)
    before = traverse_util.flatten_dict(jax.tree.map(np.array, trainable), sep="/")
    state, _ = steps.train_step(frozen, TrainState.create(trainable, tx, seed=3), batch)
    after = traverse_util.flatten_dict(jax.device_get(state.trainable), sep="/")
    assert after.keys() == before.keys()
    unchanged = [k for k in before if np.array_equal(before[k], after[k])]
    assert not unchanged, f"parameters not updated by a nomad_ft step: {unchanged[:8]}"


def test_eval_step_is_deterministic_given_the_key(setup):
    steps, _, frozen, trainable, batch = setup
    first = steps.eval_step(frozen, trainable, {}, batch, jax.random.key(11))
    again = steps.eval_step(frozen, trainable, {}, batch, jax.random.key(11))
    other = steps.eval_step(frozen, trainable, {}, batch, jax.random.key(12))
    for k in first:
        assert np.asarray(first[k]) == np.asarray(again[k]), k
    assert float(first["diffusion_loss"]) != float(other["diffusion_loss"])


def test_donated_state_is_consumed_and_repeated_calls_continue(setup):
    """Each call takes the state returned by the last; the donated input state is used up (reusing it is an
    error, not silent garbage), the frozen tree and the batch are not donated."""
    steps, tx, frozen, trainable, batch = setup
    state = TrainState.create(trainable, tx, seed=5)
    losses = []
    for _ in range(3):
        old = state
        state, metrics = steps.train_step(frozen, state, batch)
        losses.append(float(metrics["loss"]))
        assert all(leaf.is_deleted() for leaf in jax.tree.leaves(old.trainable))
    assert int(state.step) == 3 and np.all(np.isfinite(losses))
    with pytest.raises(ValueError, match="deleted or donated"):
        steps.train_step(frozen, old, batch)
    assert np.isfinite(float(steps.eval_step(frozen, state.trainable, {}, batch, jax.random.key(0))["loss"]))


COMPILATIONS: list[float] = []
jax.monitoring.register_event_duration_secs_listener(
    lambda event, seconds, **_: COMPILATIONS.append(seconds) if event == COMPILE_EVENT else None
)


@pytest.mark.slow  # new programs to compile: 10-40 s a case, and the default run is at its 8 minutes
@pytest.mark.parametrize("placement", ["plain", "mesh"])
def test_compile_train_step_leaves_nothing_to_compile(setup, placement):
    """After `compile_train_step` (plain arrays, as the scripts pass them, or placed on the data-parallel mesh,
    as `fit` places them) the step finds both its programs compiled, and computes what the step compiled on
    its own computes."""
    module_steps, tx, frozen, trainable, batch = setup
    expected, expected_metrics = module_steps.train_step(frozen, TrainState.create(trainable, tx, seed=6), batch)
    steps = make_steps(METHOD, TINY, tx, ddpm_schedule(TINY.num_diffusion_iters), NOMAD_ACTION_STATS,
                       LossConfig(goal_mask_prob=0.0))  # new jitted functions: nothing compiled yet
    state = TrainState.create(trainable, tx, seed=6)
    if placement == "mesh":
        parallel = DataParallel.over_all_devices()
        state, frozen, batch = parallel.replicate(state), parallel.replicate(frozen), parallel.shard_batch(batch)
    start = len(COMPILATIONS)  # (the event counts programs read from the persistent cache as well)
    steps.compile_train_step(frozen, state, batch)
    assert len(COMPILATIONS) - start == 2
    start = len(COMPILATIONS)
    state, metrics = steps.train_step(frozen, state, batch)
    assert len(COMPILATIONS) == start, "train_step compiled again after compile_train_step"
    np.testing.assert_allclose(float(metrics["loss"]), float(expected_metrics["loss"]), rtol=1e-6)
    for got, want in zip(jax.tree.leaves(state.trainable), jax.tree.leaves(expected.trainable)):
        np.testing.assert_allclose(np.asarray(got), np.asarray(want), rtol=1e-5, atol=1e-7)

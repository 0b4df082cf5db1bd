"""ViNT and GNM through the whole pipeline (issue 17, item 5): their methods' configs, the `learn_angle` labels, a
tiny GNM trained from scratch and then by D-CLING and early fusion from it (`dcling train --init`), the frozen
model and its BatchNorm statistics untouched while the copy's move, and the runs as policies and in the
topological navigator."""

from __future__ import annotations

import dataclasses

import jax
import numpy as np
import pytest
from flax import traverse_util

from dcling_jax.models.config import MODEL_PRESETS, GNMConfig, ViNTConfig
from dcling_jax.training.config import ConfigError, load_config
from tests.helpers.train_runs import CONFIGS, QUIET, checkpoint_steps, run_in_process, train_args

pytestmark = pytest.mark.fast_compile  # plumbing, not numerics: XLA optimisation off (tests/helpers/compile_mode.py)

TINY_CONFIG = CONFIGS / "finetune_tiny.yaml"
TWO_STEPS = ("max_steps=2", *QUIET)


def test_vint_and_gnm_methods_read_their_own_model_configs_and_presets():
    vint = load_config(TINY_CONFIG, ["model=vint_tiny", "obs_encoding_size=16"], method="vint_dcling")
    assert vint.model == dataclasses.replace(MODEL_PRESETS["vint_tiny"], obs_encoding_size=16)
    assert isinstance(load_config(TINY_CONFIG, ["model=gnm"], method="gnm_ft").model, GNMConfig)
    assert load_config(TINY_CONFIG, ["model=vint"], method="vint").model == ViNTConfig()
    assert vint.alpha == 0.5 and load_config(TINY_CONFIG, method="nomad_ft").alpha == 1e-4  # the public configs'
    assert load_config(TINY_CONFIG, ["model=gnm", "alpha=0.1"], method="gnm").alpha == 0.1
    presets = r"method gnm_ft trains a gnm model; its presets are \['gnm', 'gnm_small', 'gnm_tiny'\]"
    with pytest.raises(ConfigError, match=presets):
        load_config(TINY_CONFIG, method="gnm_ft")  # the file's `model: tiny` is NoMaD's
    with pytest.raises(ConfigError, match="learn_angle.*NoMaD's waypoints are .x, y. only"):
        load_config(TINY_CONFIG, ["learn_angle=true"], method="nomad_ft")


def test_a_vint_init_from_a_pth_asks_for_the_conversion_first(tmp_path):
    from dcling_jax.errors import UserError
    from dcling_jax.weights import load_init

    with pytest.raises(UserError, match=r"convert the vint file first \(`dcling convert .*vint.pth DIR`\)"):
        load_init(tmp_path / "vint.pth", ViNTConfig())


def test_learn_angle_labels_hold_the_heading_change_as_cosine_and_sine():
    from dcling_jax.data.sampling import Trajectory, compute_actions

    n = 12
    yaw = np.linspace(0.3, 1.4, n)
    positions = np.cumsum(np.stack([np.cos(yaw), np.sin(yaw)], axis=1) * 0.25, axis=0)
    traj = Trajectory("t", "", positions, yaw, None)
    plain, goal = compute_actions(traj, 2, 6, 5, 1, 0.25)
    angled, goal_angled = compute_actions(traj, 2, 6, 5, 1, 0.25, learn_angle=True)
    assert plain.shape == (5, 2) and angled.shape == (5, 4)
    np.testing.assert_array_equal(angled[:, :2], plain)
    np.testing.assert_array_equal(goal_angled, goal)
    turn = yaw[3:8] - yaw[2]
    np.testing.assert_allclose(angled[:, 2:], np.stack([np.cos(turn), np.sin(turn)], axis=1), atol=1e-6)


@pytest.fixture(scope="module")
def gnm_run(tiny_data, tmp_path_factory):
    """Two steps of gnm_ft from random weights (the tiny GNM), the base model of the D-CLING test."""
    workdir = tmp_path_factory.mktemp("gnm") / "gnm_ft"
    assert run_in_process(train_args("gnm_ft", workdir, tiny_data, "model=gnm_tiny", *TWO_STEPS)) == 0
    assert checkpoint_steps(workdir) == [2]
    return workdir


def _tiny_inputs(policy, goals: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    w, h = policy.config.image_size
    t = policy.config.num_obs_frames
    obs = rng.integers(0, 256, (t, h, w, 3), dtype=np.uint8)
    depth = rng.uniform(0, 1, (t, h, w)).astype(np.float32) if policy.needs_depth else None
    return obs, rng.integers(0, 256, (goals, h, w, 3), dtype=np.uint8), depth


@pytest.mark.slow  # a GNM train step's compilation: 90 s on 2 cores
def test_a_gnm_trains_its_batchnorm_statistics_and_runs_as_a_policy(gnm_run):
    from dcling_jax.navigation.policy import Policy
    from dcling_jax.training.checkpoint import Checkpointer

    with Checkpointer(gnm_run / "checkpoints", save_every_steps=1, keep=1, metadata={}) as checkpointer:
        state = checkpointer.restore_latest(set_aside=False).state
    stats = traverse_util.flatten_dict(state["batch_stats"], sep="/")
    assert stats and all(not np.array_equal(v, np.ones_like(v) if k.endswith("var") else np.zeros_like(v))
                         for k, v in stats.items())  # every BatchNorm trained: none at the constructor's 0 / 1
    policy = Policy.from_checkpoint(gnm_run)
    obs, goals, _ = _tiny_inputs(policy, goals=3)
    waypoints, distances = policy.sample(obs, goals, np.zeros(3), 4, jax.random.key(0))
    assert waypoints.shape == (3, 4, policy.config.len_traj_pred, 2) and distances.shape == (3,)
    np.testing.assert_array_equal(waypoints[:, 0], waypoints[:, 3])  # one regressed trajectory, no samples
    assert not np.allclose(waypoints[0], waypoints[1])  # each goal its own
    with pytest.raises(ValueError, match="no exploration mode"):
        policy.sample(obs, goals, np.ones(3), 4, jax.random.key(0))


@pytest.mark.slow
def test_gnm_dcling_from_a_trained_gnm_keeps_it_bitwise_and_navigates(gnm_run, tiny_data, tmp_path):
    from dcling_jax.navigation.policy import Policy
    from dcling_jax.navigation.topomap import Navigator
    from dcling_jax.weights import read_checkpoint

    workdir = tmp_path / "gnm_dcling"
    assert run_in_process(train_args("gnm_dcling", workdir, tiny_data, "model=gnm_tiny", *TWO_STEPS, init=gnm_run)) == 0
    base = traverse_util.flatten_dict(read_checkpoint(gnm_run).params, sep="/")
    tuned = traverse_util.flatten_dict(read_checkpoint(workdir).params, sep="/")
    for key, value in base.items():  # params/... and batch_stats/...: the frozen model is the base, bitwise
        collection, rest = key.split("/", 1)
        np.testing.assert_array_equal(tuned[f"{collection}/rgb/{rest}"], value, err_msg=key)
    copy_stats = [k for k in base if k.startswith("batch_stats/")]
    assert all(not np.array_equal(tuned[k.replace("batch_stats/", "batch_stats/depth/")], base[k]) for k in copy_stats)

    policy = Policy.from_checkpoint(workdir)
    obs, goals, depth = _tiny_inputs(policy, goals=4)
    navigator = Navigator(policy, goals, goal_node=3, radius=1, num_samples=2, localization="learned")
    step = navigator.step(obs, depth)
    assert step.waypoints.shape == (2, policy.config.len_traj_pred, 2) and step.subgoal_node is not None
    with pytest.raises(ValueError, match="no exploration mode"):
        navigator.explore_step(obs, depth)

    early = tmp_path / "gnm_ef"  # early fusion from the same GNM: the GNM part starts as it, the depth encoder fresh
    assert run_in_process(train_args("gnm_ef", early, tiny_data, "model=gnm_tiny", "max_steps=1", *QUIET,
                                     init=gnm_run)) == 0
    policy = Policy.from_checkpoint(early)
    obs, goals, depth = _tiny_inputs(policy, goals=2)
    waypoints, _ = policy.sample(obs, goals, np.zeros(2), 1, jax.random.key(0), obs_depth=depth)
    assert waypoints.shape == (2, 1, policy.config.len_traj_pred, 2) and np.all(np.isfinite(waypoints))
    with pytest.raises(ValueError, match="reads depth"):
        policy.sample(obs, goals, np.zeros(2), 1, jax.random.key(0))


@pytest.mark.slow
def test_vint_trains_from_scratch_and_runs_as_a_policy(tiny_data, tmp_path):
    from dcling_jax.navigation.policy import Policy

    workdir = tmp_path / "vint_ft"
    assert run_in_process(train_args("vint_ft", workdir, tiny_data, "model=vint_tiny", *TWO_STEPS)) == 0
    policy = Policy.from_checkpoint(workdir)
    obs, goals, _ = _tiny_inputs(policy, goals=2)
    waypoints, distances = policy.sample(obs, goals, np.zeros(2), 3, jax.random.key(0))
    assert waypoints.shape == (2, 3, policy.config.len_traj_pred, 2) and np.all(np.isfinite(distances))

"""Policy: checkpoint loading, the reference deployment runs through the Policy, the uint8 front end, the
Navigator driven by real policies (NoMaD and D-CLING with depth)."""

from __future__ import annotations

import jax
import numpy as np
import pytest

from dcling_jax.actions import deployment_metres_per_unit
from dcling_jax.data.images import imagenet_normalize, resize
from dcling_jax.errors import UserError
from dcling_jax.navigation.policy import Policy
from dcling_jax.navigation.topomap import Navigator, NavigatorController
from dcling_jax.weights import load_nomad_params
from tests.helpers.tiny import TINY, random_params

pytestmark = pytest.mark.fast_compile  # plumbing, not numerics: XLA optimisation off (tests/helpers/compile_mode.py)

# Row 0 of pred_x0 divides by sqrt(alphas_cumprod[9]) = 0.0049, which turns ~2e-6 rounding into ~2e-4.
TOLERANCES = {"context": 1e-4, "noise_pred": 1e-4, "pred_x0_t9": 1e-3, "pred_x0": 1e-4, "trajectory": 1e-4,
              "naction": 1e-4, "waypoints": 1e-3, "chosen_waypoint": 1e-4}


def _nhwc_obs(ref, i):
    """in_obs_img[i] (12, 96, 96), four frames stacked on channels -> (4, 96, 96, 3)."""
    return ref["in_obs_img"][i].reshape(4, 3, 96, 96).transpose(0, 2, 3, 1)


@pytest.fixture(scope="module")
def seed0_policy(seed0_checkpoint):
    return Policy.from_checkpoint(seed0_checkpoint)


@pytest.mark.full_optimisation  # the reference tolerances
@pytest.mark.parametrize("run, index, mask, cond", [("gc", 0, 0, "out_obsgoal_cond_nomask"), ("ex", 1, 1, "out_obsgoal_cond_mask")])
def test_policy_reproduces_the_reference_deployment_runs(seed0_policy, ref, run, index, mask, cond):
    out = seed0_policy.rollout(
        _nhwc_obs(ref, index),
        ref["in_goal_img"][index : index + 1].transpose(0, 2, 3, 1),
        np.array([mask]),
        ref[f"{run}_init_noise"][None],
        ref[f"{run}_step_noise"][:, None],
    )
    out = jax.tree.map(np.asarray, out)
    ours = {
        "context": out["context"][0],
        "noise_pred": out["noise_pred"][:, 0],
        "pred_x0_t9": out["pred_x0"][0, 0],
        "pred_x0": out["pred_x0"][1:, 0],
        "trajectory": out["trajectory"][:, 0],
        "naction": out["naction"][0],
        "waypoints": out["waypoints"][0],
        "chosen_waypoint": out["waypoints"][0, 0, 2] * deployment_metres_per_unit(),
    }
    theirs = {
        "context": ref[cond][index],
        "noise_pred": ref[f"{run}_noise_pred"],
        "pred_x0_t9": ref[f"{run}_pred_x0"][0],
        "pred_x0": ref[f"{run}_pred_x0"][1:],
        "trajectory": ref[f"{run}_trajectory"],
        "naction": ref[f"{run}_final_naction"],
        "waypoints": ref[f"{run}_waypoints"],
        "chosen_waypoint": ref[f"{run}_chosen_waypoint"],
    }
    np.testing.assert_allclose(ref[f"{run}_obs_cond"][0], theirs["context"], atol=0)
    for name, tol in TOLERANCES.items():
        np.testing.assert_allclose(ours[name], theirs[name], atol=tol, rtol=0, err_msg=f"{run}_{name}")
    dist_ref = ref["dist_out_nomask" if mask == 0 else "dist_out_mask"][index, 0]
    np.testing.assert_allclose(out["distances"][0], dist_ref, atol=1e-4, rtol=1e-5)


@pytest.fixture(scope="module")
def tiny_policy(tiny_nomad_checkpoint):
    return Policy.from_checkpoint(tiny_nomad_checkpoint)


def _images(rng, n, h=32, w=32):
    return rng.integers(0, 256, (n, h, w, 3), dtype=np.uint8)


# The tiny-model tests share shapes (2 goals, 2 samples; radius 0, so every window holds 2 nodes),
# so that they share the compiled functions.


def test_checkpoint_attributes_and_nomad_params(tiny_policy, tiny_nomad_checkpoint, tiny_dcling_checkpoint):
    assert tiny_policy.method.name == "nomad" and tiny_policy.config == TINY
    assert not tiny_policy.needs_depth and tiny_policy.max_depth_m == 10.0
    params, config = load_nomad_params(tiny_nomad_checkpoint)
    assert config == TINY
    np.testing.assert_array_equal(
        params["dist_pred_net"]["network_4"]["kernel"], tiny_policy.params["dist_pred_net"]["network_4"]["kernel"]
    )
    with pytest.raises(UserError, match="'dcling' model"):
        load_nomad_params(tiny_dcling_checkpoint)
    with pytest.raises(UserError, match="does not exist"):
        Policy.from_checkpoint(tiny_nomad_checkpoint.parent / "missing")
    with pytest.raises(UserError, match="neither a model checkpoint"):
        Policy.from_checkpoint(tiny_nomad_checkpoint / "params")


def test_sample_matches_the_uint8_front_end_and_explicit_noise(tiny_policy):
    rng = np.random.default_rng(0)
    obs, goals = _images(rng, 4), _images(rng, 2)
    mask = np.array([0, 1])
    key = jax.random.key(7)
    waypoints, distances = tiny_policy.sample(obs, goals, mask, 2, key)
    assert waypoints.shape == (2, 2, 8, 2) and distances.shape == (2,)
    init, steps = tiny_policy.sampling_noise(key, 2, 2)
    out = tiny_policy.rollout(imagenet_normalize(obs), imagenet_normalize(goals), mask, init, steps)
    # Normalising on the host or inside the compiled function rounds differently (~1e-7), amplified by the
    # t = 9 step of the sampler.
    np.testing.assert_allclose(waypoints, out["waypoints"], atol=1e-4)
    np.testing.assert_allclose(distances, out["distances"], atol=1e-5)
    _, goal_distances = tiny_policy.encode_goals(obs_frames=obs, obs_depth=None, goal_images=goals)
    np.testing.assert_allclose(goal_distances[0], distances[0], atol=1e-5)
    assert not np.allclose(goal_distances[1], distances[1], atol=1e-5)  # goal 1 was masked in `sample`
    assert not np.allclose(waypoints[0, 0], waypoints[0, 1])  # different noise per sample


def test_frames_of_another_size_are_resized_without_crop(tiny_policy):
    rng = np.random.default_rng(1)
    obs, goals = _images(rng, 4, 24, 48), _images(rng, 2, 24, 48)
    small_obs = np.stack([resize(f, (32, 32), center_crop=False) for f in obs])
    small_goals = np.stack([resize(f, (32, 32), center_crop=False) for f in goals])
    key = jax.random.key(0)
    big = tiny_policy.sample(obs, goals, np.zeros(2), 2, key)
    small = tiny_policy.sample(small_obs, small_goals, np.zeros(2), 2, key)
    for a, b in zip(big, small):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_bad_inputs_are_refused_with_the_reason(tiny_policy, tiny_dcling_checkpoint):
    rng = np.random.default_rng(2)
    with pytest.raises(ValueError, match="uint8"):
        tiny_policy.sample(_images(rng, 4).astype(np.float32), _images(rng, 1), [0], 1, jax.random.key(0))
    with pytest.raises(ValueError, match="4 frames"):
        tiny_policy.sample(_images(rng, 3), _images(rng, 1), [0], 1, jax.random.key(0))
    with pytest.raises(ValueError, match="one entry per goal"):
        tiny_policy.sample(_images(rng, 4), _images(rng, 2), [0], 1, jax.random.key(0))
    with pytest.raises(ValueError, match="reads no depth"):
        tiny_policy.sample(_images(rng, 4), _images(rng, 1), [0], 1, jax.random.key(0), obs_depth=np.zeros((4, 32, 32)))
    with pytest.raises(ValueError, match="reads depth"):
        Policy.from_checkpoint(tiny_dcling_checkpoint).sample(_images(rng, 4), _images(rng, 1), [0], 1, jax.random.key(0))


def test_navigator_runs_a_route_with_a_real_policy(tiny_policy):
    rng = np.random.default_rng(3)
    nav = Navigator(tiny_policy, _images(rng, 2, 24, 32), radius=0, num_samples=2)
    for _ in range(3):
        step = nav.step(_images(rng, 4, 24, 32))
        assert step.waypoints.shape == (2, 8, 2) and np.all(np.isfinite(step.waypoints))
        assert step.window_start <= step.closest_node <= step.subgoal_node < step.window_start + len(step.distances)
        np.testing.assert_allclose(step.waypoint, step.waypoints[0, 2] * 0.05, rtol=1e-6)
    explore = nav.explore_step(_images(rng, 4, 24, 32))
    assert explore.waypoints.shape == (2, 8, 2) and np.all(np.isfinite(explore.waypoints))


def test_dcling_policy_reads_depth_through_the_navigator(tiny_dcling_checkpoint):
    policy = Policy.from_checkpoint(tiny_dcling_checkpoint)
    assert policy.needs_depth and policy.max_depth_m == 5.0
    assert set(policy.encode_goals(np.zeros((4, 32, 32, 3), np.uint8), np.zeros((4, 32, 32)), np.zeros((2, 32, 32, 3), np.uint8))[0]) == {"rgb", "depth"}
    rng = np.random.default_rng(4)
    topomap, obs = _images(rng, 2), _images(rng, 4)
    near, far = (Navigator(policy, topomap, radius=0, num_samples=2, seed=0).step(obs, np.full((4, 32, 32), d, np.float32)) for d in (0.1, 0.9))
    np.testing.assert_array_equal(near.distances, far.distances)  # dcling's distance head is the frozen NoMaD's
    assert not np.allclose(near.waypoints, far.waypoints)
    assert np.all(np.isfinite(near.waypoints)) and np.all(np.isfinite(far.waypoints))


def test_controller_from_checkpoint_acts(tiny_nomad_checkpoint):
    from dataclasses import dataclass

    @dataclass
    class Frame:
        rgb: np.ndarray
        depth_m: np.ndarray
        pose: tuple

    rng = np.random.default_rng(5)
    controller = NavigatorController.from_checkpoint(str(tiny_nomad_checkpoint), radius=0, num_samples=2)
    controller.reset([Frame(img, np.ones((24, 32), np.float32), (0, 0, 0)) for img in _images(rng, 2, 24, 32)])
    history = [Frame(img, np.ones((24, 32), np.float32), (0, 0, 0)) for img in _images(rng, 4, 24, 32)]
    waypoint = controller.act(history)
    assert waypoint.shape == (2,) and np.all(np.isfinite(waypoint))
    assert controller.last_info["waypoints"].shape == (2, 8, 2)


def test_a_training_work_dir_loads_its_newest_good_ema_weights_and_moves_nothing(tmp_path):
    from dcling_jax.methods import get_method
    from dcling_jax.training.checkpoint import Checkpointer
    from dcling_jax.weights import read_checkpoint

    method = get_method("dcling")
    frozen, trainable = method.split(random_params("dcling", seed=2))
    metadata = {"method": "dcling", "config": {"max_depth_m": 7.0}, "model": TINY.to_dict(),
                "action_stats": {"min": [-1.0, -2.0], "max": [3.0, 2.0]}}
    checkpoints = tmp_path / "checkpoints"
    with Checkpointer(checkpoints, save_every_steps=1, keep=3, metadata=metadata) as checkpointer:
        for step in (1, 2, 3):
            ema = jax.tree.map(lambda x: x + step, trainable)
            state = {"step": np.int32(step), "trainable": trainable, "ema": ema, "opt_state": {"count": np.zeros(1)}, "rng": np.zeros(2, np.uint32)}
            checkpointer.save(step, state, frozen)
    metadata_file = checkpoints / "3" / "metadata" / "metadata"
    metadata_file.write_bytes(metadata_file.read_bytes()[:5])
    for where in (tmp_path, checkpoints):  # the work directory or its checkpoints/ folder
        ckpt = read_checkpoint(where)
        assert ckpt.method == "dcling" and ckpt.config == TINY and ckpt.max_depth_m == 7.0
        assert ckpt.action_stats.min == (-1.0, -2.0) and ckpt.source.endswith("/2")
    np.testing.assert_array_equal(ckpt.params["zero_proj_cond"]["kernel"], trainable["zero_proj_cond"]["kernel"] + 2)
    np.testing.assert_array_equal(ckpt.params["rgb"]["dist_pred_net"]["network_0"]["kernel"], frozen["rgb"]["dist_pred_net"]["network_0"]["kernel"])
    assert (checkpoints / "3").is_dir() and not (checkpoints / "damaged").exists(), "a reader moved a training run's checkpoint"

"""Topomap navigation logic (the reference navigate loop) driven by a scripted fake policy."""

import types
from dataclasses import dataclass

import numpy as np
import pytest

from dcling_jax.navigation.topomap import (
    Navigator,
    NavigatorController,
    choose_subgoal,
    goal_window,
    localize,
)

H = W = 4


def topomap(num_nodes):
    """Node n's image is filled with the value n, so the fake policy can tell which nodes it was given."""
    return np.stack([np.full((H, W, 3), n, np.uint8) for n in range(num_nodes)])


class ScriptedPolicy:
    """Predicts distance |node - position| + offset for a scripted robot position, one position per call.

    The context of node n is n; sampled waypoints encode (node, sample index) so tests can see the subgoal."""

    needs_depth = True
    max_depth_m = 10.0
    config = types.SimpleNamespace(num_obs_frames=4)

    def __init__(self, positions, offset=0.0):
        self.positions = list(positions)
        self.offset = offset
        self.windows = []
        self.batch_sizes = []
        self.depths = []
        self.sample_calls = []

    def encode_goals(self, obs_frames, obs_depth, goal_images):
        nodes = goal_images[:, 0, 0, 0].astype(np.float32)
        self.batch_sizes.append(len(nodes))
        self.windows.append(list(dict.fromkeys(nodes.astype(int).tolist())))  # without the padding
        self.depths.append(obs_depth)
        position = self.positions.pop(0)
        return nodes[:, None].repeat(8, axis=1), np.abs(nodes - position) + self.offset

    def sample_actions(self, context, num_samples, key):
        node = context[:, 0][:, None, None, None]
        sample_index = np.arange(num_samples, dtype=np.float32)[None, :, None, None]
        return np.broadcast_to(node + 0.1 * sample_index, (len(context), num_samples, 8, 2)).copy()

    def sample(self, obs_frames, goal_images, goal_mask, num_samples, key, obs_depth=None):
        self.sample_calls.append((goal_images.shape, np.asarray(goal_mask).tolist(), obs_depth))
        waypoints = np.full((len(goal_images), num_samples, 8, 2), -1.0, np.float32)
        return waypoints, np.zeros(len(goal_images), np.float32)


OBS = np.zeros((4, H, W, 3), np.uint8)


def test_pure_functions():
    assert goal_window(0, 4, 19) == (0, 5)
    assert goal_window(10, 4, 19) == (6, 15)
    assert goal_window(17, 4, 19) == (13, 19)
    assert goal_window(3, 4, 3) == (0, 3)
    assert localize(np.array([5.0, 2.0, 7.0]), start=6) == 7
    assert choose_subgoal(np.array([5.0, 2.0, 7.0]), close_threshold=3) == 2
    assert choose_subgoal(np.array([5.0, 3.0, 7.0]), close_threshold=3) == 1
    assert choose_subgoal(np.array([5.0, 7.0, 1.0]), close_threshold=3) == 2


def test_window_clipped_at_start_and_end():
    policy = ScriptedPolicy(positions=[0, 17, 17, 17])
    nav = Navigator(policy, topomap(20))
    nav.step(OBS)
    assert policy.windows[0] == [0, 1, 2, 3, 4, 5]
    nav.closest_node = 10
    nav.step(OBS)
    assert policy.windows[1] == list(range(6, 16))
    assert nav.closest_node == 15
    nav.step(OBS)
    assert policy.windows[2] == list(range(11, 20))
    assert nav.closest_node == 17
    nav.step(OBS)
    assert policy.windows[3] == list(range(13, 20))
    assert policy.batch_sizes == [10] * 4  # every window padded to 2 * radius + 2 nodes


def test_unpadded_windows_give_the_policy_only_the_window():
    policy = ScriptedPolicy(positions=[0])
    Navigator(policy, topomap(20), fixed_window=False).step(OBS)
    assert policy.batch_sizes == [6]


def test_advances_past_a_close_node_and_executes_first_sample_waypoint():
    near = ScriptedPolicy(positions=[2], offset=1.5)
    step = Navigator(near, topomap(20)).step(OBS)
    assert (step.closest_node, step.subgoal_node, step.window_start) == (2, 3, 0)
    np.testing.assert_allclose(step.waypoint, [3 * 0.05, 3 * 0.05])
    assert step.waypoints.shape == (8, 8, 2)
    np.testing.assert_allclose(step.waypoints[:, 0, 0], 3 + 0.1 * np.arange(8), rtol=1e-6)

    far = ScriptedPolicy(positions=[2], offset=3.0)
    step = Navigator(far, topomap(20), max_v=0.4, frame_rate=2).step(OBS)
    assert (step.closest_node, step.subgoal_node) == (2, 2)
    np.testing.assert_allclose(step.waypoint, [2 * 0.2, 2 * 0.2])
    np.testing.assert_allclose(step.distances, [5, 4, 3, 4, 5, 6])


def test_walks_the_route_and_reaches_an_intermediate_goal():
    policy = ScriptedPolicy(positions=[0, 2, 4, 6, 8, 9, 10], offset=0.5)
    nav = Navigator(policy, topomap(20), goal_node=10)
    steps = [nav.step(OBS) for _ in range(7)]
    assert [s.closest_node for s in steps] == [0, 2, 4, 6, 8, 9, 10]
    assert [s.reached_goal for s in steps] == [False] * 6 + [True]
    assert max(max(w) for w in policy.windows) == 10
    assert steps[-1].subgoal_node == 10


def test_explore_step_masks_the_goal_and_keeps_topomap_state():
    policy = ScriptedPolicy(positions=[])
    nav = Navigator(policy, topomap(5), num_samples=3)
    step = nav.explore_step(OBS)
    assert policy.sample_calls == [((1, H, W, 3), [1], None)]
    assert step.waypoints.shape == (3, 8, 2) and step.closest_node is None and not step.reached_goal
    np.testing.assert_allclose(step.waypoint, [-0.05, -0.05])
    assert nav.closest_node == 0


def test_rejects_bad_topomap_and_goal():
    with pytest.raises(ValueError, match="uint8"):
        Navigator(ScriptedPolicy([]), topomap(3).astype(np.float32))
    with pytest.raises(ValueError, match="goal_node"):
        Navigator(ScriptedPolicy([]), topomap(3), goal_node=3)


@dataclass
class Frame:
    rgb: np.ndarray
    depth_m: np.ndarray
    pose: tuple


def test_controller_waits_for_context_then_navigates_with_normalised_depth():
    policy = ScriptedPolicy(positions=[1])
    controller = NavigatorController(policy, radius=2)
    route = [Frame(img, np.ones((H, W), np.float32), (n, 0.0, 0.0)) for n, img in enumerate(topomap(6))]
    controller.reset(route)
    history = [Frame(OBS[0], np.full((H, W), 4.0 * k, np.float32), (0.0, 0.0, 0.0)) for k in range(5)]
    np.testing.assert_array_equal(controller.act(history[:3]), [0.0, 0.0])
    assert controller.last_info == {"waiting_for_frames": 1}
    waypoint = controller.act(history)
    assert policy.windows == [[0, 1, 2, 3]]
    np.testing.assert_allclose(policy.depths[0][:, 0, 0], [0.4, 0.8, 1.0, 1.0])
    np.testing.assert_allclose(waypoint, [0.1, 0.1])
    assert controller.last_info["closest_node"] == 1 and controller.last_info["subgoal_node"] == 2
    assert not controller.last_info["reached_goal"]


def test_controller_requires_reset():
    with pytest.raises(RuntimeError, match="reset"):
        NavigatorController(ScriptedPolicy([])).act([])


def test_ground_truth_localisation_uses_node_positions_not_the_policy():
    # the policy insists the robot is at node 0; the robot is truly 0.2 m past node 3 (nodes 0.45 m apart)
    policy = ScriptedPolicy(positions=[0, 0])
    positions = np.stack([0.45 * np.arange(10), np.zeros(10)], axis=-1)
    nav = Navigator(policy, topomap(10), radius=4, max_v=0.45, frame_rate=3, localization="ground_truth", node_positions=positions)
    step = nav.step(OBS, position=np.array([1.55, 0.0]))
    np.testing.assert_allclose(step.distances[:5], np.abs(0.45 * np.arange(5) - 1.55) / 0.15, rtol=1e-5)
    np.testing.assert_allclose(step.predicted_distances[:5], np.arange(5))
    assert step.closest_node == 3 and step.subgoal_node == 4  # 0.2 m = 1.3 frames < close_threshold 3
    step = nav.step(OBS, position=np.array([0.45 * 9, 0.1]))
    assert step.closest_node == 8  # the window (4 +- 4) does not reach the goal node yet
    assert not step.reached_goal


def test_ground_truth_localisation_needs_positions():
    with pytest.raises(ValueError, match="node_positions"):
        Navigator(ScriptedPolicy([]), topomap(3), localization="ground_truth")
    with pytest.raises(ValueError, match="localization"):
        Navigator(ScriptedPolicy([]), topomap(3), localization="gps")
    nav = Navigator(ScriptedPolicy([0]), topomap(3), localization="ground_truth", node_positions=np.zeros((3, 2)))
    with pytest.raises(ValueError, match="position"):
        nav.step(OBS)


def test_controller_localises_on_the_frames_poses():
    policy = ScriptedPolicy(positions=[0])
    controller = NavigatorController(policy, radius=2, localization="ground_truth", max_v=0.45, frame_rate=3)
    controller.reset([Frame(img, np.ones((H, W), np.float32), (0.45 * n, 0.0, 0.0)) for n, img in enumerate(topomap(6))])
    history = [Frame(OBS[0], np.ones((H, W), np.float32), (0.9, 0.05, 0.0)) for _ in range(4)]
    controller.act(history)
    assert controller.last_info["closest_node"] == 2

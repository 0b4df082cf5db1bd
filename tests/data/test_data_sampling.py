"""Sample construction against hand-computed values on the synthetic dataset (straight, turn, short)."""

import numpy as np
import pytest
from PIL import Image

from dcling_jax.data import format as fmt
from dcling_jax.data.config import DatasetSpec
from dcling_jax.data.images import aspect_crop_box, imagenet_normalize, load_frame, resize
from dcling_jax.data.sampling import SampleConfig, build_index, draw_goal, make_sample
from dcling_jax.data.synthetic import decode_frame_id, write_synthetic_dataset

STEP, RADIUS, HEADING, N = 0.25, 2.0, 0.3, 40


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    return write_synthetic_dataset(tmp_path_factory.mktemp("synthetic"), length=N, step_m=STEP, heading=HEADING, radius_m=RADIUS)


def spec_for(dataset, **kwargs):
    data, splits = dataset
    return DatasetSpec("synthetic", str(data), str(splits / "train"), str(splits / "test"), metric_waypoint_spacing=STEP, **kwargs)


class ScriptedRng:
    """Stands in for np.random.Generator: returns scripted draws and records the bounds asked for."""

    def __init__(self, values):
        self.values, self.calls = list(values), []

    def integers(self, low, high=None):
        self.calls.append((low, high))
        return self.values.pop(0)


def test_index_lists_hand_computed_times_and_max_goal(dataset):
    index = build_index(spec_for(dataset, end_slack=3), "train", SampleConfig())
    expected = [(k, t, min(20, N - t - 1)) for k in (0, 1) for t in range(3, N - 3 - 8)]
    assert index.samples.tolist() == [list(row) for row in expected]
    assert len(index.goals) == N + N + 3  # every frame of the split, the short trajectory too


def test_waypoint_spacing_two_scales_times_and_max_goal(dataset):
    index = build_index(spec_for(dataset, waypoint_spacing=2), "train", SampleConfig())
    expected = [(k, t, min(20, (N - t - 1) // 2)) for k in (0, 1) for t in range(6, N - 16)]
    assert index.samples.tolist() == [list(row) for row in expected]
    row = 0
    sample = make_sample(index, row, ScriptedRng([3]), SampleConfig(), 0)
    ids = [decode_frame_id(frame) for frame in sample["obs_frames"]]
    assert ids == [(0, 0), (0, 2), (0, 4), (0, 6)]
    assert decode_frame_id(sample["goal_image"]) == (0, 12)
    np.testing.assert_allclose(sample["actions"], [[k, 0.0] for k in range(1, 9)], atol=1e-5)
    assert sample["distance"] == 3


def test_straight_line_actions_goal_and_masks(dataset):
    index = build_index(spec_for(dataset), "train", SampleConfig())
    row = index.samples.tolist().index([0, 10, 20])
    for offset in (1, 3, 4, 19, 20):
        rng = ScriptedRng([offset])
        sample = make_sample(index, row, rng, SampleConfig(), 7)
        assert rng.calls == [(0, 21)]
        np.testing.assert_allclose(sample["actions"], [[k, 0.0] for k in range(1, 9)], atol=1e-5)
        np.testing.assert_allclose(sample["goal_pos"], [offset, 0.0], atol=1e-5)
        assert sample["distance"] == offset and sample["distance"].dtype == np.int32
        assert sample["action_mask"] == float(3 < offset < 20)
        assert sample["dataset_index"] == 7
        assert [decode_frame_id(f) for f in sample["obs_frames"]] == [(0, 7), (0, 8), (0, 9), (0, 10)]
        assert decode_frame_id(sample["goal_image"]) == (0, 10 + offset)


def test_turn_actions_follow_the_circle(dataset):
    index = build_index(spec_for(dataset), "train", SampleConfig())
    row = index.samples.tolist().index([1, 5, 20])
    sample = make_sample(index, row, ScriptedRng([6]), SampleConfig(), 0)
    angles = np.arange(1, 9) * STEP / RADIUS
    expected = np.stack([RADIUS * np.sin(angles), RADIUS * (1 - np.cos(angles))], axis=1) / STEP
    np.testing.assert_allclose(sample["actions"], expected, atol=1e-5)
    assert np.all(sample["actions"][:, 1] > 0)  # a left turn goes to +y
    goal_angle = 6 * STEP / RADIUS
    np.testing.assert_allclose(sample["goal_pos"], [RADIUS * np.sin(goal_angle) / STEP, RADIUS * (1 - np.cos(goal_angle)) / STEP], atol=1e-5)


def test_negative_draws_any_frame_of_the_split(dataset):
    index = build_index(spec_for(dataset), "train", SampleConfig())
    row = index.samples.tolist().index([0, 30, 9])
    short_goal = 2 * N + 1  # frame 1 of the short trajectory
    rng = ScriptedRng([0, short_goal])
    sample = make_sample(index, row, rng, SampleConfig(), 0)
    assert rng.calls == [(0, 10), (len(index.goals), None)]
    assert sample["distance"] == 20 and sample["action_mask"] == 0.0
    assert decode_frame_id(sample["goal_image"]) == (2, 1)
    # as the reference: goal_pos is the current trajectory's position at the negative's frame index
    np.testing.assert_allclose(sample["goal_pos"], [1 - 30, 0.0], atol=1e-5)
    assert draw_goal(index, row, ScriptedRng([0, 5]), SampleConfig()) == (0, 5, 20, True)


def test_short_trajectory_gives_no_samples(dataset):
    index = build_index(spec_for(dataset), "train", SampleConfig())
    assert 2 not in set(index.samples[:, 0].tolist())
    assert index.trajectories[2].name == "short"


def test_depth_is_metres_over_max_depth_clipped(dataset, tmp_path):
    index = build_index(spec_for(dataset), "train", SampleConfig(with_depth=True, max_depth_m=5.0))
    row = index.samples.tolist().index([0, 10, 20])
    sample = make_sample(index, row, ScriptedRng([2]), SampleConfig(with_depth=True, max_depth_m=5.0), 0)
    expected = (1.0 + 0.1 * np.arange(7, 11)) / 5.0
    assert sample["obs_depth"].shape == (4, 96, 96) and sample["obs_depth"].dtype == np.float32
    np.testing.assert_allclose(sample["obs_depth"], np.broadcast_to(expected[:, None, None], (4, 96, 96)), atol=1e-6)
    deep = make_sample(index, row, ScriptedRng([2]), SampleConfig(with_depth=True, max_depth_m=1.5), 0)["obs_depth"]
    np.testing.assert_allclose(deep[:, 0, 0], np.minimum((1.0 + 0.1 * np.arange(7, 11)) / 1.5, 1.0), atol=1e-6)


def test_invalid_depth_reads_zero(tmp_path):
    depth = np.full((2, 12, 16), 3.0)
    depth[0, :6] = np.nan
    depth[0, 6:, :8] = 0.0
    fmt.write_trajectory(tmp_path / "d", "t", np.zeros((2, 12, 16, 3), np.uint8), np.zeros((2, 2)), np.zeros(2), depth, "test")
    fmt.write_split(tmp_path / "s", ["t"])
    index = build_index(DatasetSpec("d", str(tmp_path / "d"), str(tmp_path / "s"), metric_waypoint_spacing=0.25), "train", SampleConfig(context_size=0, len_traj_pred=1))
    from dcling_jax.data.sampling import load_depth

    out = load_depth(index.trajectories[0], 0, SampleConfig(image_size=(16, 12), max_depth_m=6.0))
    assert np.all(out[:6] == 0) and np.all(out[6:, :8] == 0)
    np.testing.assert_allclose(out[6:, 8:], 0.5)


def test_depth_requested_on_dataset_without_depth_names_it(tmp_path):
    data, splits = write_synthetic_dataset(tmp_path, with_depth=False)
    with pytest.raises(fmt.DatasetError, match="straight.*has no depth"):
        build_index(DatasetSpec("plain", str(data), str(splits / "train"), metric_waypoint_spacing=0.25), "train", SampleConfig(with_depth=True))


@pytest.mark.parametrize("width,height", [(200, 120), (100, 120), (170, 160), (160, 120)])
def test_preprocessing_matches_pil_within_one_grey_level(tmp_path, width, height):
    rng = np.random.default_rng(0)
    path = tmp_path / "frame.jpg"
    Image.fromarray(rng.integers(0, 256, (height, width, 3), dtype=np.uint8)).save(path)
    pil = Image.open(path).convert("RGB")
    if width > height:
        crop_w, crop_h = int(height * 4 / 3), height
    else:
        crop_w, crop_h = width, int(width * 3 / 4)
    # torchvision center_crop: pad too-small sides (floor half left/top), round the offset of larger ones
    left = -((crop_w - width) // 2) if crop_w > width else round((width - crop_w) / 2)
    top = -((crop_h - height) // 2) if crop_h > height else round((height - crop_h) / 2)
    reference = np.asarray(pil.crop((left, top, left + crop_w, top + crop_h)).resize((96, 96), Image.BICUBIC)).astype(int)
    ours = load_frame(path, (96, 96)).astype(int)
    assert ours.shape == (96, 96, 3) and ours.dtype == np.int64
    assert np.abs(ours - reference).max() <= 1
    deployment = np.asarray(pil.resize((96, 96), Image.BICUBIC)).astype(int)
    assert np.abs(resize(pil, (96, 96), center_crop=False).astype(int) - deployment).max() <= 1


def test_crop_box_hand_values():
    assert aspect_crop_box(200, 120) == (20, 0, 180, 120)
    assert aspect_crop_box(100, 120) == (0, 22, 100, 97)  # round(22.5) == 22 (half to even), as torchvision
    assert aspect_crop_box(170, 160) == (-21, 0, 192, 160)  # width 213 > 170: padded 21 left, 22 right
    assert aspect_crop_box(160, 120) == (0, 0, 160, 120)


def test_imagenet_normalize_numpy_and_jax():
    import jax.numpy as jnp

    frames = np.array([[[[0, 128, 255]]]], np.uint8)
    expected = (np.array([0, 128, 255]) / 255.0 - [0.485, 0.456, 0.406]) / [0.229, 0.224, 0.225]
    out = imagenet_normalize(frames)
    assert out.dtype == np.float32
    np.testing.assert_allclose(out[0, 0, 0], expected, rtol=1e-6)
    np.testing.assert_allclose(np.asarray(imagenet_normalize(jnp.asarray(frames))), out, rtol=1e-6)

"""The grain loader: determinism, exact resume, worker and shard independence, weighted mixing."""

import itertools

import numpy as np
import pytest

from dcling_jax.data.config import DatasetSpec
from dcling_jax.data.loader import make_loader
from dcling_jax.data.synthetic import decode_frame_id, write_synthetic_dataset


@pytest.fixture(scope="module")
def specs(tmp_path_factory):
    data, splits = write_synthetic_dataset(tmp_path_factory.mktemp("loader"), length=30)
    return [DatasetSpec("synthetic", str(data), str(splits / "train"), str(splits / "test"), metric_waypoint_spacing=0.25)]


def take(loader, n):
    return list(itertools.islice(iter(loader), n))


def assert_same(batches_a, batches_b):
    assert len(batches_a) == len(batches_b)
    for a, b in zip(batches_a, batches_b):
        assert a.keys() == b.keys()
        for key in a:
            np.testing.assert_array_equal(a[key], b[key], err_msg=key)


def sample_ids(batches):
    """(trajectory, current frame) of every sample, read from its newest observation frame."""
    return [decode_frame_id(frame[-1]) for batch in batches for frame in batch["obs_frames"]]


def test_batch_shapes_and_epoch_size(specs):
    loader = make_loader(specs, "train", 8, seed=0, with_depth=True)
    assert loader.samples_per_epoch == 2 * (30 - 3 - 8) and loader.steps_per_epoch == 38 // 8
    batch = next(iter(loader))
    shapes = {k: (v.shape, v.dtype.name) for k, v in batch.items()}
    assert shapes == {
        "obs_frames": ((8, 4, 96, 96, 3), "uint8"), "goal_image": ((8, 96, 96, 3), "uint8"),
        "obs_depth": ((8, 4, 96, 96), "float32"), "actions": ((8, 8, 2), "float32"), "distance": ((8,), "int32"),
        "action_mask": ((8,), "float32"), "goal_pos": ((8, 2), "float32"), "dataset_index": ((8,), "int32"),
        "sample_row": ((8,), "int32"),
    }


def test_same_seed_same_batches_other_seed_differs(specs):
    assert_same(take(make_loader(specs, "train", 8, seed=1), 3), take(make_loader(specs, "train", 8, seed=1), 3))
    a, b = take(make_loader(specs, "train", 8, seed=1), 2), take(make_loader(specs, "train", 8, seed=2), 2)
    assert sample_ids(a) != sample_ids(b)


def test_epoch_visits_every_sample_once_and_reshuffles(specs):
    loader = make_loader(specs, "train", 2, seed=0)
    ids = sample_ids(take(loader, 2 * 19))
    expected = sorted((k, t) for k in (0, 1) for t in range(3, 22))
    assert sorted(ids[:38]) == expected and sorted(ids[38:]) == expected
    assert ids[:38] != ids[38:]


def test_labels_are_consistent_with_the_frames(specs):
    for batch in take(make_loader(specs, "train", 19, seed=4, num_epochs=1), 2):
        for obs, goal, distance, mask in zip(batch["obs_frames"], batch["goal_image"], batch["distance"], batch["action_mask"]):
            traj, t = decode_frame_id(obs[-1])
            assert [decode_frame_id(f) for f in obs] == [(traj, t - 3 + i) for i in range(4)]
            if distance < 20:
                assert decode_frame_id(goal) == (traj, t + distance)
            assert mask == float(3 < distance < 20)


def test_resume_from_state_gives_the_same_next_batches(specs):
    reference = take(make_loader(specs, "train", 8, seed=5), 7)
    it = iter(make_loader(specs, "train", 8, seed=5))
    for _ in range(4):
        next(it)
    state = it.get_state()
    fresh = iter(make_loader(specs, "train", 8, seed=5))
    fresh.set_state(state)
    assert_same([next(fresh) for _ in range(3)], reference[4:])


def test_orbax_checkpoint_round_trip_of_the_iterator(specs, tmp_path):
    import grain
    import orbax.checkpoint as ocp

    reference = take(make_loader(specs, "train", 4, seed=6), 5)
    it = iter(make_loader(specs, "train", 4, seed=6))
    next(it), next(it)
    with ocp.CheckpointManager(tmp_path / "ckpt") as manager:
        manager.save(2, args=ocp.args.Composite(data=grain.checkpoint.CheckpointSave(it)))
        manager.wait_until_finished()
    restored = iter(make_loader(specs, "train", 4, seed=6))
    with ocp.CheckpointManager(tmp_path / "ckpt") as manager:
        manager.restore(2, args=ocp.args.Composite(data=grain.checkpoint.CheckpointRestore(restored)))
    assert_same([next(restored) for _ in range(3)], reference[2:])


def test_two_workers_give_the_same_batches_as_none(specs):
    assert_same(take(make_loader(specs, "train", 8, seed=3, worker_count=2, with_depth=True), 5),
                take(make_loader(specs, "train", 8, seed=3, with_depth=True), 5))


def test_shards_partition_the_global_stream(specs):
    whole = sample_ids(take(make_loader(specs, "train", 4, seed=7, num_epochs=1, drop_remainder=False), 10))
    shards = [sample_ids(take(make_loader(specs, "train", 4, seed=7, num_epochs=1, shard_index=i, shard_count=2,
                                          drop_remainder=False), 10)) for i in range(2)]
    assert shards[0] == whole[0::2] and shards[1] == whole[1::2]


def test_unshuffled_loader_is_in_order(specs):
    ids = sample_ids(take(make_loader(specs, "test", 19, seed=0, shuffle=False, num_epochs=1), 5))
    assert ids == [(k, t) for k in (0, 1) for t in range(3, 22)]


def test_weights_set_the_mixing_proportions(specs):
    double = [specs[0], DatasetSpec(**{**specs[0].__dict__, "name": "again", "weight": 3.0})]
    loader = make_loader(double, "train", 38, seed=0)
    assert loader.samples_per_epoch == 38 + 3 * 38
    counts = np.bincount(np.concatenate([b["dataset_index"] for b in take(loader, 4)]), minlength=2)
    assert counts.tolist() == [38, 114]


def test_dataset_without_samples_is_an_error(tmp_path):
    data, splits = write_synthetic_dataset(tmp_path, length=10)
    with pytest.raises(ValueError, match="no samples"):
        make_loader([DatasetSpec("tiny", str(data), str(splits / "train"), metric_waypoint_spacing=0.25)], "train", 2, seed=0)

"""Checkpoints: exact round trips, keep-last-K, a damaged latest checkpoint, and the grain iterator position."""

import json

import grain
import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from dcling_jax.training.checkpoint import CHECKSUMS_FILE, CheckpointError, Checkpointer, checkpoint_metadata, read_metadata
from dcling_jax.training.config import config_from_dict

pytestmark = pytest.mark.fast_compile  # plumbing, not numerics: XLA optimisation off (tests/helpers/compile_mode.py)


def _state(seed):
    key = jax.random.key(seed)
    params = {"dense": {"kernel": jax.random.normal(key, (3, 4)), "bias": jnp.full((4,), float(seed))}}
    tx = optax.adamw(1e-3)
    return {"params": params, "ema": params, "opt": tx.init(params), "step": jnp.asarray(seed), "rng": key}


def _frozen(seed):
    return {"rgb": {"w": jnp.arange(6.0).reshape(2, 3) + seed}}


def _assert_same(a, b):
    a = jax.tree.map(lambda x: jax.random.key_data(x) if jnp.issubdtype(x.dtype, jax.dtypes.prng_key) else x, a)
    b = jax.tree.map(lambda x: jax.random.key_data(x) if jnp.issubdtype(x.dtype, jax.dtypes.prng_key) else x, b)
    assert jax.tree.structure(a) == jax.tree.structure(b)
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


def test_save_interval_keep_last_and_exact_restore(tmp_path):
    with Checkpointer(tmp_path / "ckpt", save_every_steps=2, keep=2, metadata={"method": "dcling"}) as ckpt:
        written = [ckpt.save(step, _state(step), _frozen(step)) for step in range(1, 6)]
        assert written == [False, True, False, True, False]
        assert ckpt.save(5, _state(5), _frozen(5), force=True)
        assert not ckpt.save(5, _state(5), _frozen(5), force=True)
        assert ckpt.steps() == [4, 5]
        restored = ckpt.restore_latest(_state(0), _frozen(0))
    assert restored.step == 5 and restored.damaged == []
    _assert_same(restored.state, _state(5))
    _assert_same(restored.frozen, _frozen(5))
    assert restored.metadata == {"method": "dcling"}


def test_restore_without_templates_gives_the_arrays_as_saved(tmp_path):
    with Checkpointer(tmp_path, 1, 1, {}) as ckpt:
        ckpt.save(3, _state(3), _frozen(3))
    with Checkpointer(tmp_path, 1, 1, {}) as ckpt:
        restored = ckpt.restore_latest()
    np.testing.assert_array_equal(restored.state["params"]["dense"]["kernel"], _state(3)["params"]["dense"]["kernel"])
    np.testing.assert_array_equal(restored.frozen["rgb"]["w"], _frozen(3)["rgb"]["w"])


def test_weights_only_restores_the_ema_and_the_frozen_tree_as_numpy(tmp_path):
    """What a policy reads: the state's `ema` alone (not the trainable copy or the optimiser), and the frozen tree."""
    state = _state(3)
    state["ema"] = jax.tree.map(lambda x: x + 1.0, state["params"])  # distinct from the trainable copy
    with Checkpointer(tmp_path, 1, 1, {}) as ckpt:
        ckpt.save(3, state, _frozen(3))
    with Checkpointer(tmp_path, 1, 1, {}) as ckpt:
        restored = ckpt.restore_latest(set_aside=False, weights_only=True)
    assert set(restored.state) == {"ema"}
    assert all(isinstance(x, np.ndarray) for x in jax.tree.leaves(restored.state))
    _assert_same(restored.state["ema"], state["ema"])
    _assert_same(restored.frozen, _frozen(3))


def test_an_empty_directory_restores_nothing(tmp_path):
    with Checkpointer(tmp_path, 1, 1, {}) as ckpt:
        assert ckpt.restore_latest(_state(0), _frozen(0)) is None


def _largest_file(folder):
    return max((p for p in folder.rglob("*") if p.is_file()), key=lambda p: p.stat().st_size)


@pytest.mark.parametrize("damage", ["state data", "metadata json"])
def test_a_truncated_latest_checkpoint_is_reported_and_the_previous_one_restored(tmp_path, damage, caplog):
    directory = tmp_path / "ckpt"
    with Checkpointer(directory, 1, 3, {"run": "x"}) as ckpt:
        for step in (1, 2, 3):
            ckpt.save(step, _state(step), _frozen(step))
    if damage == "state data":
        damaged_file = _largest_file(directory / "3" / "state")
    else:
        damaged_file = directory / "3" / "metadata" / "metadata"
    damaged_file.write_bytes(damaged_file.read_bytes()[:5])

    with Checkpointer(directory, 1, 3, {"run": "x"}) as ckpt:
        restored = ckpt.restore_latest(_state(0), _frozen(0))
        assert restored.step == 2
        assert [step for step, _ in restored.damaged] == [3]
        assert "checkpoint" in caplog.text and "/3 cannot be restored" in caplog.text
        _assert_same(restored.state, _state(2))
        assert (directory / "damaged" / "3").is_dir()
        assert ckpt.steps() == [1, 2]
        assert ckpt.save(3, _state(33), _frozen(33))
        _assert_same(ckpt.restore_latest(_state(0), _frozen(0)).state, _state(33))


def _three_checkpoints(directory):
    with Checkpointer(directory, 1, 3, {"format_version": 2}) as ckpt:
        for step in (1, 2, 3):
            ckpt.save(step, _state(step), _frozen(step))


def test_flipped_bytes_in_the_latest_checkpoint_are_caught_by_its_checksums(tmp_path, caplog):
    """Bytes flipped inside an OCDBT data file restore silently without the manifest (orbax checks no content)."""
    directory = tmp_path / "ckpt"
    _three_checkpoints(directory)
    damaged_file = _largest_file(directory / "3" / "state" / "ocdbt.process_0" / "d")
    data = bytearray(damaged_file.read_bytes())
    data[len(data) // 2: len(data) // 2 + 64] = bytes(b ^ 0xFF for b in data[len(data) // 2: len(data) // 2 + 64])
    damaged_file.write_bytes(bytes(data))
    with Checkpointer(directory, 1, 3, {}) as ckpt:
        restored = ckpt.restore_latest(_state(0), _frozen(0))
    assert restored.step == 2 and "checksum mismatch in state/" in restored.damaged[0][1]
    _assert_same(restored.state, _state(2))
    assert "tensorstore" not in caplog.text
    assert (directory / "damaged" / "3").is_dir()


def test_a_checkpoint_without_its_manifest_is_unfinished_and_skipped(tmp_path):
    directory = tmp_path / "ckpt"
    _three_checkpoints(directory)
    (directory / "3" / CHECKSUMS_FILE).unlink()
    with Checkpointer(directory, 1, 3, {}) as ckpt:
        restored = ckpt.restore_latest(_state(0), _frozen(0))
    assert restored.step == 2 and "save did not finish" in restored.damaged[0][1]


def test_a_run_stopped_while_saving_its_first_checkpoint_starts_afresh(tmp_path):
    directory = tmp_path / "ckpt"
    with Checkpointer(directory, 1, 3, {"format_version": 2}) as ckpt:
        ckpt.save(1, _state(1), _frozen(1))
    (directory / "1" / CHECKSUMS_FILE).unlink()  # killed between orbax's commit and the manifest
    with Checkpointer(directory, 1, 3, {}) as ckpt:
        assert ckpt.restore_latest(set_aside=False) is None and (directory / "1").is_dir()  # a reader moves nothing
        assert ckpt.restore_latest(_state(0), _frozen(0)) is None
    assert (directory / "damaged" / "1").is_dir() and not (directory / "1").exists()  # kept, out of the way


def test_reading_without_set_aside_moves_nothing_and_a_second_damage_keeps_the_first(tmp_path):
    directory = tmp_path / "ckpt"
    _three_checkpoints(directory)
    state_file = _largest_file(directory / "3" / "state")
    state_file.write_bytes(state_file.read_bytes()[:5])
    with Checkpointer(directory, 1, 3, {}) as ckpt:
        assert ckpt.restore_latest(set_aside=False).step == 2
    assert (directory / "3").is_dir() and not (directory / "damaged").exists()
    with Checkpointer(directory, 1, 3, {}) as ckpt:
        assert ckpt.restore_latest(_state(0), _frozen(0)).step == 2
        ckpt.save(3, _state(3), _frozen(3))
    state_file = _largest_file(directory / "3" / "state")
    state_file.write_bytes(state_file.read_bytes()[:5])
    with Checkpointer(directory, 1, 3, {}) as ckpt:
        assert ckpt.restore_latest(_state(0), _frozen(0)).step == 2
    assert sorted(p.name for p in (directory / "damaged").iterdir()) == ["3", "3.1"]


def test_a_state_that_matches_no_checkpoint_raises_and_moves_nothing(tmp_path):
    with Checkpointer(tmp_path, 1, 3, {}) as ckpt:
        ckpt.save(1, _state(1), _frozen(1))
        other = {"params": {"different": jnp.zeros((7,))}}
        with pytest.raises(CheckpointError, match="fresh workdir"):
            ckpt.restore_latest(other, _frozen(0))
        assert ckpt.steps() == [1]


class _Numbers:
    def __len__(self):
        return 20

    def __getitem__(self, index):
        return np.array([index, 2 * index])

    def __repr__(self):
        return "_Numbers(20)"


def _loader():
    sampler = grain.samplers.IndexSampler(20, shuffle=True, seed=3, num_epochs=2)
    return grain.DataLoader(
        data_source=_Numbers(), sampler=sampler, operations=[grain.transforms.Batch(4)], worker_count=0
    )


def test_the_grain_iterator_resumes_at_the_saved_position(tmp_path):
    iterator = iter(_loader())
    with Checkpointer(tmp_path, 1, 2, {}) as ckpt:
        for step in range(1, 4):
            next(iterator)
            ckpt.save(step, _state(step), _frozen(step), data_iterator=iterator)
        expected = [next(iterator) for _ in range(5)]

    fresh = iter(_loader())
    with Checkpointer(tmp_path, 1, 2, {}) as ckpt:
        restored = ckpt.restore_latest(_state(0), _frozen(0), data_iterator=fresh)
    assert restored.step == 3
    resumed = [next(fresh) for _ in range(5)]
    for a, b in zip(resumed, expected):
        np.testing.assert_array_equal(a, b)
    assert not np.array_equal(next(iter(_loader())), expected[0])


def test_metadata_carries_config_method_model_and_action_stats(tmp_path):
    dataset = {"d": {"data_folder": "x", "train": "t", "metric_waypoint_spacing": 0.25}}
    config = config_from_dict({"method": "dcling_rgb", "datasets": dataset, "encoding_size": 64})
    metadata = checkpoint_metadata(config, {"min": np.array([-2.5, -4.0]), "max": [5.0, 4.0]})
    with Checkpointer.for_run(tmp_path, config, {"min": np.array([-2.5, -4.0]), "max": [5.0, 4.0]}) as ckpt:
        assert ckpt.save(config.checkpoint.save_every_steps, _state(1), _frozen(1))
    stored = read_metadata(tmp_path)
    assert stored == json.loads(json.dumps(metadata))
    assert stored["method"] == "dcling_rgb" and stored["model"]["encoding_size"] == 64
    assert stored["action_stats"] == {"min": [-2.5, -4.0], "max": [5.0, 4.0]}
    assert config_from_dict(stored["config"]) == config
    with pytest.raises(CheckpointError, match="step 7"):
        read_metadata(tmp_path, step=7)


def test_a_train_state_saved_before_it_had_batch_stats_restores_with_them_empty(tmp_path):
    from dcling_jax.training.state import TrainState

    params = _state(1)["params"]
    state = TrainState.create(params, optax.adamw(1e-3), seed=3)
    before = {k: v for k, v in state.to_dict().items() if k != "batch_stats"}  # the state as saved until now
    with Checkpointer(tmp_path, 1, 1, {}) as ckpt:
        ckpt.save(2, before, {})
    fresh = TrainState.create(jax.tree.map(jnp.zeros_like, params), optax.adamw(1e-3), seed=0)
    with Checkpointer(tmp_path, 1, 1, {}) as ckpt:
        restored = ckpt.restore_latest(fresh, {})
    assert isinstance(restored.state, TrainState) and restored.state.batch_stats == {}
    _assert_same(restored.state.to_dict(), state.to_dict())
    with_stats = fresh.replace(batch_stats={"bn": {"mean": jnp.zeros(3)}})  # a state that needs them is not fooled
    with Checkpointer(tmp_path, 1, 1, {}) as ckpt, pytest.raises(CheckpointError, match="can be restored"):
        ckpt.restore_latest(with_stats, {}, set_aside=False)

"""The offline benchmark: hand-checked metrics, the fixed positive test sequences, and `dcling eval offline`."""

import json

import jax
import numpy as np
import pytest
import yaml

from dcling_jax.actions import NOMAD_ACTION_STATS
from dcling_jax.cli import main as cli_main
from dcling_jax.data.config import DatasetSpec
from dcling_jax.data.synthetic import write_synthetic_dataset
from dcling_jax.evaluation import offline
from dcling_jax.models.store import ModelMeta, save_model
from tests.helpers.tiny import TINY

pytestmark = pytest.mark.fast_compile  # plumbing, not numerics: XLA optimisation off (tests/helpers/compile_mode.py)

SPACING_M = 0.25  # the synthetic dataset's metres per frame


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    data, splits = write_synthetic_dataset(tmp_path_factory.mktemp("synthetic"), size=(64, 48))
    return DatasetSpec("synthetic", str(data), str(splits / "train"), str(splits / "test"), SPACING_M)


def test_score_is_hand_checked_in_metres():
    # Label: 8 waypoints one unit apart along x; prediction: the same shifted one unit forward; 0.15 m per unit.
    labels = np.stack([np.arange(1.0, 9.0), np.zeros(8)], axis=-1)[None]
    shifted = (labels + np.array([1.0, 0.0]))[:, None]
    out = offline.score(shifted, labels, metres_per_unit=0.15, ndtw_threshold_m=0.5)
    # Every waypoint 0.15 m off; DTW pairs p1-r1 and p8-r8 (0.15 m each), p_i with r_{i+1} free: 0.3 m / 8.
    assert out["ade"] == pytest.approx(0.15, abs=1e-6)
    assert out["fde"] == pytest.approx(0.15, abs=1e-6)
    assert out["dtw"] == pytest.approx(0.3 / 8, abs=1e-6)
    assert out["ndtw"] == pytest.approx(np.exp(-0.3 / 8 / 0.5), abs=1e-6)
    assert "min_ade" not in out


def test_score_averages_sequences_and_takes_the_first_sample():
    labels = np.zeros((2, 8, 2))
    labels[:, :, 0] = np.arange(1.0, 9.0)
    predictions = np.repeat(labels[:, None], 2, axis=1)
    predictions[0, 0, :, 1] += 2.0  # sequence 0, first sample: 2 units to the left everywhere
    predictions[1, 1, :, 1] += 4.0  # sequence 1, second sample: off; its first sample is exact
    out = offline.score(predictions, labels, metres_per_unit=0.5)
    assert out["ade"] == pytest.approx((1.0 + 0.0) / 2, abs=1e-6)  # 2 units = 1 m, then 0 m
    assert out["fde"] == pytest.approx(0.5, abs=1e-6)
    assert out["min_ade"] == pytest.approx(0.0, abs=1e-6)  # each sequence has an exact sample
    assert out["max_ndtw"] == pytest.approx(1.0, abs=1e-6)


def test_sequences_are_positive_fixed_by_the_seed_and_independent_of_depth(dataset):
    args = {"context_size": 3, "len_traj_pred": 8, "image_size": (32, 32)}
    a = offline.draw_sequences(dataset, 12, seed=3, **args)
    b = offline.draw_sequences(dataset, 12, seed=3, with_depth=True, **args)
    c = offline.draw_sequences(dataset, 12, seed=4, **args)
    assert len(a) == 12 and a.obs_frames.shape == (12, 4, 32, 32, 3) and a.goal_image.shape == (12, 32, 32, 3)
    assert a.obs_depth is None and b.obs_depth.shape == (12, 4, 32, 32)
    np.testing.assert_array_equal(a.labels, b.labels)
    np.testing.assert_array_equal(a.goal_image, b.goal_image)
    assert not np.array_equal(a.labels, c.labels)
    assert a.metres_per_unit == SPACING_M
    # Positive samples move: the synthetic robot drives 1 unit per frame, so the 8th waypoint is 8 units away.
    np.testing.assert_allclose(np.linalg.norm(a.labels[:, -1], axis=-1), 8.0, rtol=0.06)


def test_a_split_without_enough_positive_samples_gives_what_it_has(dataset):
    seqs = offline.draw_sequences(dataset, 10_000, seed=0, context_size=3, len_traj_pred=8, image_size=(32, 32))
    assert 0 < len(seqs) < 10_000


def test_predictions_are_batched_deterministic_and_scored(tiny_policy, dataset):
    seqs = offline.draw_sequences(dataset, 27, seed=0, context_size=3, len_traj_pred=8, image_size=(32, 32))
    key = jax.random.key(1)
    first = offline.evaluate_sequences(tiny_policy, seqs, key)  # two batches of 20, the second padded
    again = offline.evaluate_sequences(tiny_policy, seqs, key)
    assert first["predictions_m"].shape == (27, 1, 8, 2)
    np.testing.assert_array_equal(first["predictions_m"], again["predictions_m"])
    expected = offline.score(first["predictions_m"] / SPACING_M, seqs.labels, SPACING_M)
    assert first["metrics"] == pytest.approx(expected, rel=1e-5)
    assert set(first["metrics"]) == {"ade", "fde", "dtw", "ndtw"}


def test_cli_prints_the_table_and_writes_json(tiny_policy, dataset, tmp_path, capsys):
    ckpt = save_model(tmp_path / "ckpt", jax.tree.map(np.asarray, tiny_policy.params), ModelMeta("nomad", TINY, NOMAD_ACTION_STATS.to_dict(), {}))
    data = tmp_path / "data.yaml"
    block = {"data_folder": dataset.data_folder, "train": dataset.train, "test": dataset.test,
             "metric_waypoint_spacing": SPACING_M}
    data.write_text(yaml.safe_dump({"datasets": {"synthetic": block, "train_only": {**block, "test": None}}}))
    out = tmp_path / "results.json"
    rc = cli_main(["eval", "offline", "--checkpoint", str(ckpt), "--data", str(data), "--out", str(out),
                   "--sequences", "5", "--seed", "0"])
    assert rc == 0
    results = json.loads(out.read_text())
    assert list(results["datasets"]) == ["synthetic"]  # the dataset without a test split is left out
    row = results["datasets"]["synthetic"]["models"]["ckpt"]
    assert results["datasets"]["synthetic"]["num_sequences"] == 5 and row["ade"] > 0 and 0 < row["ndtw"] <= 1
    printed = capsys.readouterr().out
    assert "| ckpt |" in printed and f"{row['ade']:.3f}" in printed


def test_cli_names_a_config_without_test_splits(tmp_path, capsys):
    data = tmp_path / "data.yaml"
    data.write_text(yaml.safe_dump({"datasets": {"d": {"data_folder": str(tmp_path), "train": str(tmp_path),
                                                       "metric_waypoint_spacing": 0.1}}}))
    rc = cli_main(["eval", "offline", "--checkpoint", str(tmp_path), "--data", str(data)])
    assert rc == 2
    assert "no dataset has a `test` split" in capsys.readouterr().err


@pytest.mark.parametrize("text, message", [("- a\n- b\n", "data.yaml: expected a mapping, got list"),
                                           ("datasets: {d: [\n", "data.yaml: cannot read the config")])
def test_cli_names_a_data_file_that_is_not_a_mapping(tmp_path, capsys, text, message):
    data = tmp_path / "data.yaml"
    data.write_text(text)
    rc = cli_main(["eval", "offline", "--checkpoint", str(tmp_path), "--data", str(data)])
    assert rc == 2
    assert message in capsys.readouterr().err


def _straight_sequences(n, annotations=None):
    labels = np.broadcast_to(np.stack([np.arange(1.0, 9.0), np.zeros(8)], axis=-1), (n, 8, 2)).astype(np.float32)
    empty = np.zeros((n, 1, 1, 1, 3), np.uint8)
    return offline.Sequences("d", empty, empty[:, 0], None, labels.copy(), 0.15, annotations=annotations or {})


def test_straight_line_baseline_and_annotated_subsets_are_scored():
    flags = np.array([True, False, True, False])
    seqs = _straight_sequences(4, {"obstacle_ahead": flags})
    seqs.labels[flags, :, 1] = 2.0  # the flagged sequences swerve 2 units (0.3 m) to the left
    out = offline.scored(offline.straight_line(seqs), seqs)
    assert out["metrics"]["ade"] == pytest.approx(0.15, abs=1e-6)  # half the sequences 0.3 m off
    assert out["subsets"]["obstacle_ahead"]["ade"] == pytest.approx(0.3, abs=1e-6)
    assert set(out["subsets"]) == {"obstacle_ahead"}
    assert offline.scored(offline.straight_line(seqs), _straight_sequences(4, {"none": ~np.ones(4, bool)}))["subsets"] == {}


def test_sequences_carry_their_frames_and_the_datasets_annotations(dataset):
    from dcling_jax.data.format import read_split, read_traj_data, write_frame_annotations

    names = read_split(dataset.test)
    lengths = {name: len(read_traj_data(f"{dataset.data_folder}/{name}")[0]) for name in names}
    args = {"context_size": 3, "len_traj_pred": 8, "image_size": (32, 32)}
    try:
        write_frame_annotations(dataset.data_folder, {"even": {n: np.arange(k) % 2 == 0 for n, k in lengths.items()},
                                                      "partial": {names[0]: np.ones(lengths[names[0]], bool)}})
        seqs = offline.draw_sequences(dataset, 12, seed=3, **args)
    finally:
        (offline.Path(dataset.data_folder) / "frame_annotations.json").unlink()
    assert len(seqs.frames) == 12 and all(name in lengths for name, _ in seqs.frames)
    np.testing.assert_array_equal(seqs.annotations["even"], [t % 2 == 0 for _, t in seqs.frames])
    assert "partial" not in seqs.annotations or len(names) == 1  # flags missing for a trajectory: not a subset
    np.testing.assert_array_equal(offline.draw_sequences(dataset, 12, seed=3, **args).labels, seqs.labels)


def test_table_in_spacing_units_marks_models_no_better_than_straight():
    row = {"ade": 0.3, "fde": 0.6, "dtw": 0.15, "ndtw": 0.5, "subsets": {"obstacle_ahead": {"ade": 0.15, "fde": 0.3, "dtw": 0.1, "ndtw": 0.7}}}
    straight = {"ade": 0.45, "fde": 0.3, "dtw": 0.2, "ndtw": 0.4, "subsets": {"obstacle_ahead": {"ade": 0.6, "fde": 0.9, "dtw": 0.3, "ndtw": 0.2}}}
    results = {"protocol": {"prediction": "first sample", "seed": 0, "ndtw_threshold_m": 0.5}, "baselines": ["straight"],
               "datasets": {"d": {"num_sequences": 10, "metres_per_unit": 0.15, "subsets": {"obstacle_ahead": 4},
                                  "models": {"m": row, "straight": straight}}}}
    table = offline.format_table(results, ("ade", "fde", "ndtw"), units="spacing")
    assert "| m | 2.000 | 4.000* | 0.500 |" in table  # FDE 0.6 m = 4 units, worse than straight's 0.3 m
    assert "| straight (baseline) | 3.000 | 2.000 | 0.400 |" in table
    subset = offline.format_table(results, ("ade",), subset="obstacle_ahead")
    assert "| m | 0.150 |" in subset and "'obstacle_ahead' per dataset: d 4" in subset
    with pytest.raises(ValueError, match="units"):
        offline.format_table(results, units="feet")


def test_malformed_frame_annotations_are_refused_naming_the_file(tmp_path):
    from dcling_jax.data.format import DatasetError, read_frame_annotations

    assert read_frame_annotations(tmp_path) == {}
    (tmp_path / "frame_annotations.json").write_text('{"obstacle_ahead": [1, 0]}')
    with pytest.raises(DatasetError, match="frame_annotations.json"):
        read_frame_annotations(tmp_path)

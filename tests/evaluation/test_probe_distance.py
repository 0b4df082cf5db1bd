"""experiments/probe_distance.py: the ridge probes recover what the inputs carry, and the model probe reads the
policy's own distances."""

import json

import jax
import numpy as np
import pytest
import yaml

from dcling_jax.actions import NOMAD_ACTION_STATS
from dcling_jax.data.synthetic import write_synthetic_dataset
from dcling_jax.models.store import ModelMeta, save_model
from tests.helpers.experiments import experiment_script
from tests.helpers.tiny import TINY

pytestmark = pytest.mark.fast_compile  # plumbing, not numerics: XLA optimisation off (tests/helpers/compile_mode.py)


@pytest.fixture(scope="module")
def probe():
    with experiment_script("probe_distance") as module:
        yield module


@pytest.fixture(scope="module")
def data_yaml(tmp_path_factory):
    root = tmp_path_factory.mktemp("probe")
    data, splits = write_synthetic_dataset(root, size=(64, 48))
    block = {"data_folder": str(data), "train": str(splits / "train"), "test": str(splits / "test"),
             "metric_waypoint_spacing": 0.25}
    path = root / "data.yaml"
    path.write_text(yaml.safe_dump({"datasets": {"synthetic": block}}))
    return path


def test_ridge_recovers_a_linear_target_and_cannot_beat_the_constant_on_noise(probe):
    rng = np.random.default_rng(0)
    x = rng.normal(size=(500, 5)) * [1.0, 10.0, 0.1, 1.0, 1.0] + 3.0
    y = x @ np.array([1.0, -0.2, 5.0, 0.0, 2.0]) + 7.0
    assert probe.ridge_mse(x[:400], y[:400], x[400:], y[400:]) < 1e-3 * y.var()
    noise = rng.normal(size=500) * 2.0
    assert probe.ridge_mse(x[:400], noise[:400], x[400:], noise[400:]) > 0.9 * noise[400:].var()


def test_pixels_carry_the_distance_of_the_synthetic_frames(probe, data_yaml, tmp_path, capsys):
    # The synthetic frames encode their index in the green channel, so |current - goal| is the distance.
    out = tmp_path / "probe.json"
    assert probe.main(["--data", str(data_yaml), "--train-samples", "300", "--test-samples", "100", "--out", str(out)]) == 0
    row = json.loads(out.read_text())["synthetic"]
    assert row["constant"] > 5.0 and row["ridge_pixels"] < 0.2 * row["constant"]
    assert "| synthetic |" in capsys.readouterr().out


def test_the_model_probe_reads_the_policys_own_distances(probe, data_yaml, tiny_policy, tmp_path):
    from dcling_jax.evaluation.offline import benchmark_specs

    spec = benchmark_specs(data_yaml)[0]
    args = probe.parse_args(["--data", str(data_yaml), "--train-samples", "100", "--test-samples", "40"])
    row = probe.probe(spec, args, tiny_policy)
    assert set(row) >= {"head", "ridge_context"} and np.isfinite(row["head"]) and np.isfinite(row["ridge_context"])

    samples = probe.draw(spec, "test", 3, 0, {"context_size": TINY.context_size, "len_traj_pred": TINY.len_traj_pred,
                                               "image_size": tuple(TINY.image_size)})
    context, distance = probe.model_outputs(tiny_policy, samples)
    for i in range(3):
        _, expected = tiny_policy.encode_goals(samples["obs_frames"][i], None, samples["goal_image"][i][None])
        np.testing.assert_allclose(distance[i], np.asarray(expected)[0], rtol=1e-4, atol=1e-4)
    assert context.shape == (3, TINY.encoding_size)


def test_a_checkpoint_is_probed_from_the_command_line(probe, data_yaml, tiny_policy, tmp_path, capsys):
    ckpt = save_model(tmp_path / "ckpt", jax.tree.map(np.asarray, tiny_policy.params),
                      ModelMeta("nomad", TINY, NOMAD_ACTION_STATS.to_dict(), {}))
    assert probe.main(["--data", str(data_yaml), "--model", str(ckpt), "--train-samples", "100", "--test-samples", "40"]) == 0
    header = capsys.readouterr().out.splitlines()[0]
    assert header == "| dataset | constant | ridge_pixels | head | ridge_context |"

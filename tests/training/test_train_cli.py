"""`dcling train` from the command line: two steps of every method's tiny config (NoMaD with and without --init),
the distance head's biases of a run from scratch, the refusals before any work, and the TensorBoard events of a run
with evaluation and images."""

from __future__ import annotations

import numpy as np
import pytest

from dcling_jax.methods import get_method
from dcling_jax.models.store import load_model
from dcling_jax.training.config import DistHeadInit
from dcling_jax.training.events import read_events
from dcling_jax.training.fit import init_distance_head
from tests.helpers.tiny import TINY
from tests.helpers.train_runs import (
    QUIET,
    checkpoint_steps,
    flatten,
    restore,
    run_in_process,
    train_args,
)

pytestmark = pytest.mark.fast_compile  # plumbing, not numerics: XLA optimisation off (tests/helpers/compile_mode.py)

METHODS = ("nomad_ft", "nomad_ef", "dcling", "dcling_rgb")
# Every run asks for the distance head's bias initialisation, which only a run from random weights applies.
TWO_STEPS = ("max_steps=2", "dist_head_init.hidden_bias=3.0", "dist_head_init.output_bias=10.0", *QUIET)
LR = 1e-3  # the tiny configs' lr


# Each case compiles its method's train step, or traces it again (30-70 s on 2 cores). The default run keeps D-CLING
# with --init, which takes the fit loop through every stage; the other cases run under -m slow. What nomad_ft adds
# is covered in the default run apart: its train step by tests/training/test_steps.py, `Method.init` without a NoMaD
# (on a toy model) and with one by tests/test_methods.py, and the distance head's biases by the test below.
DEFAULT_CASES = {("dcling", True)}
CASES = [
    pytest.param(method, with_init, id=f"{method}-{'init' if with_init else 'scratch'}",
                 marks=() if (method, with_init) in DEFAULT_CASES else pytest.mark.slow)
    for with_init in (False, True)
    for method in METHODS
    if with_init or not get_method(method).needs_pretrained
]


@pytest.mark.parametrize("method, with_init", CASES)
def test_two_step_run_of_every_method(method, with_init, tiny_data, tiny_nomad_model, tmp_path, capsys):
    workdir = tmp_path / method
    init = tiny_nomad_model if with_init else None
    assert run_in_process(train_args(method, workdir, tiny_data, *TWO_STEPS, init=init)) == 0
    assert "finished at step 2" in capsys.readouterr().out
    assert checkpoint_steps(workdir) == [2]
    assert (workdir / "config.yaml").is_file()
    saved = restore(workdir, 2)
    assert int(saved["state"]["step"]) == 2
    trained = {k.removeprefix("trainable/"): v for k, v in saved["state"].items() if k.startswith("trainable/")}
    params = {**saved["frozen"], **trained}

    nomad, _ = load_model(tiny_nomad_model)
    prefix = "".join(f"{part}/" for part in get_method(method).base_prefix)
    pretrained = {prefix + k: v for k, v in flatten(nomad).items()}
    assert pretrained.keys() <= params.keys()
    # Two AdamW steps move no weight by more than about 2 x lr; a fresh initialisation is far from the pre-trained one.
    distance = max(float(np.max(np.abs(params[k] - v))) for k, v in pretrained.items())
    if with_init:
        assert distance <= 3 * LR
        if method.startswith("dcling"):
            assert all(np.array_equal(saved["frozen"][k], v) for k, v in pretrained.items()), "frozen NoMaD changed"
    else:
        assert distance > 0.1
        head = {k.split("dist_pred_net/")[1]: v for k, v in params.items() if "dist_pred_net/" in k and k.endswith("bias")}
        assert sorted(head) == ["network_0/bias", "network_2/bias", "network_4/bias"]
        for name, bias in head.items():
            np.testing.assert_allclose(bias, 10.0 if name == "network_4/bias" else 3.0, atol=3 * LR)


def test_dist_head_init_sets_the_distance_heads_biases_and_nothing_else():
    params = get_method("nomad_ft").random_params(TINY, seed=0)
    initialised = init_distance_head(params, (), DistHeadInit(hidden_bias=3.0, output_bias=10.0))
    before, after = flatten(params), flatten(initialised)
    assert after.keys() == before.keys()
    changed = {k: v for k, v in after.items() if not np.array_equal(v, before[k])}
    expected = {"network_0/bias": 3.0, "network_2/bias": 3.0, "network_4/bias": 10.0}  # the last layer: the output
    assert sorted(changed) == [f"dist_pred_net/{name}" for name in expected]
    for name, value in expected.items():
        bias = changed[f"dist_pred_net/{name}"]
        assert bias.dtype == np.float32 and np.all(bias == value), name


def _one_error_line(capsys) -> str:
    """The error line (after any progress bars), and no traceback."""
    err = capsys.readouterr().err
    assert "Traceback" not in err, err
    line = err.strip().splitlines()[-1]
    assert line.startswith("dcling train: "), err
    return line


@pytest.mark.parametrize("method", [m for m in METHODS if get_method(m).needs_pretrained])
def test_a_method_that_starts_from_nomad_refuses_to_start_without_init(method, tiny_data, tmp_path, capsys):
    workdir = tmp_path / method
    assert run_in_process(train_args(method, workdir, tiny_data, *TWO_STEPS)) == 2
    assert "--init" in _one_error_line(capsys)
    assert not workdir.exists()


def test_a_first_start_in_another_runs_workdir_refuses_and_keeps_its_config(tiny_data, tmp_path, capsys):
    workdir = tmp_path / "run"
    workdir.mkdir()
    (workdir / "config.yaml").write_text("method: dcling\nlr: 0.5\n")
    assert run_in_process(train_args("nomad_ft", workdir, tiny_data, *TWO_STEPS)) == 2
    assert "another run" in _one_error_line(capsys)
    assert (workdir / "config.yaml").read_text() == "method: dcling\nlr: 0.5\n"
    assert sorted(p.name for p in workdir.iterdir()) == ["config.yaml"]


def test_a_workdir_whose_checkpoints_all_fail_is_a_user_error(tiny_data, tiny_nomad_model, tmp_path, capsys):
    from dcling_jax.training.checkpoint import Checkpointer

    workdir = tmp_path / "run"
    with Checkpointer(workdir / "checkpoints", 1, 1, {"method": "dcling"}) as other_run:
        other_run.save(1, {"weights": np.zeros(3, np.float32)}, {})
    # dcling with --init: the initialisation program of the dcling-init case above, compiled once for both
    assert run_in_process(train_args("dcling", workdir, tiny_data, *TWO_STEPS, init=tiny_nomad_model)) == 2
    assert "no checkpoint in" in _one_error_line(capsys)
    assert (workdir / "checkpoints" / "1").is_dir() and not (workdir / "checkpoints" / "damaged").exists()


@pytest.mark.slow  # a run with evaluation and images on: ~1.5 minutes
def test_tensorboard_events_hold_the_expected_tags(tiny_data, tiny_nomad_model, tmp_path):
    workdir = tmp_path / "run"
    assert run_in_process(train_args("dcling", workdir, tiny_data, "max_steps=2", init=tiny_nomad_model)) == 0
    events = read_events(workdir / "events")
    scalars = ("loss", "dist_loss", "diffusion_loss", "lr", "grad_norm", "samples_per_second")
    expected = {f"train/{name}" for name in scalars}
    expected |= {f"eval/synthetic/{name}" for name in ("gc_diffusion_loss", "gc_dist_loss", "gc_action_loss",
                                                       "uc_action_loss", "gc_action_cos_sim", "gc_ade_m", "gc_fde_m",
                                                       "uc_ade_m", "uc_fde_m", "random_diffusion_loss",
                                                       "gc_dist_constant_loss")}
    assert expected <= events.keys(), sorted(expected - events.keys())
    assert [step for step, _ in events["train/loss"]] == [1, 2]
    assert all(np.isfinite(value) for _, value in events["train/loss"])
    (step, image), = events["train/waypoints"]
    assert step == 2 and image.ndim == 3 and image.shape[-1] == 3 and image.std() > 0

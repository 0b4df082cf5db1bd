"""`dcling sim eval --checkpoint` with a converted full-size NoMaD checkpoint runs every scenario end to end.

The checkpoint is the reference seed-0 weights, written as a real torch file and converted by `dcling convert`'s
code path (the `seed0_checkpoint` fixture): the model a user gets from the public nomad.pth, in small frames and
one short trial per scenario.
"""

from __future__ import annotations

import json

import pytest

from dcling_jax.cli import main
from dcling_jax.models.config import NomadConfig
from dcling_jax.models.store import META_FILE, ModelMeta
from dcling_jax.sim.scenarios import SCENARIOS

pytestmark = pytest.mark.fast_compile  # plumbing, not numerics: XLA optimisation off (tests/helpers/compile_mode.py)


# -m slow: the full-size policy compiles for about 20 s on 2 cores. Covered in the default run piece by piece:
# `dcling sim eval` over every scenario (tests/sim/test_sim_episodes.py::test_cli_eval_builds_the_controller_...),
# a controller built from a checkpoint (tests/navigation/test_policy.py::test_controller_from_checkpoint_acts) and
# the converted full-size checkpoint through the Policy (test_policy_reproduces_the_reference_deployment_runs).
@pytest.mark.slow
def test_sim_eval_runs_all_scenarios_with_a_converted_checkpoint(seed0_checkpoint, tmp_path, capsys):
    meta = ModelMeta.from_json(json.loads((seed0_checkpoint / META_FILE).read_text()))
    assert meta.config == NomadConfig()  # the full-size model
    out = tmp_path / "eval"
    argv = ["sim", "eval", "--checkpoint", str(seed0_checkpoint), "--scenario", "all", "--trials", "1",
            "--image-size", "32", "24", "--max-steps", "3", "--out", str(out)]
    assert main(argv) == 0
    lines = [json.loads(line) for line in capsys.readouterr().out.splitlines() if line.startswith("{")]
    assert [line["scenario"] for line in lines] == list(SCENARIOS)
    for name in SCENARIOS:
        summary = json.loads((out / f"{name}_summary.json").read_text())
        assert 0.0 <= summary["success_rate"] <= 1.0
        assert summary["per_trial"] and (out / f"{name}_trial00.png").is_file()


def test_sim_eval_with_a_missing_or_foreign_checkpoint_is_one_line(tmp_path, capsys):
    notes = tmp_path / "notes"
    notes.mkdir()
    (notes / "todo.txt").write_text("not a checkpoint")
    for checkpoint, why in ((tmp_path / "missing", "does not exist"), (notes, "neither a model checkpoint")):
        argv = ["sim", "eval", "--checkpoint", str(checkpoint), "--scenario", "basic_obstacle", "--out", str(tmp_path / "eval")]
        assert main(argv) == 2
        err = capsys.readouterr().err
        assert err.startswith("dcling sim eval: ") and why in err and err.count("\n") == 1, err
    assert not (tmp_path / "eval").exists()

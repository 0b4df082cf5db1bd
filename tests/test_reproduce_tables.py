"""The closed-loop tables of experiments/reproduce.py: reference rows, intervals, and the lower-bound mark."""

import importlib.util
import json
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def reproduce():
    spec = importlib.util.spec_from_file_location("reproduce", ROOT / "experiments" / "reproduce.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _summary(out, where, model, scenario, successes, trials, interventions):
    from dcling_jax.sim.episodes import mean_ci95, wilson_ci95

    mean, lo, hi = mean_ci95(interventions)
    path = out / "closed_loop" / where / model / f"{scenario}_summary.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({"success_rate": successes / trials, "success_ci95": list(wilson_ci95(successes, trials)),
                                "interventions_per_trial": {"mean": mean, "ci95": [lo, hi]}}))


def test_table_has_reference_rows_intervals_and_marks_models_no_better_than_the_lower_bound(reproduce, tmp_path):
    columns = (("single_obstacle", "success"), ("single_obstacle", "interventions"))
    _summary(tmp_path, "reference", "expert", "single_obstacle", 10, 10, [0] * 10)
    _summary(tmp_path, "reference", "route", "single_obstacle", 2, 10, [1] * 8 + [0, 0])
    _summary(tmp_path, "ground_truth", "dcling", "single_obstacle", 8, 10, [0] * 8 + [1, 2])
    _summary(tmp_path, "ground_truth", "dcling_rgb", "single_obstacle", 2, 10, [3] * 10)
    reproduce.closed_loop_table(tmp_path, "t", "T", "ground_truth", ("dcling_rgb", "dcling", "nomad"), columns, 10)
    lines = (tmp_path / "t.md").read_text().splitlines()
    rows = {line.split(" | ")[0].lstrip("| "): line for line in lines if line.startswith("| ") and "---" not in line}
    assert list(rows)[1:] == ["expert (upper bound)", "along the mapped route (lower bound)", "D-CLING (RGB only)",
                              "D-CLING (RGB-D)", "NoMaD (zero-shot)"]
    assert "| 80% [49%, 94%] | 0.30 [" in rows["D-CLING (RGB-D)"] and "*" not in rows["D-CLING (RGB-D)"]
    assert "| 20% [6%, 51%]* | 3.00 [3.00, 3.00]* |" in rows["D-CLING (RGB only)"]  # no better than the route on either column
    assert rows["NoMaD (zero-shot)"].endswith("| - | - |")  # not run: a dash, not a number
    assert json.loads((tmp_path / "t.json").read_text())["nomad"] == {"single_obstacle": None}

"""experiments/reproduce.py: its scale files read with every key checked; the closed-loop tables' reference
rows, intervals, and the lower-bound mark; experiments/compare_models.py's cross-model tables."""

import json
from pathlib import Path

import numpy as np
import pytest
import yaml

from tests.helpers.experiments import experiment_script

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def reproduce():
    with experiment_script("reproduce") as module:
        yield module


@pytest.mark.parametrize("scale", ["smoke", "small", "full"])
def test_every_scale_file_reads(reproduce, scale):
    raw, read = reproduce.load_scale(ROOT / "experiments" / "scales" / f"reproduce_{scale}.yaml")
    assert read.seed == raw["seed"] and read.closed_loop.trials == raw["closed_loop"]["trials"]
    assert read.finetune.overrides == tuple(raw["finetune"]["overrides"])
    assert (ROOT / "experiments" / "configs" / read.pretrain.config).is_file()


@pytest.mark.parametrize("scale", ["smoke", "small", "full"])
@pytest.mark.parametrize("model", ["nomad", "vint", "gnm"])
def test_every_scale_configures_every_models_methods_alike(reproduce, scale, model):
    from dcling_jax.models.config import model_type

    _, read = reproduce.load_scale(ROOT / "experiments" / "scales" / f"reproduce_{scale}.yaml")
    family, overrides = reproduce.FAMILIES[model], read.models.get(model, ())
    datasets = {"d": {"data_folder": "d", "train": "d/train", "test": "d/test", "metric_waypoint_spacing": 0.15}}
    pretrain = reproduce.train_config(read.pretrain, family.finetune[0], "pretrain", datasets, Path("dc.yaml"), overrides)
    finetune = [reproduce.train_config(read.finetune, m, m, datasets, Path("dc.yaml"), overrides) for m in family.finetune]
    assert model_type(pretrain.model) == model and all(cfg.model == pretrain.model for cfg in finetune)
    assert pretrain.alpha == (1e-4 if model == "nomad" else 0.5) and (pretrain.dist_head_init is None or model == "nomad")
    protocols = [{k: v for k, v in cfg.to_dict().items() if k not in ("method", "run_name")} for cfg in finetune]
    assert all(p == protocols[0] for p in protocols)  # one protocol: the methods differ in nothing else


def test_a_misspelt_scale_key_names_the_file_and_the_closest_key(reproduce, tmp_path):
    text = (ROOT / "experiments" / "scales" / "reproduce_smoke.yaml").read_text()
    path = tmp_path / "scale.yaml"
    path.write_text(text.replace("  trials: 1", "  trails: 1"))
    with pytest.raises(SystemExit, match=r"scale.yaml: unknown key 'closed_loop.trails'; did you mean 'closed_loop.trials'"):
        reproduce.load_scale(path)


def test_set_changes_a_scale_key_and_names_a_misspelt_one(reproduce):
    path = ROOT / "experiments" / "scales" / "reproduce_small.yaml"
    raw, read = reproduce.load_scale(path, ["closed_loop.learned_localization=false", "offline.sequences=7"])
    assert not read.closed_loop.learned_localization and read.offline.sequences == 7
    assert raw["closed_loop"]["learned_localization"] is False  # recorded as run
    assert reproduce.parse_args(["--scale", "small", "--set", "a=1", "--set", "b=2"]).overrides == ["a=1", "b=2"]
    with pytest.raises(SystemExit, match=r"unknown key 'closed_loop.learned_localisation'"):
        reproduce.load_scale(path, ["closed_loop.learned_localisation=false"])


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
    reproduce.closed_loop_table(tmp_path, "t", "T", "ground_truth", ("dcling_rgb", "dcling", "nomad"), columns, 10,
                                reproduce.FAMILIES["nomad"].titles)
    lines = (tmp_path / "t.md").read_text().splitlines()
    rows = {line.split(" | ")[0].lstrip("| "): line for line in lines if line.startswith("| ") and "---" not in line}
    assert list(rows)[1:] == ["expert (upper bound)", "along the mapped route (lower bound)", "D-CLING (RGB only)",
                              "D-CLING (RGB-D)", "NoMaD (zero-shot)"]
    assert "| 80% [49%, 94%] | 0.30 [" in rows["D-CLING (RGB-D)"] and "*" not in rows["D-CLING (RGB-D)"]
    assert "| 20% [6%, 51%]* | 3.00 [3.00, 3.00]* |" in rows["D-CLING (RGB only)"]  # no better than the route on either column
    assert rows["NoMaD (zero-shot)"].endswith("| - | - |")  # not run: a dash, not a number
    assert json.loads((tmp_path / "t.json").read_text())["nomad"] == {"single_obstacle": None}


def test_paired_table_differences_are_per_sequence_and_per_trial(reproduce, tmp_path):
    n = 4
    labels = np.zeros((n, 8, 2), np.float32)
    arrays = {"sim_office/labels_m": labels, "sim_office/subset/obstacle_ahead": np.array([True, True, False, False])}
    errors = {"nomad": [0.3, 0.1, 0.2, 0.2], "nomad_ft": [0.1, 0.1, 0.2, 0.2], "straight": [0.5, 0.5, 0.0, 0.0]}
    for m in reproduce.FAMILIES["nomad"].models + ("straight",):
        offsets = np.asarray(errors.get(m, [0.2] * n), np.float32)
        arrays[f"sim_office/{m}"] = np.broadcast_to(np.stack([offsets, 0 * offsets], -1)[:, None, None, :], (n, 1, 8, 2))
    np.savez(tmp_path / "offline_predictions.npz", **arrays)
    for m, successes in (("dcling", [1, 1, 0, 1]), ("nomad_ft", [0, 1, 0, 0])):
        path = tmp_path / "closed_loop" / "ground_truth" / m / "basic_obstacle_summary.json"
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps({"per_trial": [{"success": bool(s), "interventions": 0} for s in successes]}))
    reproduce.paired_tables(tmp_path, reproduce.FAMILIES["nomad"], "sim_office", learned_localization=False)
    data = json.loads((tmp_path / "paired.json").read_text())
    offline = data["offline_ade_m"]
    assert offline["nomad_ft - nomad"]["sim_office/all"].startswith("-0.050 [")  # (-0.2 + 0 + 0 + 0) / 4
    assert offline["nomad_ft - nomad"]["sim_office/obstacle_ahead"].startswith("-0.100 [")  # the first two only
    assert offline["nomad - straight"]["sim_office/obstacle_ahead"].startswith("-0.300 [")
    cells = data["closed_loop"]["ground_truth"]["dcling - nomad_ft"]
    assert cells["basic_obstacle/success"].startswith("+0.50 [") and cells["dynamic_corridor/success"] == "-"
    assert "| D-CLING (RGB-D) - NoMaD-FT |" in (tmp_path / "paired.md").read_text()


def _fake_results(folder, model, family, ade, interventions):
    """The parts of a results folder that compare_models.py reads: office obstacle-ahead ADE and long_range
    interventions per method (zero-shot first, the trivial baseline last), D-CLING's paired differences."""
    folder.mkdir()
    (folder / "reproduce_config.yaml").write_text(yaml.safe_dump({"scale": "small"} | ({} if model == "nomad" else {"model": model})))
    names = (family.zero_shot, *family.finetune)
    models = {m: {"subsets": {"obstacle_ahead": {"ade": a}}} for m, a in zip((*names, "straight"), ade)}
    (folder / "table2.json").write_text(json.dumps({"datasets": {"sim_office": {"models": models}}}))
    table1 = {m: {"long_range": {"interventions_per_trial": {"mean": v}}} for m, v in zip((*names, "route"), interventions)}
    (folder / "table1.json").write_text(json.dumps(table1))
    dcling = family.finetune[3]
    pairs = [f"{dcling} - {other}" for other in (family.finetune[0], family.finetune[1], family.zero_shot)]
    (folder / "paired.json").write_text(json.dumps({
        "offline_ade_m": {p: {"sim_office/obstacle_ahead": f"offline {p}"} for p in pairs},
        "closed_loop": {"ground_truth": {p: {"long_range/interventions": f"loop {p}"} for p in pairs}}}))


def test_the_cross_model_tables_put_each_models_rows_beside_its_own_baseline(tmp_path, capsys):
    with experiment_script("compare_models") as compare:
        families = compare.FAMILIES
        _fake_results(tmp_path / "small", "nomad", families["nomad"], [0.2, 0.19, 0.15, 0.17, 0.16, 0.18], [4, 3, 2, 4, 5, 4])
        _fake_results(tmp_path / "small_gnm", "gnm", families["gnm"], [0.1, 0.09, 0.13, 0.11, 0.08, 0.12], [5, 4, 3, 4, 3, 4])
        compare.main([str(tmp_path / "small"), str(tmp_path / "small_gnm")])
        out = capsys.readouterr().out
        with pytest.raises(SystemExit):
            compare.main([str(tmp_path)])
    rows = [line for line in out.splitlines() if line.startswith("| NoMaD") or line.startswith("| GNM")]
    assert rows[0] == ("| NoMaD | 0.200* | 0.190* | 0.150 | 0.170 | 0.160 | 0.180 | offline dcling - nomad_ft | "
                       "offline dcling - nomad_ef | offline dcling - nomad |")
    assert rows[1].startswith("| GNM | 0.100 | 0.090 | 0.130* | 0.110 | 0.080 | 0.120 | offline gnm_dcling - gnm_ft")
    assert rows[2].startswith("| NoMaD | 4.0* | 3.0 | 2.0 | 4.0* | 5.0* | 4.0 | loop dcling - nomad_ft |")
    assert rows[3].startswith("| GNM | 5.0* | 4.0* | 3.0 | 4.0* | 3.0 | 4.0 | loop gnm_dcling - gnm_ft |")

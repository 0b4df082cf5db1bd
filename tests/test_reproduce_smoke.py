"""`python experiments/reproduce.py --scale smoke` end to end: every table and figure, and a rerun that skips."""

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
MODELS = ("nomad", "nomad_ft", "nomad_ef", "dcling_rgb", "dcling")
DATASETS = ("sim_office", "sim_pretrain_open", "sim_pretrain_corridor", "sim_pretrain_cluttered", "sim_pretrain_crowd")


def reproduce(out: Path) -> str:
    done = subprocess.run([sys.executable, str(ROOT / "experiments" / "reproduce.py"), "--scale", "smoke", "--out", str(out)],
                          check=False, capture_output=True, text=True, timeout=1200)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    return done.stdout


@pytest.mark.demo
def test_smoke_scale_writes_every_table_and_figure_and_a_rerun_skips(tmp_path):
    out = tmp_path / "smoke"
    first = reproduce(out)
    for name in ("table1", "table2", "table3", "paired", "diversity"):
        assert (out / f"{name}.md").read_text().startswith("# ")
        json.loads((out / f"{name}.json").read_text())
    for figure in ("diversity.png", "figure5_waypoints.png"):
        assert (out / figure).read_bytes()[:4] == b"\x89PNG"
    for run in ("pretrain", "nomad_ft", "nomad_ef", "dcling_rgb", "dcling"):
        assert (out / "configs" / f"{run}.yaml").is_file() and (out / "runs" / run / "config.yaml").is_file()
    assert (out / "reproduce_config.yaml").is_file()

    table2 = json.loads((out / "table2.json").read_text())
    assert list(table2["datasets"]) == list(DATASETS)
    for dataset in DATASETS:
        assert list(table2["datasets"][dataset]["models"]) == list(MODELS) + ["straight"]  # the baseline row last
        for values in table2["datasets"][dataset]["models"].values():
            assert all(math.isfinite(values[m]) and values[m] >= 0 for m in ("ade", "fde", "dtw"))
    assert sum(d["subsets"]["obstacle_ahead"] for d in table2["datasets"].values()) > 0  # the simulator's flags
    assert "obstacle within 1.5 m ahead" in (out / "table2.md").read_text()
    table1 = json.loads((out / "table1.json").read_text())
    assert list(table1) == ["expert", "route"] + list(MODELS)
    assert table1["nomad"]["basic_obstacle_fisheye"] is not None and table1["dcling"]["basic_obstacle_fisheye"] is None
    assert list(json.loads((out / "table3.json").read_text())) == ["expert", "route", "dcling_rgb", "dcling"]
    assert "| D-CLING (RGB-D) |" in (out / "table1.md").read_text() and "Wilson" in (out / "table1.md").read_text()
    assert (out / "closed_loop" / "ground_truth" / "dcling" / "multi_obstacle_trial00.png").is_file()
    assert (out / "closed_loop" / "reference" / "route" / "basic_obstacle_summary.json").is_file()
    paired = json.loads((out / "paired.json").read_text())
    assert set(paired["offline_ade_m"]) >= {"dcling - nomad_ft", "nomad_ft - straight"}
    assert paired["closed_loop"]["ground_truth"]["dcling - dcling_rgb"]["single_obstacle/success"] != "-"

    stages = first.count(" ...\n")
    assert stages == len(json.loads((out / "timings.json").read_text()))
    second = reproduce(out)
    assert second.count("finished earlier, skipped") == stages and " ...\n" not in second

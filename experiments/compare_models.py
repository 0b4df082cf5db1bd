"""The cross-model tables (issue 17): does D-CLING help ViNT and GNM as it helps NoMaD?

    python experiments/compare_models.py experiments/results/small experiments/results/small_vint \
        experiments/results/small_gnm

Reads the tables of each `reproduce.py` results folder (table2.json, table1.json and paired.json; the model from
its reproduce_config.yaml) and prints two Markdown tables, one row per model: the offline ADE on the office frames
with an obstacle ahead, and the long_range interventions per trial with ground-truth localisation, for the
zero-shot model, its four fine-tunings and the trivial baseline (straight ahead; the mapped route driven blind),
then D-CLING's paired differences against full fine-tuning, early fusion and the zero-shot model (mean and 95 %
interval over the same sequences or trials; negative favours D-CLING). ADE is in metres over each model's own
horizon (NoMaD 8 waypoints, ViNT and GNM 5), so compare within a row, not across rows. A value that does not beat
the row's trivial baseline carries `*`.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import yaml

sys.path.insert(0, str(Path(__file__).parent))
from reproduce import FAMILIES, GROUND_TRUTH, Family  # noqa: E402  (this script's folder)

OFFICE, SUBSET, SCENARIO = "sim_office", "obstacle_ahead", "long_range"
ROLES = ("zero-shot", "FT", "EF", "D-CLING (RGB only)", "D-CLING")


def family_of(folder: Path) -> Family:
    settings = yaml.safe_load((folder / "reproduce_config.yaml").read_text())
    return FAMILIES[settings.get("model", "nomad")]  # NoMaD's runs were recorded before there was a choice


def methods(family: Family) -> tuple[str, ...]:
    return (family.zero_shot,) + family.finetune


def _marked(value: float, baseline: float, fmt: str) -> str:
    return fmt.format(value) + ("" if value < baseline else "*")


def offline_row(folder: Path, family: Family) -> list[str]:
    models = json.loads((folder / "table2.json").read_text())["datasets"][OFFICE]["models"]
    ade = {m: models[m]["subsets"][SUBSET]["ade"] for m in (*methods(family), "straight")}
    paired = json.loads((folder / "paired.json").read_text())["offline_ade_m"]
    differences = [paired[f"{family.finetune[3]} - {other}"][f"{OFFICE}/{SUBSET}"] for other in _others(family)]
    return [family.label, *(_marked(ade[m], ade["straight"], "{:.3f}") for m in methods(family)),
            f"{ade['straight']:.3f}", *differences]


def closed_loop_row(folder: Path, family: Family) -> list[str]:
    table = json.loads((folder / "table1.json").read_text())
    mean = {m: table[m][SCENARIO]["interventions_per_trial"]["mean"] for m in (*methods(family), "route")}
    paired = json.loads((folder / "paired.json").read_text())["closed_loop"][GROUND_TRUTH]
    differences = [paired[f"{family.finetune[3]} - {other}"][f"{SCENARIO}/interventions"] for other in _others(family)]
    return [family.label, *(_marked(mean[m], mean["route"], "{:.1f}") for m in methods(family)),
            f"{mean['route']:.1f}", *differences]


def _others(family: Family) -> tuple[str, str, str]:
    ft, ef, _, _ = family.finetune
    return ft, ef, family.zero_shot


def markdown(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    return "\n".join(lines + ["| " + " | ".join(row) + " |" for row in rows])


def tables(folders: list[Path]) -> str:
    families = [family_of(folder) for folder in folders]
    differences = ["D-CLING - FT", "D-CLING - EF", "D-CLING - zero-shot"]
    offline = markdown(["model", *ROLES, "straight ahead", *differences],
                       [offline_row(f, fam) for f, fam in zip(folders, families)])
    closed = markdown(["model", *ROLES, "blind route", *differences],
                      [closed_loop_row(f, fam) for f, fam in zip(folders, families)])
    return (f"Office, obstacle ahead: ADE (m)\n\n{offline}\n\n"
            f"{SCENARIO}, ground-truth localisation: interventions per trial\n\n{closed}\n")


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("folders", nargs="+", type=Path, help="results folders of experiments/reproduce.py")
    args = parser.parse_args(argv)
    for folder in args.folders:
        if not (folder / "paired.json").is_file():
            parser.error(f"{folder}: no paired.json (not a finished reproduce.py results folder)")
    print(tables(args.folders))


if __name__ == "__main__":
    main()

"""Reproduce the paper's experiments in simulation, from one command.

    python experiments/reproduce.py --scale {smoke,small,full} [--model {nomad,vint,gnm}] [--init CKPT] [--out DIR]
                                    [--set KEY=VALUE ...]

`--model` picks the navigation foundation model whose methods are compared (default NoMaD, the paper's): its
zero-shot model and its four fine-tunings (`FAMILIES`; for ViNT: vint, vint_ft, vint_ef, vint_dcling_rgb,
vint_dcling), with the scale file's `models:` overrides for that model added to both training configs. Below,
"NoMaD" stands for the model chosen.

Stages (one line each as they start and end; a marker file in DIR/.stages per finished stage, so a rerun with
the same DIR skips what is done, and an interrupted training run resumes from its newest checkpoint):
1. data/<domain>: simulated RGB-D demonstrations of the four pre-training domains and the office
   (`sim.generate.generate_dataset`) in DIR/data/<domain>/.
2. pretrain: NoMaD (method nomad_ft from a random initialisation) on the train splits of the pre-training mix,
   in DIR/runs/pretrain. `--init` (a nomad.pth, a model checkpoint or a NoMaD training run whose architecture
   is the scale's) replaces this stage.
3. finetune/<method>: nomad_ft, nomad_ef, dcling_rgb, dcling from the pre-trained NoMaD on the office train
   split, with one protocol (the scale's one fine-tuning config, the method set per run), each in
   DIR/runs/<method>; the pre-training domains' test splits ride along as evaluation-only datasets.
4. offline: the offline benchmark (`evaluation.offline`) of zero-shot NoMaD and the four fine-tuned models on the
   office test split and on each pre-training test split: table2 (the paper's Table II layout).
5. diversity: N samples of each model for the first office test sequence: diversity.png and its numbers.
6. figure5: predicted waypoints against the ground truth for the four fine-tuned models (the paper's Figure 5).
7. closed_loop/<localization>/<model>/<scenario>: episodes (`sim.episodes.evaluate_scenario`) with the
   topological-map navigator, map nodes one second of driving apart. The main tables localise with ground truth
   (the map node nearest the robot), so that they rank the waypoint policies, which is what the methods change:
   every model on basic_obstacle, dynamic_corridor and long_range (Table I), D-CLING and its RGB-only ablation on
   single_obstacle and multi_obstacle (Table III), zero-shot NoMaD on basic_obstacle with the pre-training camera.
   With the scale's `learned_localization`, every model again on Table I's scenarios localising with its own
   distance head (table1_learned). closed_loop/reference/<controller>/<scenario>: the two reference rows of every
   table, the expert that recorded the demonstrations (upper bound) and the same expert blind to what the map
   lacks, driving along the mapped route (lower bound).
8. tables: table1, table1_learned and table3 from the episode summaries: success rates with 95 % Wilson
   intervals, interventions per trial with 95 % intervals; a model no better than the lower bound is marked.
   paired: the methods' paired differences with 95 % intervals, offline per sequence (every dataset, and the
   office frames with an obstacle ahead) and in closed loop per trial.

Output in DIR (default experiments/results/<scale>, for ViNT and GNM <scale>_<model>):
table{1,2,3}.md and .json, paired.{md,json}, diversity.{png,md,json},
figure5_waypoints.png, offline_predictions.npz, closed_loop/<localization>/<model>/ (summaries, a top view per trial),
runs/<name>/ (checkpoints, TensorBoard events and the run's config.yaml), configs/<name>.yaml (every training
config as run), reproduce_config.yaml (the scale file and the arguments; a rerun with other settings into the
same DIR is refused) and timings.json (seconds per stage). XLA's persistent compilation cache is the user's
(`dcling_jax.compilation_cache`: ~/.cache/dcling-jax/xla, or DCLING_COMPILATION_CACHE), shared with `dcling`.
The scale files are experiments/scales/reproduce_<scale>.yaml.
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import json
import os
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import yaml

from dcling_jax.sim import REFERENCE_CONTROLLERS  # names only: no JAX, no MuJoCo yet

EXPERIMENTS = Path(__file__).resolve().parent
CONFIGS = EXPERIMENTS / "configs"
SCALES_DIR = EXPERIMENTS / "scales"
SCALES = ("smoke", "small", "full")
REFERENCES = tuple(REFERENCE_CONTROLLERS)  # the closed-loop reference rows: expert, route
REFERENCE_TITLES = {"expert": "expert (upper bound)", "route": "along the mapped route (lower bound)",
                    "straight": "straight ahead"}


@dataclasses.dataclass(frozen=True)
class Family:
    """The methods one reproduction compares: a model's zero-shot method and its four fine-tunings (full, early
    fusion, D-CLING with an RGB-only copy, D-CLING), as method names, and their titles in the tables."""

    label: str  # the model's name in titles
    zero_shot: str
    finetune: tuple[str, str, str, str]

    @property
    def models(self) -> tuple[str, ...]:
        return (self.zero_shot,) + self.finetune

    @property
    def table3_models(self) -> tuple[str, str]:
        return self.finetune[2:]

    @property
    def pairs(self) -> tuple[tuple[str, str], ...]:
        """(a, b): a row of paired differences a - b, in the offline and the closed-loop tables."""
        ft, ef, rgb, dcling = self.finetune
        return ((dcling, ft), (dcling, ef), (dcling, rgb), (dcling, self.zero_shot), (ft, self.zero_shot),
                (ef, self.zero_shot), (rgb, self.zero_shot))

    @property
    def titles(self) -> dict[str, str]:
        ft, ef, rgb, dcling = self.finetune
        return {**REFERENCE_TITLES, self.zero_shot: f"{self.label} (zero-shot)", ft: f"{self.label}-FT",
                ef: f"{self.label}-EF", rgb: "D-CLING (RGB only)", dcling: "D-CLING (RGB-D)"}


FAMILIES = {
    "nomad": Family("NoMaD", "nomad", ("nomad_ft", "nomad_ef", "dcling_rgb", "dcling")),
    "vint": Family("ViNT", "vint", ("vint_ft", "vint_ef", "vint_dcling_rgb", "vint_dcling")),
    "gnm": Family("GNM", "gnm", ("gnm_ft", "gnm_ef", "gnm_dcling_rgb", "gnm_dcling")),
}
TABLE1_SCENARIOS = ("basic_obstacle", "dynamic_corridor", "long_range")
TABLE3_SCENARIOS = ("single_obstacle", "multi_obstacle")
ZERO_SHOT_SCENARIO = "basic_obstacle_fisheye"  # basic_obstacle with the pre-training camera: the zero-shot model only
GROUND_TRUTH, LEARNED, REFERENCE = "ground_truth", "learned", "reference"


def closed_loop_jobs(family: Family, learned_localization: bool) -> list[tuple[str, str, str]]:
    """(localization or "reference", model or reference controller, scenario) of every closed-loop stage."""
    scenarios = TABLE1_SCENARIOS + TABLE3_SCENARIOS + (ZERO_SHOT_SCENARIO,)
    jobs = [(REFERENCE, r, s) for r in REFERENCES for s in scenarios]
    jobs += [(GROUND_TRUTH, m, s) for m in family.models for s in TABLE1_SCENARIOS]
    jobs += [(GROUND_TRUTH, m, s) for m in family.table3_models for s in TABLE3_SCENARIOS]
    jobs += [(GROUND_TRUTH, family.zero_shot, ZERO_SHOT_SCENARIO)]
    if learned_localization:
        jobs += [(LEARNED, m, s) for m in family.models for s in TABLE1_SCENARIOS]
    return jobs


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scale", choices=SCALES, required=True, help="experiments/scales/reproduce_<scale>.yaml")
    p.add_argument("--model", choices=tuple(FAMILIES), default="nomad", help="the model whose methods are compared")
    p.add_argument("--init", type=Path, help="the pre-trained model (nomad.pth, a model checkpoint or a training run "
                   "of the model's full fine-tuning); skips pre-training")
    p.add_argument("--out", type=Path, help="results folder (default experiments/results/<scale>[_<model>])")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="change a key of the scale file (dotted, the value read as YAML; recorded in the results' "
                   "reproduce_config.yaml), e.g. closed_loop.learned_localization=false; repeatable")
    return p.parse_args(argv)


# ---- stages ----------------------------------------------------------------------------------------------


class Stages:
    """Runs named stages in order, one marker file per finished stage; prints one line per stage."""

    def __init__(self, out: Path, names: list[str]):
        self.markers = out / ".stages"
        self.markers.mkdir(parents=True, exist_ok=True)
        self.names = names
        self.timings_path = out / "timings.json"
        self.timings = json.loads(self.timings_path.read_text()) if self.timings_path.exists() else {}

    def run(self, name: str, fn: Callable[[], None]) -> None:
        i = self.names.index(name) + 1
        prefix = f"[{i}/{len(self.names)}] {name}"
        marker = self.markers / (name.replace("/", "__") + ".done")
        if marker.exists():
            print(f"{prefix}: finished earlier, skipped", flush=True)
            return
        print(f"{prefix} ...", flush=True)
        start = time.perf_counter()
        fn()
        seconds = time.perf_counter() - start
        self.timings[name] = round(seconds, 1)
        self.timings_path.write_text(json.dumps(self.timings, indent=2))
        marker.write_text(json.dumps({"seconds": seconds}))
        print(f"{prefix}: done in {seconds:.0f} s", flush=True)


# ---- configuration ---------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class Trajectories:
    pretrain: int  # demonstrations per pre-training domain
    office: int


@dataclasses.dataclass(frozen=True)
class Training:
    config: str  # a file in experiments/configs/
    overrides: tuple[str, ...] = ()  # `key=value`, as `dcling train --set`


@dataclasses.dataclass(frozen=True)
class Offline:
    sequences: int  # per dataset
    num_samples: int
    batch_size: int
    ndtw_threshold_m: float


@dataclasses.dataclass(frozen=True)
class Diversity:
    samples: int


@dataclasses.dataclass(frozen=True)
class Figure5:
    sequences: int


@dataclasses.dataclass(frozen=True)
class ClosedLoop:
    trials: int  # per scenario and model
    max_steps: int | None = None  # None: the scenario's own time limit
    learned_localization: bool = False  # also Table I with each model's distance head localising


@dataclasses.dataclass(frozen=True)
class Scale:
    """A scale file, experiments/scales/reproduce_<scale>.yaml."""

    seed: int
    image_size: tuple[int, int]  # camera frames (width, height) of the datasets and the closed-loop episodes
    trajectories: Trajectories
    pretrain: Training
    finetune: Training
    offline: Offline
    diversity: Diversity
    figure5: Figure5
    closed_loop: ClosedLoop
    xla_flags: str | None = None  # set before JAX starts its backend
    models: dict[str, tuple[str, ...]] = dataclasses.field(default_factory=dict)
    """Per model other than NoMaD (`--model`): overrides added to both training configs (its preset, its loss)."""


def load_scale(path: Path, overrides: list[str] = ()) -> tuple[dict, Scale]:
    """The scale file as written with `--set`'s overrides (what reproduce_config.yaml records) and read, every key
    checked."""
    from dcling_jax.config_reader import ConfigError, apply_override, read, read_yaml

    raw = read_yaml(path)
    try:
        for override in overrides:
            apply_override(raw, override)
        return raw, read(Scale, raw)
    except ConfigError as err:
        raise SystemExit(f"{path}: {err}") from None


def check_settings(out: Path, settings: dict) -> None:
    """Refuse to mix results of different settings in one folder."""
    path = out / "reproduce_config.yaml"
    if path.exists():
        before = yaml.safe_load(path.read_text())
        if before != settings:
            raise SystemExit(
                f"{out} holds results of other settings ({path}); pass another --out or delete that folder. "
                f"Before: {before}; now: {settings}"
            )
    else:
        out.mkdir(parents=True, exist_ok=True)
        path.write_text(yaml.safe_dump(settings, sort_keys=False))


def domain_block(data_dir: Path, domain: str, train: bool) -> tuple[str, dict]:
    """(dataset name, nomad.yaml-style block) of a generated domain; the metric spacing from its data_config."""
    from dcling_jax.data.config import load_data_config
    from dcling_jax.sim.generate import dataset_name

    folder = data_dir / domain
    name = dataset_name(domain)
    spacing = load_data_config(folder / "data_config.yaml").metric_waypoint_spacing[name]
    block = {"data_folder": str(folder / name), "test": str(folder / "splits" / "test"), "metric_waypoint_spacing": spacing}
    if train:
        block["train"] = str(folder / "splits" / "train")
    return name, block


def train_config(training: Training, method: str, run_name: str, datasets: dict, data_config: Path,
                 model_overrides: tuple[str, ...] = ()):
    from dcling_jax.training.config import load_config

    extra = [f"run_name={run_name}", f"datasets={json.dumps(datasets)}", f"data_config={json.dumps(str(data_config))}"]
    return load_config(CONFIGS / training.config, list(training.overrides) + list(model_overrides) + extra, method)


def save_config(out: Path, name: str, cfg) -> None:
    """configs/<name>.yaml: the training config as run, paths inside the repository relative to its root."""
    path = out / "configs" / f"{name}.yaml"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(yaml.safe_dump(cfg.to_dict(), sort_keys=False).replace(f"{EXPERIMENTS.parent}/", ""))


# ---- tables and figures ----------------------------------------------------------------------------------


def write_table(out: Path, name: str, markdown: str, data: dict) -> None:
    (out / f"{name}.md").write_text(markdown)
    (out / f"{name}.json").write_text(json.dumps(data, indent=2))


def closed_loop_summary(out: Path, localization: str, model: str, scenario: str) -> dict | None:
    """The summary of a closed-loop stage; None for a job the pipeline does not run."""
    where = REFERENCE if model in REFERENCES else localization
    path = out / "closed_loop" / where / model / f"{scenario}_summary.json"
    return json.loads(path.read_text()) if path.exists() else None


def _success(summary: dict | None) -> str:
    if summary is None:
        return "-"
    lo, hi = summary["success_ci95"]
    return f"{summary['success_rate']:.0%} [{lo:.0%}, {hi:.0%}]"


def _interventions(summary: dict | None) -> str:
    if summary is None:
        return "-"
    mean, (lo, hi) = summary["interventions_per_trial"]["mean"], summary["interventions_per_trial"]["ci95"]
    return f"{mean:.2f}" if lo is None else f"{mean:.2f} [{lo:.2f}, {hi:.2f}]"


def closed_loop_table(out: Path, name: str, title: str, localization: str, models: tuple[str, ...],
                      columns: tuple[tuple[str, str], ...], trials: int, titles: dict[str, str]) -> None:
    """A closed-loop table: the reference rows, then `models`; `columns` (scenario, "success" or
    "interventions"). A model's cell is marked `*` when it does no better than the lower bound (the route row)."""
    cell = {"success": _success, "interventions": _interventions}
    header = "| model | " + " | ".join(f"{s} {'success' if k == 'success' else 'interventions / trial'}" for s, k in columns) + " |"
    lines = [f"# {title}", "", header, "|---|" + "---|" * len(columns)]
    data = {}
    for model in REFERENCES + models:
        summaries = {s: closed_loop_summary(out, localization, model, s) for s in dict.fromkeys(s for s, _ in columns)}
        data[model] = summaries
        cells = []
        for scenario, kind in columns:
            summary, lower = summaries[scenario], closed_loop_summary(out, localization, "route", scenario)
            no_better = model not in REFERENCES and summary is not None and lower is not None and (
                summary["success_rate"] <= lower["success_rate"] if kind == "success"
                else summary["interventions_per_trial"]["mean"] >= lower["interventions_per_trial"]["mean"])
            cells.append(cell[kind](summary) + ("*" if no_better else ""))
        lines.append(f"| {titles[model]} | " + " | ".join(cells) + " |")
    how = ("the policy's own distance head" if localization == LEARNED
           else "ground truth (the map node nearest the robot)")
    lines += ["", f"{trials} trial{'s' * (trials != 1)} per scenario and model; localisation on the map with {how}; map nodes one second of "
              "driving apart. Success = goal reached without collision or intervention, with its 95 % Wilson interval; "
              "interventions per trial with a 95 % t interval. The reference rows need no localisation. `*`: no better "
              "than the lower bound."]
    write_table(out, name, "\n".join(lines) + "\n", data)


def closed_loop_tables(out: Path, family: Family, trials: int, learned_localization: bool) -> None:
    table1_columns = (("basic_obstacle", "success"), ("dynamic_corridor", "success"), ("long_range", "interventions"))
    closed_loop_table(out, "table1", "Table I: closed-loop navigation", GROUND_TRUTH, family.models,
                      table1_columns + ((ZERO_SHOT_SCENARIO, "success"),), trials, family.titles)
    if learned_localization:
        closed_loop_table(out, "table1_learned", "Table I with learned localisation", LEARNED, family.models,
                          table1_columns, trials, family.titles)
    closed_loop_table(out, "table3", "Table III: RGB vs RGB-D conditioning", GROUND_TRUTH, family.table3_models,
                      tuple((s, k) for s in TABLE3_SCENARIOS for k in ("success", "interventions")), trials,
                      family.titles)


def _difference(a, b, digits: int) -> str:
    """Mean of the paired differences a - b and its 95 % t interval, as `+0.010 [+0.004, +0.016]`."""
    from dcling_jax.sim.episodes import mean_ci95

    if len(a) == 0:
        return "-"
    mean, lo, hi = mean_ci95(np.asarray(a, np.float64) - np.asarray(b, np.float64))
    return f"{mean:+.{digits}f}" + ("" if lo is None else f" [{lo:+.{digits}f}, {hi:+.{digits}f}]")


def paired_tables(out: Path, family: Family, office: str, learned_localization: bool) -> None:
    """paired.md / .json: the methods compared on the same sequences and the same trials. Offline, the paired
    difference of per-sequence ADE (metres; every model's first sample, the sequences of Table II), on every
    dataset and on the office frames with an obstacle ahead, for the family's pairs and for every model against
    the straight baseline; closed loop, the paired difference of per-trial success (trial k is the same scene for every model)
    and of interventions on long_range. Each cell: the mean difference and its 95 % t interval; negative ADE and
    positive success favour the first model."""
    predictions = dict(np.load(out / "offline_predictions.npz"))
    datasets = list(dict.fromkeys(k.split("/")[0] for k in predictions))
    errors = {  # (dataset, model) -> per-sequence ADE of the first sample
        (d, m): np.linalg.norm(predictions[f"{d}/{m}"][:, 0] - predictions[f"{d}/labels_m"], axis=-1).mean(-1)
        for d in datasets for m in family.models + ("straight",)
    }
    titles = family.titles

    def ade(dataset: str, model: str, subset: str | None = None) -> np.ndarray:
        per_sequence = errors[dataset, model]
        return per_sequence if subset is None else per_sequence[predictions[f"{dataset}/subset/{subset}"]]

    columns = [(d, None) for d in datasets] + [(office, "obstacle_ahead")]
    rows = list(family.pairs) + [(m, "straight") for m in family.models]
    lines = ["# Paired differences", "", "## Offline: per-sequence ADE, first model minus second (m)", "",
             "| first - second | " + " | ".join(d.removeprefix("sim_") + (f" ({s.replace('_', ' ')})" if s else "")
                                              for d, s in columns) + " |",
             "|---|" + "---|" * len(columns)]
    data = {"offline_ade_m": {}, "closed_loop": {}}
    for a, b in rows:
        cells = {f"{d}/{s or 'all'}": _difference(ade(d, a, s), ade(d, b, s), 3) for d, s in columns}
        data["offline_ade_m"][f"{a} - {b}"] = cells
        lines.append(f"| {titles[a]} - {titles[b]} | " + " | ".join(cells.values()) + " |")
    counts = {f"{d}/{s or 'all'}": len(ade(d, family.zero_shot, s)) for d, s in columns}
    lines += ["", "Sequences per column: " + ", ".join(f"{k} {n}" for k, n in counts.items()) + "."]

    for localization in (GROUND_TRUTH,) + ((LEARNED,) if learned_localization else ()):
        scenarios = [(s, "success") for s in ("basic_obstacle", "dynamic_corridor") + TABLE3_SCENARIOS]
        scenarios.append(("long_range", "interventions"))
        lines += ["", f"## Closed loop ({localization.replace('_', ' ')} localisation): per-trial success "
                      "(1 / 0) and long_range interventions, first model minus second", "",
                  "| first - second | " + " | ".join(f"{s} {k}" for s, k in scenarios) + " |",
                  "|---|" + "---|" * len(scenarios)]
        for a, b in family.pairs:
            cells = {}
            for scenario, kind in scenarios:
                first, second = (closed_loop_summary(out, localization, m, scenario) for m in (a, b))
                if first is None or second is None:
                    cells[f"{scenario}/{kind}"] = "-"
                    continue
                key = "success" if kind == "success" else "interventions"
                cells[f"{scenario}/{kind}"] = _difference([float(t[key]) for t in first["per_trial"]],
                                                          [float(t[key]) for t in second["per_trial"]], 2)
            data["closed_loop"].setdefault(localization, {})[f"{a} - {b}"] = cells
            lines.append(f"| {titles[a]} - {titles[b]} | " + " | ".join(cells.values()) + " |")
    write_table(out, "paired", "\n".join(lines) + "\n", data)


def figure5(path: Path, family: Family, predictions: dict, dataset: str, count: int) -> None:
    """Top views of `count` sequences: the ground truth and each fine-tuned model's first sample (metres)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    labels = predictions[f"{dataset}/labels_m"]
    count = min(count, len(labels))
    fig, axes = plt.subplots(1, count, figsize=(3.0 * count, 3.4), squeeze=False)
    colours = dict(zip(family.finetune, ("tab:orange", "tab:purple", "tab:green", "tab:blue")))
    for i, ax in enumerate(axes[0]):
        ax.plot(-labels[i, :, 1], labels[i, :, 0], "k.-", lw=2, label="ground truth")
        for method in family.finetune:
            path_m = predictions[f"{dataset}/{method}"][i, 0]
            ax.plot(-path_m[:, 1], path_m[:, 0], ".-", color=colours[method], lw=1.2, label=family.titles[method])
        ax.plot([0], [0], "ko", ms=4)
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_title(f"{dataset} test sequence {i}", fontsize=8)
        ax.set_xlabel("-y (m)", fontsize=7)
        ax.tick_params(labelsize=6)
    axes[0, 0].set_ylabel("x forward (m)", fontsize=7)
    axes[0, 0].legend(fontsize=6)
    fig.suptitle("predicted waypoints (first sample) against the ground truth, top view", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


# ---- the pipeline ----------------------------------------------------------------------------------------


def main(argv=None) -> int:
    args = parse_args(argv)
    family = FAMILIES[args.model]
    default_out = EXPERIMENTS / "results" / (args.scale if args.model == "nomad" else f"{args.scale}_{args.model}")
    out = (args.out or default_out).absolute()
    raw, scale = load_scale(SCALES_DIR / f"reproduce_{args.scale}.yaml", args.overrides)
    if args.model != "nomad" and args.model not in scale.models:
        raise SystemExit(f"reproduce_{args.scale}.yaml: `models:` has no entry for {args.model} (its preset and loss)")
    model_overrides = scale.models.get(args.model, ())
    settings = {"scale": args.scale, "init": str(args.init.absolute()) if args.init else None, "config": raw}
    if args.model != "nomad":  # NoMaD's settings stay as they were recorded before there was a choice
        settings["model"] = args.model
    check_settings(out, settings)
    if scale.xla_flags:  # before JAX starts its backend
        os.environ["XLA_FLAGS"] = f"{os.environ.get('XLA_FLAGS', '')} {scale.xla_flags}".strip()

    from dcling_jax import compilation_cache

    compilation_cache.enable()  # shared by every output folder, so a new DIR of a scale run before compiles nothing

    from dcling_jax.sim.generate import generate_dataset
    from dcling_jax.sim.domains import PRETRAIN_DOMAINS

    seed, image_size, loop = scale.seed, scale.image_size, scale.closed_loop
    data_dir, runs = out / "data", out / "runs"
    domains = PRETRAIN_DOMAINS + ("office",)

    names = [f"data/{d}" for d in domains] + ([] if args.init else ["pretrain"])
    names += [f"finetune/{m}" for m in family.finetune] + ["offline", "diversity", "figure5"]
    jobs = closed_loop_jobs(family, loop.learned_localization)
    names += [f"closed_loop/{where}/{m}/{s}" for where, m, s in jobs]
    stages = Stages(out, names)

    for i, domain in enumerate(domains):
        count = scale.trajectories.office if domain == "office" else scale.trajectories.pretrain
        stages.run(f"data/{domain}", lambda d=domain, n=count, k=i: generate_dataset(d, n, seed + 1000 * k, data_dir / d, image_size))

    pretrain_sets = dict(domain_block(data_dir, d, train=True) for d in PRETRAIN_DOMAINS)
    pretrain_cfg = train_config(scale.pretrain, family.finetune[0], "pretrain", pretrain_sets,
                                data_dir / PRETRAIN_DOMAINS[0] / "data_config.yaml", model_overrides)
    model_cfg = pretrain_cfg.model
    finetune_sets = dict([domain_block(data_dir, "office", train=True)] + [domain_block(data_dir, d, train=False) for d in PRETRAIN_DOMAINS])
    finetune_cfgs = {  # one protocol file: the methods differ in nothing else
        m: train_config(scale.finetune, m, m, finetune_sets, data_dir / "office" / "data_config.yaml", model_overrides)
        for m in family.finetune
    }
    first = finetune_cfgs[family.finetune[0]]
    if first.model != model_cfg:
        raise SystemExit(f"{scale.finetune.config}: the fine-tuning model must be the pre-training model "
                         f"{model_cfg.to_dict()}")

    from dcling_jax.training.fit import fit
    from dcling_jax.weights import load_init

    if args.init:
        init_path = args.init
    else:
        save_config(out, "pretrain", pretrain_cfg)
        stages.run("pretrain", lambda: fit(pretrain_cfg, runs / "pretrain"))
        init_path = runs / "pretrain" / "checkpoints"
    pretrained = functools.cache(lambda: load_init(init_path, model_cfg))  # read once, when first needed
    for m, cfg in finetune_cfgs.items():
        save_config(out, m, cfg)
        stages.run(f"finetune/{m}", lambda cfg=cfg, m=m: fit(cfg, runs / m, pretrained()))

    policies = load_policies(family, pretrained(), model_cfg, first, runs)
    specs = first.dataset_specs()
    office = specs[0].name
    stages.run("offline", lambda: offline_stage(out, family, policies, specs, scale.offline, seed))
    stages.run("diversity", lambda: diversity_stage(out, family, policies, specs[0], scale.diversity.samples, seed))
    stages.run("figure5", lambda: figure5(out / "figure5_waypoints.png", family,
                                          dict(np.load(out / "offline_predictions.npz")), office, scale.figure5.sequences))

    from dcling_jax.navigation.topomap import NavigatorController
    from dcling_jax.sim.episodes import ExpertController, evaluate_scenario
    from dcling_jax.sim.generate import EXPERT_SPEED_M_S, RATE_HZ

    for where, model, scenario in jobs:
        def episodes(where=where, model=model, scenario=scenario):
            if where == REFERENCE:
                controller = ExpertController(REFERENCE_CONTROLLERS[model][0])
            else:  # waypoints are in the datasets' spacing units: EXPERT_SPEED_M_S / RATE_HZ metres each
                controller = NavigatorController(policies[model], max_v=EXPERT_SPEED_M_S, frame_rate=RATE_HZ, seed=seed,
                                                 localization=where)
            evaluate_scenario(scenario, controller, loop.trials, seed, out / "closed_loop" / where / model, image_size,
                              loop.max_steps)

        stages.run(f"closed_loop/{where}/{model}/{scenario}", episodes)

    closed_loop_tables(out, family, loop.trials, loop.learned_localization)
    paired_tables(out, family, office, loop.learned_localization)
    print(f"results in {out}: table1.md, table2.md, table3.md, paired.md, diversity.png, figure5_waypoints.png", flush=True)
    return 0


def load_policies(family: Family, pretrained: dict, model_cfg, finetune_cfg, runs: Path) -> dict:
    """The zero-shot model (the pre-trained weights) and the four fine-tuned models, as navigation Policies."""
    from dcling_jax.methods import get_method
    from dcling_jax.navigation.policy import Policy

    # The network of the zero-shot model is its full fine-tuning's (the methods differ only in what trains), so it
    # shares the fine-tuned model's compiled functions.
    zero_shot = Policy(get_method(family.finetune[0]), model_cfg, pretrained, finetune_cfg.action_stats(),
                       finetune_cfg.max_depth_m)
    return {family.zero_shot: zero_shot} | {m: Policy.from_checkpoint(runs / m / "checkpoints") for m in family.finetune}


def offline_stage(out: Path, family: Family, policies: dict, specs: list, settings: Offline, seed: int) -> None:
    from dcling_jax.evaluation import offline

    results, predictions = offline.run_benchmark(
        policies, specs, settings.sequences, seed, settings.num_samples, settings.ndtw_threshold_m, settings.batch_size
    )
    titles = family.titles
    results["models"] = {m: titles[m] for m in policies}
    datasets = {s.name: ("office (fine-tuning)" if i == 0 else s.name.removeprefix("sim_")) for i, s in enumerate(specs)}
    markdown = "\n".join([
        "# Table II: offline waypoint accuracy", "",
        offline.format_table(results, offline.TABLE_METRICS, datasets, titles),
        "## The frames with an obstacle within 1.5 m ahead", "",
        offline.format_table(results, offline.TABLE_METRICS, datasets, titles, subset="obstacle_ahead"),
        "## In the datasets' spacing units", "",
        offline.format_table(results, offline.TABLE_METRICS, datasets, titles, units="spacing"),
    ])
    write_table(out, "table2", markdown, results)
    np.savez_compressed(out / "offline_predictions.npz",
                        **{f"{d}/{k}": v for d, arrays in predictions.items() for k, v in arrays.items()})


def diversity_stage(out: Path, family: Family, policies: dict, spec, count: int, seed: int) -> None:
    import jax

    from dcling_jax.evaluation import diversity, offline

    cfg = next(iter(policies.values())).config
    sequence = offline.draw_sequences(
        spec, 1, seed, context_size=cfg.context_size, len_traj_pred=cfg.len_traj_pred, image_size=tuple(cfg.image_size),
        with_depth=True, max_depth_m=next(iter(policies.values())).max_depth_m,
    )
    key = jax.random.key(seed + 1)
    samples = {
        m: diversity.sample_trajectories(p, sequence.obs_frames[0], sequence.goal_image[0], sequence.obs_depth[0], key,
                                         sequence.metres_per_unit, count)
        for m, p in policies.items()
    }
    label = sequence.labels[0] * sequence.metres_per_unit
    diversity.plot_overlay(out / "diversity.png", samples, label, family.titles,
                           f"{count} samples per model, first {spec.name} test sequence")
    data = {m: diversity.spread(s) for m, s in samples.items()}
    lines = ["# Sample diversity", "", "| model | spread (m) | heading variance (rad^2) |", "|---|---|---|"]
    lines += [f"| {family.titles[m]} | {v['spread_m']:.3f} | {v['heading_variance_rad2']:.4f} |" for m, v in data.items()]
    note = (f"{count} samples for one shared observation and goal (the first {spec.name} test "
            "sequence); spread = mean over waypoints of the RMS distance to the mean waypoint.")
    lines += ["", note]
    write_table(out, "diversity", "\n".join(lines) + "\n",
                {"dataset": spec.name, "samples": count, "models": data,
                 "samples_m": {m: s.tolist() for m, s in samples.items()}, "label_m": label.tolist()})


if __name__ == "__main__":
    from dcling_jax.host_memory import configure_process

    configure_process()  # as the `dcling` command does
    sys.exit(main())

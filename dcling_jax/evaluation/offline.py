"""The paper's offline benchmark: waypoint accuracy of a policy on fixed test sequences, per dataset.

Protocol (the same for every model, so that rows of one table are comparable):
1. Sequences. Per dataset, the first `num_sequences` (default 100) *positive, action-masked* samples of its test
   split in the order of the data loader shuffled with `seed`: a window of context_size + 1 = 4 frames, a goal
   image from the same trajectory (distance 4..19 frames, `sampling.py`), and the 8 label waypoints. The goal
   draws come from the loader's seeded generator, so the same seed gives the same sequences for every model
   (depth is loaded or not without changing them). A split with fewer positive samples gives what it has.
2. Prediction. One forward pass per sequence, the goal visible: the diffusion sampler's first sample
   (`num_samples` > 1 also reports the min-over-samples metrics). The sampling noise of batch k comes from
   `fold_in(key, k)`, the same for every model.
3. Metrics (`metrics.py`): waypoints converted from spacing units to metres (x metric_waypoint_spacing x
   waypoint_spacing of the dataset), the origin not part of the path; ADE, FDE, DTW / |R| and nDTW with the
   threshold `ndtw_threshold_m` (default 0.5 m, a bit more than three waypoint spacings of the simulator),
   each averaged over the sequences; a table can show ADE, FDE and DTW in the dataset's spacing units instead
   (metres / metres_per_unit: the unit the public code and, by its figures, the paper report in).
4. Subsets. A dataset whose frame_annotations.json flags frames (`data.format`; the simulator flags
   "obstacle_ahead": an obstacle within 1.5 m ahead) is also scored on the sequences whose current frame is flagged
   (`subsets` of the results).
5. Reference rows. Besides the models, BASELINES (a prediction from the sequences alone) are scored the same way:
   "straight", eight waypoints straight ahead one spacing unit apart (full speed), the trivial baseline a learned
   model has to beat. The bound above is 0 (the labels).

Shapes: obs_frames uint8 (N, T, H, W, 3), goal_image uint8 (N, H, W, 3), obs_depth float32 (N, T, H, W) in
[0, 1] (metres / max_depth_m), labels and predictions (N, [S,] 8, 2). Policies are `navigation.Policy` objects
(method, config, params, action statistics); the sampler here batches over sequences, one compiled function per
(method, config, statistics, batch size, number of samples), shared by every policy of that architecture.
"""

from __future__ import annotations

import dataclasses
import json
import logging
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from tqdm import tqdm

from dcling_jax import sampler
from dcling_jax.data.config import DatasetSpec
from dcling_jax.data.format import DatasetError, read_frame_annotations
from dcling_jax.data.loader import make_loader
from dcling_jax.evaluation.metrics import best_of_samples_metrics, trajectory_metrics

log = logging.getLogger(__name__)

DEFAULT_SEQUENCES = 100
DEFAULT_BATCH_SIZE = 20
NDTW_THRESHOLD_M = 0.5
DISTANCE_RANGE = (0, 20)  # goal offsets drawn, in frames (nomad.yaml's distance: min/max_dist_cat)
ACTION_RANGE = (3, 20)  # goal offsets whose actions are supervised (nomad.yaml's action:)
TABLE_METRICS = ("ade", "fde", "dtw")


@dataclasses.dataclass(frozen=True)
class Sequences:
    """Fixed test sequences of one dataset; labels in spacing units, `metres_per_unit` converts them."""

    dataset: str
    obs_frames: np.ndarray
    goal_image: np.ndarray
    obs_depth: np.ndarray | None
    labels: np.ndarray
    metres_per_unit: float
    frames: tuple[tuple[str, int], ...] = ()  # (trajectory name, current frame) of each sequence
    annotations: dict[str, np.ndarray] = dataclasses.field(default_factory=dict)  # name -> bool (N,)

    def __len__(self) -> int:
        return len(self.labels)


def straight_line(sequences: Sequences) -> np.ndarray:
    """(N, 1, 8, 2) spacing units: waypoints 1, 2, ... straight ahead, whatever the observation."""
    n, steps = sequences.labels.shape[:2]
    ahead = np.stack([np.arange(1, steps + 1, dtype=np.float32), np.zeros(steps, np.float32)], axis=-1)
    return np.broadcast_to(ahead, (n, 1, steps, 2)).copy()


BASELINES = {"straight": straight_line}


def draw_sequences(
    spec: DatasetSpec,
    num_sequences: int = DEFAULT_SEQUENCES,
    seed: int = 0,
    *,
    context_size: int = 3,
    len_traj_pred: int = 8,
    image_size: tuple[int, int] = (96, 96),
    with_depth: bool = False,
    max_depth_m: float = 10.0,
) -> Sequences:
    """The first `num_sequences` positive, action-masked samples of the test split of `spec` (module docstring).
    image_size is (width, height). Raises ValueError naming the dataset if its test split has none."""
    if num_sequences < 1:
        raise ValueError(f"num_sequences must be at least 1, got {num_sequences}")
    loader = make_loader(
        [spec], "test", 32, seed, context_size=context_size, len_traj_pred=len_traj_pred, image_size=image_size,
        min_dist_cat=DISTANCE_RANGE[0], max_dist_cat=DISTANCE_RANGE[1], min_action_distance=ACTION_RANGE[0],
        max_action_distance=ACTION_RANGE[1], with_depth=with_depth, max_depth_m=max_depth_m,
        shuffle=True, num_epochs=1, drop_remainder=False,
    )
    keys = ("obs_frames", "goal_image", "actions", "sample_row") + (("obs_depth",) if with_depth else ())
    kept: dict[str, list] = {k: [] for k in keys}
    count = 0
    for batch in loader:
        positive = np.flatnonzero(batch["action_mask"] > 0)[: num_sequences - count]
        for k in keys:
            kept[k].append(batch[k][positive])
        count += len(positive)
        if count == num_sequences:
            break
    if count == 0:
        raise DatasetError(spec.test, f"dataset {spec.name}: the test split has no positive, action-masked sample")
    if count < num_sequences:
        log.warning("dataset %s: only %d positive test sequences (asked for %d)", spec.name, count, num_sequences)
    arrays = {k: np.concatenate(v) for k, v in kept.items()}
    index = loader.indexes[0]
    frames = tuple((index.trajectories[k].name, int(t)) for k, t, _ in index.samples[arrays["sample_row"]])
    annotations = {
        key: np.array([flags[name][t] for name, t in frames], bool)
        for key, flags in read_frame_annotations(spec.data_folder).items()
        if all(name in flags and t < len(flags[name]) for name, t in frames)
    }
    return Sequences(
        dataset=spec.name,
        obs_frames=arrays["obs_frames"],
        goal_image=arrays["goal_image"],
        obs_depth=arrays.get("obs_depth"),
        labels=arrays["actions"],
        metres_per_unit=spec.metres_per_unit(),
        frames=frames,
        annotations=annotations,
    )


def _sample_fn(params, obs, goal, obs_depth, key, num_samples, method, config, stats):
    """obs uint8 (B, T, H, W, 3), goal uint8 (B, H, W, 3) -> waypoints (B, S, 8, 2) spacing units, goals visible."""
    goal_mask = jnp.zeros(obs.shape[0], jnp.int32)
    return sampler.sample(method, config, stats, params, obs, goal, goal_mask, obs_depth, key, num_samples)[0]


_sample_jit = jax.jit(_sample_fn, static_argnames=("num_samples", "method", "config", "stats"))


def predict_waypoints(policy, obs_frames, goal_image, obs_depth, key: jax.Array, num_samples: int = 1,
                      batch_size: int = DEFAULT_BATCH_SIZE) -> np.ndarray:
    """Waypoints float32 (N, num_samples, 8, 2) in spacing units for N observations with their goals, in batches
    of `batch_size` (the last one padded). obs_depth is used only by policies that read depth."""
    n = len(obs_frames)
    depth = obs_depth if policy.needs_depth else None
    if policy.needs_depth and depth is None:
        raise ValueError(f"method {policy.method.name} reads depth: draw the sequences with_depth=True")
    out = []
    for k, start in enumerate(range(0, n, batch_size)):
        rows = np.minimum(np.arange(start, start + batch_size), n - 1)
        waypoints = _sample_jit(
            policy.params, jnp.asarray(obs_frames[rows]), jnp.asarray(goal_image[rows]),
            None if depth is None else jnp.asarray(depth[rows]), jax.random.fold_in(key, k),
            num_samples=num_samples, method=policy.method, config=policy.config, stats=policy.action_stats,
        )
        out.append(np.asarray(waypoints)[: min(batch_size, n - start)])
    return np.concatenate(out)


def score(predictions: np.ndarray, labels: np.ndarray, metres_per_unit: float,
          ndtw_threshold_m: float = NDTW_THRESHOLD_M) -> dict[str, float]:
    """Mean metrics (metres) of predictions (N, S, 8, 2) against labels (N, 8, 2), both in spacing units: ade, fde,
    dtw, ndtw of the first sample, and with S > 1 also min_ade, min_fde, min_dtw, max_ndtw over the S samples."""
    predictions = np.asarray(predictions, np.float32) * np.float32(metres_per_unit)
    labels = np.asarray(labels, np.float32) * np.float32(metres_per_unit)
    per_sequence = trajectory_metrics(predictions[:, 0], labels, ndtw_threshold_m)
    if predictions.shape[1] > 1:
        per_sequence.update(best_of_samples_metrics(predictions, labels, ndtw_threshold_m))
    return {k: float(jnp.mean(v)) for k, v in per_sequence.items()}


def evaluate_sequences(policy, sequences: Sequences, key: jax.Array, num_samples: int = 1,
                       ndtw_threshold_m: float = NDTW_THRESHOLD_M, batch_size: int = DEFAULT_BATCH_SIZE) -> dict:
    """Mean metrics of `policy` on `sequences` (metres) and the predictions.

    -> {"metrics": `score`'s dict, "subsets": {annotation: `score`'s dict}, "num_sequences": N,
        "predictions_m": float32 (N, S, 8, 2), "labels_m": float32 (N, 8, 2)}."""
    predictions = predict_waypoints(policy, sequences.obs_frames, sequences.goal_image, sequences.obs_depth,
                                    key, num_samples, batch_size)
    return scored(predictions, sequences, ndtw_threshold_m)


def scored(predictions: np.ndarray, sequences: Sequences, ndtw_threshold_m: float = NDTW_THRESHOLD_M) -> dict:
    """`evaluate_sequences`' result for predictions (N, S, 8, 2) in spacing units, with `subsets`: {annotation:
    `score`'s dict on the flagged sequences} for each annotation that flags any."""
    unit = np.float32(sequences.metres_per_unit)
    subsets = {
        name: score(predictions[flags], sequences.labels[flags], sequences.metres_per_unit, ndtw_threshold_m)
        for name, flags in sequences.annotations.items() if flags.any()
    }
    return {
        "metrics": score(predictions, sequences.labels, sequences.metres_per_unit, ndtw_threshold_m),
        "subsets": subsets,
        "num_sequences": len(sequences),
        "predictions_m": predictions * unit,
        "labels_m": sequences.labels * unit,
    }


def run_benchmark(
    policies: Mapping[str, object],
    specs: Sequence[DatasetSpec],
    num_sequences: int = DEFAULT_SEQUENCES,
    seed: int = 0,
    num_samples: int = 1,
    ndtw_threshold_m: float = NDTW_THRESHOLD_M,
    batch_size: int = DEFAULT_BATCH_SIZE,
    progress: bool = True,
    baselines: Mapping[str, Callable[[Sequences], np.ndarray]] = BASELINES,
) -> tuple[dict, dict]:
    """Every policy and every baseline on every dataset's test sequences (the policies' rows first).

    -> (results, predictions): results is JSON-safe: {"protocol": {...}, "baselines": [names], "datasets": {dataset:
    {"num_sequences": N, "metres_per_unit": u, "subsets": {annotation: count}, "models": {model: {metric: value,
    "subsets": {annotation: {metric: value}}}}}}}; predictions is {dataset: {"labels_m": (N, 8, 2), model:
    (N, S, 8, 2) metres, "subset/<annotation>": bool (N,) the flagged sequences}}."""
    key = jax.random.key(seed)
    results = {
        "protocol": {
            "num_sequences": num_sequences, "seed": seed, "num_samples": num_samples, "units": "metres",
            "ndtw_threshold_m": ndtw_threshold_m, "dtw": "DTW / number of reference points",
            "origin_in_path": False, "goal": "visible", "prediction": "first sample",
        },
        "baselines": list(baselines),
        "datasets": {},
    }
    predictions: dict[str, dict] = {}
    with_depth = any(p.needs_depth for p in policies.values())
    bar = tqdm(total=len(specs) * len(policies), desc="offline benchmark", unit="run", disable=not progress)
    for spec in specs:
        drawn: dict[tuple, Sequences] = {}
        entry = results["datasets"][spec.name] = {"models": {}}

        def record(name: str, out: dict, sequences: Sequences) -> None:
            entry["models"][name] = out["metrics"] | {"subsets": out["subsets"]}
            entry.update(num_sequences=out["num_sequences"], metres_per_unit=sequences.metres_per_unit,
                         subsets={k: int(v.sum()) for k, v in sequences.annotations.items()})
            flags = {f"subset/{k}": v for k, v in sequences.annotations.items()}
            predictions.setdefault(spec.name, {"labels_m": out["labels_m"]} | flags)[name] = out["predictions_m"]

        for name, policy in policies.items():
            cfg = policy.config
            draw_key = (cfg.context_size, cfg.len_traj_pred, tuple(cfg.image_size), with_depth, policy.max_depth_m)
            if draw_key not in drawn:
                drawn[draw_key] = draw_sequences(
                    spec, num_sequences, seed, context_size=cfg.context_size, len_traj_pred=cfg.len_traj_pred,
                    image_size=tuple(cfg.image_size), with_depth=with_depth, max_depth_m=policy.max_depth_m,
                )
            sequences = drawn[draw_key]
            record(name, evaluate_sequences(policy, sequences, key, num_samples, ndtw_threshold_m, batch_size), sequences)
            bar.set_postfix(dataset=spec.name, model=name)
            bar.update(1)
        sequences = next(iter(drawn.values()), None)  # the labels do not depend on how the images were drawn
        for name, predict in baselines.items() if sequences is not None else ():
            record(name, scored(predict(sequences), sequences, ndtw_threshold_m), sequences)
    bar.close()
    return results, predictions


LENGTH_METRICS = ("ade", "fde", "dtw", "min_ade", "min_fde", "min_dtw")  # in metres; the others have no unit


def format_table(results: dict, metrics: Sequence[str] = TABLE_METRICS, dataset_titles: Mapping[str, str] | None = None,
                 model_titles: Mapping[str, str] | None = None, units: str = "metres", subset: str | None = None) -> str:
    """A Markdown table of `run_benchmark` results: one row per model, `metrics` per dataset (Table II's layout).

    `units`: "metres" or "spacing" (lengths divided by the dataset's metres_per_unit). `subset`: an annotation
    (e.g. "obstacle_ahead"): only the flagged sequences, and only the datasets that flag any. A baseline's row says
    so; a model that does not beat the straight-line baseline on a metric has that cell marked with `*`."""
    if units not in ("metres", "spacing"):
        raise ValueError(f"units must be 'metres' or 'spacing', got {units!r}")
    datasets = [d for d in results["datasets"] if subset is None or results["datasets"][d].get("subsets", {}).get(subset)]
    models = list(dict.fromkeys(m for d in datasets for m in results["datasets"][d]["models"]))
    baselines = set(results.get("baselines", ()))
    dataset_titles, model_titles = dataset_titles or {}, model_titles or {}

    def values(d: str, model: str) -> dict:
        row = results["datasets"][d]["models"].get(model, {})
        row = row.get("subsets", {}).get(subset, {}) if subset else row
        scale = results["datasets"][d]["metres_per_unit"] if units == "spacing" else 1.0
        return {m: v / scale if m in LENGTH_METRICS else v for m, v in row.items() if m != "subsets"}

    def worse(m: str, value: float, reference: float | None) -> bool:
        return reference is not None and (value <= reference if m in ("ndtw", "max_ndtw") else value >= reference)

    header = ["model"] + [f"{dataset_titles.get(d, d)} {m.upper()}" for d in datasets for m in metrics]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for model in models:
        title = model_titles.get(model, model) + (" (baseline)" if model in baselines else "")
        cells = [title]
        for d in datasets:
            row, straight = values(d, model), values(d, "straight") if "straight" in baselines else {}
            for m in metrics:
                mark = "*" if model not in baselines and worse(m, row.get(m, 0.0), straight.get(m)) else ""
                cells.append(f"{row[m]:.3f}{mark}" if m in row else "-")
        lines.append("| " + " | ".join(cells) + " |")
    protocol = results["protocol"]
    count = (lambda d: results["datasets"][d]["subsets"][subset]) if subset else (lambda d: results["datasets"][d]["num_sequences"])
    counts = ", ".join(f"{dataset_titles.get(d, d)} {count(d)}" for d in datasets)
    unit_text = "Metres" if units == "metres" else "Spacing units (metres / the dataset's metric_waypoint_spacing)"
    which = f"sequences whose current frame is flagged {subset!r}" if subset else "sequences"
    lines.append("")
    lines.append(
        f"{unit_text}; DTW / |R|; {protocol['prediction']} of the sampler, goal visible; {which} per dataset: {counts} "
        f"(seed {protocol['seed']}); lower is better (nDTW: higher is better, d_th {protocol['ndtw_threshold_m']} m)."
        + (" `*`: no better than the straight-line baseline." if "straight" in baselines else "")
    )
    return "\n".join(lines) + "\n"


def write_results(results: dict, path: str | Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(results, indent=2))
    return path


def benchmark_specs(path: str | Path) -> list[DatasetSpec]:
    """The datasets with a test split named by a YAML file, in its order: either a file with a nomad.yaml-style
    `datasets:` mapping (a training config, for example; its optional `data_config:` supplies the metric
    spacing), or a simulator `data_config.yaml`, whose datasets are then read from the folders beside it
    (`<name>/`, `splits/test/` and `splits/train/` if there is one: the layout `dcling sim generate` writes)."""
    from dcling_jax.config_reader import read_yaml
    from dcling_jax.data.config import load_data_config, read_datasets, with_spacing

    path = Path(path)
    raw = read_yaml(path)
    if "datasets" in raw:
        data_config = load_data_config(raw["data_config"]) if raw.get("data_config") else None
        specs = with_spacing(read_datasets(raw["datasets"]), data_config)
    else:
        data_config = load_data_config(path)
        splits = path.parent / "splits"
        train = str(splits / "train") if (splits / "train").is_dir() else None
        specs = [
            DatasetSpec(name, str(path.parent / name), train, str(splits / "test"), metric_waypoint_spacing=spacing)
            for name, spacing in data_config.metric_waypoint_spacing.items()
        ]
        missing = [s.data_folder for s in specs if not Path(s.data_folder).is_dir()]
        if missing:
            raise DatasetError(path, f"a data_config.yaml needs its datasets beside it; missing folders {missing}")
    specs = [s for s in specs if s.test is not None]
    if not specs:
        raise DatasetError(path, "no dataset has a `test` split; add `test:` folders to evaluate on")
    return specs

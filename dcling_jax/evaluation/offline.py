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
   each averaged over the sequences.

Shapes: obs_frames uint8 (N, T, H, W, 3), goal_image uint8 (N, H, W, 3), obs_depth float32 (N, T, H, W) in
[0, 1] (metres / max_depth_m), labels and predictions (N, [S,] 8, 2). Policies are `navigation.Policy` objects
(method, config, params, action statistics); the sampler here batches over sequences, one compiled function per
(method, config, statistics, batch size, number of samples), shared by every policy of that architecture.
"""

from __future__ import annotations

import dataclasses
import json
import logging
from collections.abc import Mapping, Sequence
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from tqdm import tqdm

from dcling_jax import sampler
from dcling_jax.data.config import DatasetSpec
from dcling_jax.data.format import DatasetError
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

    def __len__(self) -> int:
        return len(self.labels)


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
    keys = ("obs_frames", "goal_image", "actions") + (("obs_depth",) if with_depth else ())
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
        raise DatasetError(spec.test_split, f"dataset {spec.name}: the test split has no positive, action-masked sample")
    if count < num_sequences:
        log.warning("dataset %s: only %d positive test sequences (asked for %d)", spec.name, count, num_sequences)
    arrays = {k: np.concatenate(v) for k, v in kept.items()}
    return Sequences(
        dataset=spec.name,
        obs_frames=arrays["obs_frames"],
        goal_image=arrays["goal_image"],
        obs_depth=arrays.get("obs_depth"),
        labels=arrays["actions"],
        metres_per_unit=spec.metric_waypoint_spacing * spec.waypoint_spacing,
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

    -> {"metrics": `score`'s dict, "num_sequences": N, "predictions_m": float32 (N, S, 8, 2),
        "labels_m": float32 (N, 8, 2)}."""
    predictions = predict_waypoints(policy, sequences.obs_frames, sequences.goal_image, sequences.obs_depth,
                                    key, num_samples, batch_size)
    unit = np.float32(sequences.metres_per_unit)
    return {
        "metrics": score(predictions, sequences.labels, sequences.metres_per_unit, ndtw_threshold_m),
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
) -> tuple[dict, dict]:
    """Every policy on every dataset's test sequences.

    -> (results, predictions): results is JSON-safe: {"protocol": {...}, "datasets": {dataset: {"num_sequences": N,
    "models": {model: {metric: value}}}}}; predictions is {dataset: {"labels_m": (N, 8, 2), model: (N, S, 8, 2)}}."""
    key = jax.random.key(seed)
    results = {
        "protocol": {
            "num_sequences": num_sequences, "seed": seed, "num_samples": num_samples, "units": "metres",
            "ndtw_threshold_m": ndtw_threshold_m, "dtw": "DTW / number of reference points",
            "origin_in_path": False, "goal": "visible", "prediction": "first sample",
        },
        "datasets": {},
    }
    predictions: dict[str, dict] = {}
    jobs = [(spec, name) for spec in specs for name in policies]
    with_depth = any(p.needs_depth for p in policies.values())
    bar = tqdm(total=len(jobs), desc="offline benchmark", unit="run", disable=not progress)
    for spec in specs:
        drawn: dict[tuple, Sequences] = {}
        entry = results["datasets"][spec.name] = {"models": {}}
        for name, policy in policies.items():
            cfg = policy.config
            draw_key = (cfg.context_size, cfg.len_traj_pred, tuple(cfg.image_size), with_depth, policy.max_depth_m)
            if draw_key not in drawn:
                drawn[draw_key] = draw_sequences(
                    spec, num_sequences, seed, context_size=cfg.context_size, len_traj_pred=cfg.len_traj_pred,
                    image_size=tuple(cfg.image_size), with_depth=with_depth, max_depth_m=policy.max_depth_m,
                )
            sequences = drawn[draw_key]
            out = evaluate_sequences(policy, sequences, key, num_samples, ndtw_threshold_m, batch_size)
            entry["models"][name] = out["metrics"]
            entry["num_sequences"] = out["num_sequences"]
            predictions.setdefault(spec.name, {"labels_m": out["labels_m"]})[name] = out["predictions_m"]
            bar.set_postfix(dataset=spec.name, model=name)
            bar.update(1)
    bar.close()
    return results, predictions


def format_table(results: dict, metrics: Sequence[str] = TABLE_METRICS, dataset_titles: Mapping[str, str] | None = None,
                 model_titles: Mapping[str, str] | None = None) -> str:
    """A Markdown table of `run_benchmark` results: one row per model, `metrics` per dataset (Table II's layout)."""
    datasets = list(results["datasets"])
    models = list(dict.fromkeys(m for d in datasets for m in results["datasets"][d]["models"]))
    dataset_titles, model_titles = dataset_titles or {}, model_titles or {}
    header = ["model"] + [f"{dataset_titles.get(d, d)} {m.upper()}" for d in datasets for m in metrics]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for model in models:
        cells = [model_titles.get(model, model)]
        for d in datasets:
            values = results["datasets"][d]["models"].get(model, {})
            cells += [f"{values[m]:.3f}" if m in values else "-" for m in metrics]
        lines.append("| " + " | ".join(cells) + " |")
    protocol = results["protocol"]
    counts = ", ".join(f"{dataset_titles.get(d, d)} {results['datasets'][d]['num_sequences']}" for d in datasets)
    lines.append("")
    lines.append(
        f"Metres; DTW / |R|; {protocol['prediction']} of the sampler, goal visible; sequences per dataset: {counts} "
        f"(seed {protocol['seed']}); lower is better (nDTW: higher is better, d_th {protocol['ndtw_threshold_m']} m)."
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
    (`<name>/` and `splits/test/`, the layout `dcling sim generate` writes)."""
    import yaml

    from dcling_jax.data.config import dataset_specs, load_data_config

    path = Path(path)
    try:
        raw = yaml.safe_load(path.read_text()) or {}
    except (OSError, yaml.YAMLError) as err:
        raise DatasetError(path, f"cannot read the data config ({type(err).__name__})") from None
    if not isinstance(raw, dict):
        raise DatasetError(path, "expected a mapping with `datasets:` or a data_config.yaml")
    if "datasets" in raw:
        data_config = load_data_config(raw["data_config"]) if raw.get("data_config") else None
        specs = dataset_specs(raw["datasets"], data_config)
    else:
        data_config = load_data_config(path)
        specs = [
            DatasetSpec(name, str(path.parent / name), test_split=str(path.parent / "splits" / "test"), metric_waypoint_spacing=spacing)
            for name, spacing in data_config.metric_waypoint_spacing.items()
        ]
        missing = [s.data_folder for s in specs if not Path(s.data_folder).is_dir()]
        if missing:
            raise DatasetError(path, f"a data_config.yaml needs its datasets beside it; missing folders {missing}")
    specs = [s for s in specs if s.test_split is not None]
    if not specs:
        raise DatasetError(path, "no dataset has a `test` split; add `test:` folders to evaluate on")
    return specs

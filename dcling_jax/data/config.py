"""Dataset configuration with the key names of the public `nomad.yaml` (`datasets:`) and `data_config.yaml`.

A `nomad.yaml`-style block

```
datasets:
  recon:
    data_folder: /data/recon
    train: /data/splits/recon/train/     # folder holding traj_names.txt
    test: /data/splits/recon/test/
    end_slack: 3
    goals_per_obs: 1                     # accepted, unused (as in the reference)
    negative_mining: True                # accepted, unused: negatives come from goal offset 0
    weight: 2.0                          # ours: times per epoch this dataset is seen (default 1)
```

becomes `DatasetSpec`s via `dataset_specs(block, data_config)`. The data config YAML has one block per dataset
with `metric_waypoint_spacing` (metres per frame) and a top-level `action_stats: {min: [x, y], max: [x, y]}` for
the (dx, dy) waypoint deltas.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import yaml

from dcling_jax.actions import ActionStats
from dcling_jax.data.format import DatasetError

@dataclasses.dataclass(frozen=True)
class DataConfig:
    """A data_config.yaml: metric waypoint spacing (m per frame) per dataset name, and the action statistics."""

    metric_waypoint_spacing: dict[str, float]
    action_stats: ActionStats = dataclasses.field(default_factory=ActionStats)


def _positive_number(value, path, key: str) -> float:
    try:
        number = float(value)
    except (TypeError, ValueError):
        number = float("nan")
    if not number > 0 or number == float("inf"):
        raise DatasetError(path, f"{key} must be a positive number of metres, got {value!r}")
    return number


def load_data_config(path: str | Path) -> DataConfig:
    """Read a data_config.yaml. Raises DatasetError naming the file and key for anything malformed."""
    try:
        with open(path) as f:
            raw = yaml.safe_load(f) or {}
    except (OSError, yaml.YAMLError) as err:
        raise DatasetError(path, f"cannot read the data config ({type(err).__name__}: {str(err).splitlines()[0]})") from None
    if not isinstance(raw, dict):
        raise DatasetError(path, "expected a mapping of dataset names (and action_stats)")
    spacing = {}
    for name, block in raw.items():
        if name == "action_stats":
            continue
        if not isinstance(block, dict) or "metric_waypoint_spacing" not in block:
            raise DatasetError(path, f"dataset {name!r} needs a metric_waypoint_spacing (metres per frame)")
        spacing[name] = _positive_number(block["metric_waypoint_spacing"], path, f"{name}.metric_waypoint_spacing")
    try:
        stats = ActionStats.from_dict(raw["action_stats"]) if "action_stats" in raw else ActionStats()
    except (KeyError, TypeError, ValueError) as err:
        raise DatasetError(path, f"action_stats must have min and max lists of 2 numbers ({err})") from None
    return DataConfig(metric_waypoint_spacing=spacing, action_stats=stats)


@dataclasses.dataclass(frozen=True)
class DatasetSpec:
    """One dataset of a run. `metric_waypoint_spacing` is metres per frame (from the data config);
    `waypoint_spacing` is in frames; `weight` is how many times per epoch the dataset is seen on average
    (all 1: every sample exactly once per epoch, the reference's concatenation)."""

    name: str
    data_folder: str
    train_split: str | None = None
    test_split: str | None = None
    metric_waypoint_spacing: float = 1.0
    end_slack: int = 0
    waypoint_spacing: int = 1
    goals_per_obs: int = 1
    negative_mining: bool = True
    weight: float = 1.0

    def __post_init__(self):
        if self.waypoint_spacing < 1 or self.end_slack < 0:
            raise DatasetError(f"datasets.{self.name}", "waypoint_spacing must be >= 1 and end_slack >= 0")
        if not self.weight > 0 or not self.metric_waypoint_spacing > 0:
            raise DatasetError(f"datasets.{self.name}", "weight and metric_waypoint_spacing must be positive")

    def split_folder(self, split: str) -> str:
        """The split folder for 'train' or 'test'; raises if the spec has none."""
        if split not in ("train", "test"):
            raise ValueError(f"split must be 'train' or 'test', got {split!r}")
        folder = self.train_split if split == "train" else self.test_split
        if folder is None:
            raise DatasetError(f"datasets.{self.name}", f"no {split!r} split folder; set `{split}:` in its config")
        return folder


_YAML_KEYS = {"train": "train_split", "test": "test_split"}


def dataset_specs(datasets: dict, data_config: DataConfig | None = None) -> list[DatasetSpec]:
    """A nomad.yaml `datasets:` mapping -> DatasetSpecs, in its order. `metric_waypoint_spacing` comes from the
    dataset's own block if given, else from `data_config`; a dataset found in neither is an error."""
    fields = {f.name for f in dataclasses.fields(DatasetSpec)}
    specs = []
    for name, block in datasets.items():
        values = {_YAML_KEYS.get(k, k): v for k, v in dict(block).items()}
        unknown = sorted(set(values) - fields)
        if unknown:
            raise DatasetError(f"datasets.{name}", f"unknown keys {unknown}; valid keys are {sorted(fields - {'name'})}")
        if "metric_waypoint_spacing" not in values:
            if data_config is None or name not in data_config.metric_waypoint_spacing:
                raise DatasetError(f"datasets.{name}", "no metric_waypoint_spacing in its block or in the data config")
            values["metric_waypoint_spacing"] = data_config.metric_waypoint_spacing[name]
        specs.append(DatasetSpec(name=name, **values))
    return specs

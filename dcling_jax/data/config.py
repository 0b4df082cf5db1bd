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

becomes `DatasetSpec`s via `read_datasets(block)` (the project's one config reader, `dcling_jax.config_reader`)
and `with_spacing(specs, data_config)`. The data config YAML has one block per dataset
with `metric_waypoint_spacing` (metres per frame) and a top-level `action_stats: {min: [x, y], max: [x, y]}` for
the (dx, dy) waypoint deltas.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import yaml

from dcling_jax.actions import ActionStats
from dcling_jax.config_reader import read_entries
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
    """One dataset of a run: a nomad.yaml `datasets:` entry, whose key is the name. `train` / `test` are split
    folders holding `traj_names.txt` (None: the dataset has no such split; one without `train` is evaluated
    only). `metric_waypoint_spacing` is metres per frame (None: taken from the run's data config, `with_spacing`);
    `waypoint_spacing` is in frames; `end_slack` the frames dropped at the end of each trajectory; `weight` how
    many times per epoch the dataset is seen on average (all 1: every sample exactly once per epoch, the
    reference's concatenation). `goals_per_obs` and `negative_mining` are accepted and unused, as in the
    reference (negatives come from goal offset 0)."""

    name: str
    data_folder: str
    train: str | None = None
    test: str | None = None
    metric_waypoint_spacing: float | None = None
    end_slack: int = 0
    waypoint_spacing: int = 1
    goals_per_obs: int = 1
    negative_mining: bool = True
    weight: float = 1.0

    def __post_init__(self):
        if self.waypoint_spacing < 1 or self.end_slack < 0:
            raise DatasetError(f"datasets.{self.name}", "waypoint_spacing must be >= 1 and end_slack >= 0")
        spacing = self.metric_waypoint_spacing
        if not self.weight > 0 or (spacing is not None and not spacing > 0):
            raise DatasetError(f"datasets.{self.name}", "weight and metric_waypoint_spacing must be positive")

    def split_folder(self, split: str) -> str:
        """The split folder for 'train' or 'test'; raises if the spec has none."""
        if split not in ("train", "test"):
            raise ValueError(f"split must be 'train' or 'test', got {split!r}")
        folder = self.train if split == "train" else self.test
        if folder is None:
            raise DatasetError(f"datasets.{self.name}", f"no {split!r} split folder; set `{split}:` in its config")
        return folder

    def metres_per_unit(self) -> float:
        """Metres per waypoint step (`metric_waypoint_spacing * waypoint_spacing`), the unit of the labels."""
        if self.metric_waypoint_spacing is None:
            raise DatasetError(f"datasets.{self.name}", "no metric_waypoint_spacing in its block or in the data config")
        return self.metric_waypoint_spacing * self.waypoint_spacing


def read_datasets(datasets, where: str = "datasets") -> list[DatasetSpec]:
    """A nomad.yaml `datasets:` mapping -> DatasetSpecs, in its order (the keys are the names)."""
    return list(read_entries(DatasetSpec, datasets, where).values())


def with_spacing(specs: list[DatasetSpec], data_config: DataConfig | None) -> list[DatasetSpec]:
    """The specs, each without its own `metric_waypoint_spacing` given the one of `data_config`; a dataset
    found in neither is an error."""
    known = data_config.metric_waypoint_spacing if data_config is not None else {}
    out = [
        dataclasses.replace(spec, metric_waypoint_spacing=known[spec.name])
        if spec.metric_waypoint_spacing is None and spec.name in known else spec
        for spec in specs
    ]
    for spec in out:
        spec.metres_per_unit()  # raises for a dataset without a spacing
    return out

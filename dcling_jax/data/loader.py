"""The grain input pipeline: sample index -> seeded shuffle / weighted mix -> sample construction -> batches.

Pipeline (grain's dataset API, everything indexed, so it is deterministic and resumable):

1. A global stream of sample ids. shuffle=True and every weight 1: the concatenation of all datasets, shuffled
   with `seed` and reshuffled each epoch, so every sample is seen exactly once per epoch (the reference's
   shuffled ConcatDataset). Other weights: each dataset is shuffled and repeated on its own and the datasets are
   mixed in proportion weight x size; an epoch is then round(sum(weight x size)) samples, so a dataset of weight
   w is seen w times per epoch on average. shuffle=False: every sample once, in order (evaluation).
2. `sampling.make_sample` on each id, its goal drawn from a generator seeded by (seed, position in the stream),
   so the samples do not depend on the number of workers or processes.
3. Process shard: positions shard_index, shard_index + shard_count, ... of the stream.
4. Optional worker processes (`worker_count`), then batching in the main process, so batches are identical
   for any worker count. The iterator's get_state()/set_state() resume exactly.

Batches are dicts of numpy arrays (B = batch_size per process): obs_frames uint8 (B, context_size+1, H, W, 3),
goal_image uint8 (B, H, W, 3), actions float32 (B, len_traj_pred, 2), distance int32 (B,), action_mask float32
(B,), goal_pos float32 (B, 2), dataset_index int32 (B,) (position of the dataset in `specs`), sample_row int32
(B,) (the sample's row in that dataset's `SplitIndex`: which trajectory and frame), and with depth obs_depth
float32 (B, context_size+1, H, W) in [0, 1].

Checkpointing with orbax (the iterator is saved per process as JSON):
    it = iter(loader)
    manager.save(step, args=ocp.args.Composite(..., data=grain.checkpoint.CheckpointSave(it)))
    manager.restore(step, args=ocp.args.Composite(..., data=grain.checkpoint.CheckpointRestore(iter(new_loader))))
"""

from __future__ import annotations

import dataclasses

import grain
import numpy as np

from dcling_jax.data.config import DatasetSpec
from dcling_jax.data.format import DatasetError
from dcling_jax.data.sampling import SampleConfig, SplitIndex, build_index, make_sample


class BuildSample(grain.transforms.RandomMap):
    """Global sample id -> sample dict (see `sampling.make_sample`)."""

    def __init__(self, indexes: list[SplitIndex], config: SampleConfig):
        self.indexes = indexes
        self.config = config
        self.offsets = np.cumsum([0] + [len(index) for index in indexes])

    def random_map(self, element: int, rng: np.random.Generator) -> dict:
        dataset = int(np.searchsorted(self.offsets, element, side="right")) - 1
        return make_sample(self.indexes[dataset], int(element - self.offsets[dataset]), rng, self.config, dataset)


@dataclasses.dataclass(frozen=True)
class Loader:
    """Iterable over batches; `iter(loader)` is a grain DatasetIterator with get_state() / set_state().

    samples_per_epoch counts all processes; steps_per_epoch is this process's full batches per epoch."""

    dataset: grain.IterDataset
    samples_per_epoch: int
    steps_per_epoch: int
    indexes: list[SplitIndex]

    def __iter__(self) -> grain.DatasetIterator:
        return iter(self.dataset)


def _sample_stream(sizes: list[int], weights: list[float], seed: int, shuffle: bool, num_epochs: int | None) -> tuple[grain.MapDataset, int]:
    """The global stream of sample ids and its epoch length."""
    total = sum(sizes)
    if not shuffle:
        return grain.MapDataset.range(total).repeat(num_epochs), total
    if all(w == 1.0 for w in weights):
        return grain.MapDataset.range(total).shuffle(seed=seed).repeat(num_epochs), total
    epoch = int(round(sum(w * n for w, n in zip(weights, sizes))))
    offsets = np.cumsum([0] + sizes)
    parts = [
        grain.MapDataset.range(int(offsets[i]), int(offsets[i + 1])).shuffle(seed=seed + 1 + i).repeat()
        for i in range(len(sizes))
    ]
    stream = grain.MapDataset.mix(parts, weights=[w * n for w, n in zip(weights, sizes)])
    return (stream if num_epochs is None else stream[: epoch * num_epochs]), epoch


def make_loader(
    specs: list[DatasetSpec],
    split: str,
    batch_size: int,
    seed: int,
    *,
    context_size: int = 3,
    len_traj_pred: int = 8,
    image_size: tuple[int, int] = (96, 96),
    min_dist_cat: int = 0,
    max_dist_cat: int = 20,
    min_action_distance: int = 3,
    max_action_distance: int = 20,
    with_depth: bool = False,
    max_depth_m: float = 10.0,
    learn_angle: bool = False,
    worker_count: int = 0,
    shard_index: int = 0,
    shard_count: int = 1,
    shuffle: bool = True,
    num_epochs: int | None = None,
    drop_remainder: bool = True,
) -> Loader:
    """A loader over the `split` ('train' or 'test') of `specs`. num_epochs None repeats forever.

    image_size is (width, height); max_depth_m is the depth that maps to 1; learn_angle adds the heading to the
    actions (`sampling`). Raises DatasetError naming the file if a split or trajectory is unreadable, or a dataset
    lacks depth while with_depth is set."""
    if not specs:
        raise ValueError("make_loader needs at least one DatasetSpec")
    if not 0 <= shard_index < shard_count:
        raise ValueError(f"shard_index {shard_index} must be in [0, shard_count={shard_count})")
    config = SampleConfig(context_size, len_traj_pred, tuple(image_size), min_dist_cat, max_dist_cat,
                          min_action_distance, max_action_distance, with_depth, max_depth_m, learn_angle)
    indexes = [build_index(spec, split, config) for spec in specs]
    empty = [index.spec.name for index in indexes if len(index) == 0]
    if empty:
        raise DatasetError(f"datasets {empty}", f"no samples in split {split!r}: every trajectory is shorter than "
                           f"context ({context_size}) + prediction ({len_traj_pred}) + end_slack frames")
    stream, epoch = _sample_stream([len(i) for i in indexes], [s.weight for s in specs], seed, shuffle, num_epochs)
    stream = stream.random_map(BuildSample(indexes, config), seed=seed)[shard_index::shard_count]
    dataset = stream.to_iter_dataset()
    if worker_count > 0:
        dataset = dataset.mp_prefetch(grain.MultiprocessingOptions(num_workers=worker_count))
    dataset = dataset.batch(batch_size, drop_remainder=drop_remainder)
    return Loader(dataset, epoch, (epoch // shard_count) // batch_size, indexes)

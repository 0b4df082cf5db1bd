"""Loader throughput: samples/s at batch 32 (4 obs frames + depth + goal, 96x96 from 160x120 JPEGs).

Writes a synthetic dataset (default 8 trajectories x 40 frames, with depth) into a temporary folder, then times
`make_loader(..., with_depth=True)` for each worker count after one warm-up batch. Compare with the train step's
consumption: batch / step time (a full-size step of ~3-5 s at batch 32 consumes ~6-11 samples/s).

    python experiments/bench_data.py [--batches 30] [--workers 0 2]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from dcling_jax.data.config import DatasetSpec
from dcling_jax.data.format import write_split, write_trajectory
from dcling_jax.data.loader import make_loader
from dcling_jax.data.synthetic import straight_positions


def write_bench_dataset(root: Path, trajectories: int, length: int) -> DatasetSpec:
    rng = np.random.default_rng(0)
    names = [f"traj_{i}" for i in range(trajectories)]
    for name in names:
        frames = rng.integers(0, 256, (length, 120, 160, 3), dtype=np.uint8)
        positions, yaw = straight_positions(length, 0.25, 0.0)
        write_trajectory(root / "data", name, frames, positions, yaw, rng.uniform(0.3, 8.0, (length, 120, 160)), "bench")
    write_split(root / "split", names)
    return DatasetSpec("bench", str(root / "data"), str(root / "split"), metric_waypoint_spacing=0.25)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batches", type=int, default=30)
    parser.add_argument("--batch-size", type=int, default=32)
    parser.add_argument("--workers", type=int, nargs="+", default=[0, 2])
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        spec = write_bench_dataset(Path(tmp), trajectories=8, length=40)
        for workers in args.workers:
            it = iter(make_loader([spec], "train", args.batch_size, seed=0, with_depth=True, worker_count=workers))
            next(it)
            start = time.perf_counter()
            for _ in range(args.batches):
                next(it)
            elapsed = time.perf_counter() - start
            rate = args.batches * args.batch_size / elapsed
            print(f"workers={workers}: {rate:.0f} samples/s ({elapsed / args.batches * 1000:.0f} ms per batch of {args.batch_size})")


if __name__ == "__main__":
    main()

"""Data parallelism of `dcling train`: 4 CPU devices in one process, and 2 processes joined by jax.distributed.

Both are compared with a single-device run of the same tiny nomad_ft config (`REFERENCE_SETS`: 8 steps, all of
them saved, evaluation and images off; the same settings as the reference run, so one compiled step serves). With 2 processes each loads every other sample of the stream (`shard_index::2`), so its global batch
holds the single-process batch's samples in the order [0, 2, 1, 3]; the single-process reference is fed that
same order (rows permuted before sharding), since the step's noise and goal masks follow the batch rows.
"""

from __future__ import annotations

import socket
import subprocess

import numpy as np
from train_runs import (
    REFERENCE_SETS,
    REFERENCE_STEPS,
    ROOT,
    child_env,
    command,
    max_difference,
    restore,
    run_child,
    run_in_process,
    train_args,
)

from dcling_jax.training import distributed

STEPS = REFERENCE_STEPS
SETS = REFERENCE_SETS
COMPARED_STEPS = (1, 2, 3, STEPS)
BOUND = 1e-6
"""Largest |difference| allowed in any parameter, EMA or optimiser-state entry (float32 rounding of the
gradient all-reduce, amplified at most by Adam's normalisation over 3 steps at lr 1e-3)."""


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_four_devices_give_the_parameters_of_one(nomad_ft_reference, tiny_data, tmp_path):
    workdir = tmp_path / "run"
    run_child(train_args("nomad_ft", workdir, tiny_data, *SETS), XLA_FLAGS="--xla_force_host_platform_device_count=4")
    for step in COMPARED_STEPS:
        diff = max_difference(restore(workdir, step)["state"], restore(nomad_ft_reference, step)["state"])
        print(f"4 devices vs 1, step {step}: max |difference| {diff:.3g}")
        assert diff <= BOUND, f"step {step}: 4 devices differ from 1 by {diff}"


def test_two_processes_agree_with_one(tiny_data, tmp_path, monkeypatch):
    processes, local = 2, 2
    order = np.array([p + processes * j for p in range(processes) for j in range(local)])
    shard_batch = distributed.DataParallel.shard_batch
    monkeypatch.setattr(distributed.DataParallel, "shard_batch", lambda self, b: shard_batch(self, {k: v[order] for k, v in b.items()}))
    permuted = tmp_path / "single"
    assert run_in_process(train_args("nomad_ft", permuted, tiny_data, *SETS)) == 0

    workdir = tmp_path / "multi"
    port = _free_port()
    children = [
        subprocess.Popen(
            command(
                train_args("nomad_ft", workdir, tiny_data, *SETS)
                + ["--coordinator", f"127.0.0.1:{port}", "--num-processes", str(processes), "--process-id", str(i),
                   "--coordinator-timeout", "60"]
            ),
            env=child_env(), cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
        )
        for i in range(processes)
    ]
    outputs = []
    for child in children:
        try:
            outputs.append(child.communicate(timeout=900)[0])
        finally:
            if child.poll() is None:
                child.kill()
    assert [c.returncode for c in children] == [0, 0], "\n---\n".join(o[-3000:] for o in outputs)
    assert len(list((workdir / "events").glob("events.out.tfevents.*"))) == 1, "only process 0 writes events"
    for step in COMPARED_STEPS:
        diff = max_difference(restore(workdir, step)["state"], restore(permuted, step)["state"])
        print(f"2 processes vs 1, step {step}: max |difference| {diff:.3g}")
        assert diff <= BOUND, f"step {step}: 2 processes differ from 1 by {diff}"

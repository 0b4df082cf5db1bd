"""Data parallelism of `dcling train`: 4 CPU devices in one process, and 2 processes joined by jax.distributed.

Both are compared with a single-device run of the same tiny nomad_ft config (`REFERENCE_SETS`: 8 steps, a
checkpoint every 2, evaluation and images off; the settings of the reference run, so one compiled step serves both).
With 2 processes each loads every other sample of the stream (`shard_index::2`), so its global batch holds the
single-process batch's samples in the order [0, 2, 1, 3]; the single-process run compared with it is fed that
same order (rows permuted before sharding), since the step's noise and goal masks follow the batch rows.
"""

from __future__ import annotations

import socket
import subprocess

import numpy as np
import pytest

from dcling_jax.training import distributed
from dcling_jax.training.events import read_events
from tests.helpers.train_runs import (
    REFERENCE_SAVED,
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

pytestmark = pytest.mark.fast_compile  # plumbing, not numerics: XLA optimisation off (tests/helpers/compile_mode.py)

STEPS = REFERENCE_STEPS
SETS = REFERENCE_SETS
LR = 1e-3  # the tiny configs' lr
FIRST_STEP_BOUND, METRIC_BOUND = 1e-5, 1e-4
"""Relative difference allowed in the loss and gradient norm of the first step (the same parameters, so float32
rounding only) and of every step (parameters that differ as below)."""
GRADIENT_BOUND = 2e-4
"""Difference allowed in Adam's moments (running averages of the gradient and its square), relative to the
largest entry: float32 rounding of the gradient all-reduce, grown over 8 steps."""


def parameter_bound(step: int) -> float:
    """Difference allowed in any parameter or EMA entry after `step` steps. Adam divides each gradient entry by
    its own magnitude, so an entry whose gradient is rounding noise (the attention key bias: softmax ignores it;
    the goal encoder in a step whose goals are all masked: its gradient is 0 in exact arithmetic) moves by up to lr
    per step either way in each run, so two runs can differ by 2 lr per step. Measured: at most 1.0e-3 on one
    2-core machine; 1.18e-3 at step 2 on another (AMD EPYC; the goal encoder's conv_head kernel). The other
    entries agree far closer, and the moments' bound above is the tight check."""
    return 2 * LR * step


def assert_same_training(workdir, reference, label: str) -> None:
    ours, theirs = read_events(workdir / "events"), read_events(reference / "events")
    for tag in ("train/loss", "train/grad_norm"):
        a, b = np.array([v for _, v in ours[tag]]), np.array([v for _, v in theirs[tag]])
        assert a.shape == b.shape == (STEPS,)
        relative = np.abs(a - b) / np.abs(b)
        print(f"{label}: {tag} relative difference {relative[0]:.3g} at step 1, {relative.max():.3g} at most")
        assert relative[0] <= FIRST_STEP_BOUND and relative.max() <= METRIC_BOUND, f"{label}: {tag} {a} vs {b}"
    for step in REFERENCE_SAVED:
        a, b = restore(workdir, step)["state"], restore(reference, step)["state"]
        moments = [k for k in b if k.startswith(("opt_state/0/mu/", "opt_state/0/nu/"))]
        scale = max(float(np.max(np.abs(b[k]))) for k in moments)
        gradient = max_difference({k: a[k] for k in moments}, {k: b[k] for k in moments}) / scale
        weights = [k for k in b if k.startswith(("trainable/", "ema/"))]
        parameter, worst = max((max_difference({k: a[k]}, {k: b[k]}), k) for k in weights)
        print(f"{label}, step {step}: gradient moments {gradient:.3g} (relative), parameters {parameter:.3g} ({worst})")
        assert gradient <= GRADIENT_BOUND and parameter <= parameter_bound(step), f"{label}: step {step} differs ({worst})"
        assert np.array_equal(a["step"], b["step"]) and np.array_equal(a["rng"], b["rng"])


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.slow  # a child process that compiles the step for 4 devices: ~2.5 CPU-minutes
def test_four_devices_give_the_parameters_of_one(nomad_ft_reference, tiny_data, tmp_path):
    workdir = tmp_path / "run"
    run_child(train_args("nomad_ft", workdir, tiny_data, *SETS), XLA_FLAGS="--xla_force_host_platform_device_count=4")
    assert_same_training(workdir, nomad_ft_reference, "4 devices vs 1")


@pytest.mark.slow  # two child processes that each compile the step: ~5 CPU-minutes
def test_two_processes_agree_with_one(tiny_data, tmp_path, monkeypatch):
    processes, local = 2, 2
    order = np.array([p + processes * j for p in range(processes) for j in range(local)])
    shard_batch = distributed.DataParallel.shard_batch
    permute = lambda self, batch: shard_batch(self, {k: v[order] for k, v in batch.items()})
    monkeypatch.setattr(distributed.DataParallel, "shard_batch", permute)
    permuted = tmp_path / "single"
    assert run_in_process(train_args("nomad_ft", permuted, tiny_data, *SETS)) == 0

    workdir = tmp_path / "multi"
    port = _free_port()
    # Without the compilation cache: process 0 would find the single-process programs there and process 1
    # (device 1) would not, and the first collective could time out while process 1 still compiles.
    env = {k: v for k, v in child_env().items() if k != "JAX_COMPILATION_CACHE_DIR"} | {"DCLING_COMPILATION_CACHE": "off"}
    children = [
        subprocess.Popen(
            command(
                train_args("nomad_ft", workdir, tiny_data, *SETS)
                + ["--coordinator", f"127.0.0.1:{port}", "--num-processes", str(processes), "--process-id", str(i),
                   "--coordinator-timeout", "60"]
            ),
            env=env, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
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
    assert_same_training(workdir, permuted, "2 processes vs 1")

"""Crash safety of `dcling train`: a killed run, a damaged checkpoint and a NaN loss lose no good work.

The reference is one uninterrupted 8-step nomad_ft tiny run with a checkpoint every 2 steps (evaluation and images
off, fixture `nomad_ft_reference`); the other runs use the same command line, so they must end bitwise
identical to it.
"""

from __future__ import annotations

import logging
import shutil
import signal
import subprocess
import time

import numpy as np
import pytest

from dcling_jax.training import distributed
from tests.helpers.train_runs import (
    REFERENCE_SETS,
    REFERENCE_STEPS,
    ROOT,
    assert_bitwise_equal,
    checkpoint_steps,
    child_env,
    command,
    restore,
    run_in_process,
    train_args,
)

pytestmark = pytest.mark.fast_compile  # plumbing, not numerics: XLA optimisation off (tests/helpers/compile_mode.py)

STEPS = REFERENCE_STEPS
SETS = REFERENCE_SETS


@pytest.mark.slow  # three tiny runs in child processes, one killed: ~3 minutes on 2 cores
def test_run_killed_mid_training_resumes_bitwise_identical(nomad_ft_reference, tiny_data, tmp_path):
    workdir = tmp_path / "run"
    args = train_args("nomad_ft", workdir, tiny_data, *SETS)
    child = subprocess.Popen(command(args), env=child_env(), cwd=ROOT, stdout=subprocess.DEVNULL,
                             stderr=subprocess.PIPE)
    try:
        while not [s for s in checkpoint_steps(workdir) if s >= 2] and child.poll() is None:
            time.sleep(0.01)
        child.send_signal(signal.SIGKILL)
        child.wait(timeout=60)
    finally:
        if child.poll() is None:
            child.kill()
    assert child.returncode == -signal.SIGKILL, child.stderr.read().decode()[-3000:]
    killed_at = checkpoint_steps(workdir)
    assert killed_at and 2 <= killed_at[-1] < STEPS, f"the run was not stopped mid-training: {killed_at}"

    assert run_in_process(args) == 0
    assert checkpoint_steps(workdir)[-1] == STEPS
    for step in (killed_at[-1], STEPS):
        assert_bitwise_equal(restore(workdir, step)["state"], restore(nomad_ft_reference, step)["state"])


@pytest.mark.slow
def test_damaged_latest_checkpoint_is_reported_and_the_previous_one_used(
    nomad_ft_reference, tiny_data, tmp_path, caplog
):
    workdir = tmp_path / "run"
    shutil.copytree(nomad_ft_reference, workdir)
    latest = workdir / "checkpoints" / str(STEPS)
    data_files = sorted((p for p in (latest / "state").rglob("*") if p.is_file()), key=lambda p: p.stat().st_size)
    biggest = data_files[-1]
    biggest.write_bytes(biggest.read_bytes()[: biggest.stat().st_size // 2])

    with caplog.at_level(logging.WARNING):
        assert run_in_process(train_args("nomad_ft", workdir, tiny_data, *SETS)) == 0
    reports = [r.getMessage() for r in caplog.records if "cannot be restored" in r.getMessage()]
    assert reports and f"/{STEPS} cannot be restored" in reports[0], caplog.text[-2000:]
    assert (workdir / "checkpoints" / "damaged" / str(STEPS)).is_dir()
    assert checkpoint_steps(workdir)[-1] == STEPS
    assert_bitwise_equal(restore(workdir, STEPS)["state"], restore(nomad_ft_reference, STEPS)["state"])


@pytest.mark.slow
def test_nan_loss_stops_the_run_and_keeps_the_last_good_checkpoint(tiny_data, tmp_path, monkeypatch, capsys):
    poisoned_step = 3
    calls = []
    shard_batch = distributed.DataParallel.shard_batch

    def poison(self, local_batch):
        calls.append(1)
        if len(calls) == poisoned_step:
            local_batch = {**local_batch, "actions": np.full_like(local_batch["actions"], np.nan)}
        return shard_batch(self, local_batch)

    monkeypatch.setattr(distributed.DataParallel, "shard_batch", poison)
    workdir = tmp_path / "run"
    assert run_in_process(train_args("nomad_ft", workdir, tiny_data, *SETS)) == 2
    message = capsys.readouterr().err
    assert f"non-finite training metrics at step {poisoned_step}" in message and "last good state" in message
    assert checkpoint_steps(workdir) == [2]
    state = restore(workdir, 2)["state"]
    assert all(np.all(np.isfinite(v)) for k, v in state.items() if v.dtype.kind == "f")

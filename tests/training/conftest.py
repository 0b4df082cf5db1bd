"""Fixtures of the training tests: the synthetic dataset and a tiny NoMaD (the compilation cache is set up in
tests/conftest.py)."""

from __future__ import annotations

from pathlib import Path

import pytest


@pytest.fixture(scope="session")
def tiny_data(tmp_path_factory) -> Path:
    """The synthetic three-trajectory dataset with depth: <root>/data and <root>/splits/{train,test}."""
    from dcling_jax.data.synthetic import write_synthetic_dataset

    root = tmp_path_factory.mktemp("tiny_data")
    write_synthetic_dataset(root)
    return root


@pytest.fixture(scope="session")
def tiny_nomad_model(tmp_path_factory) -> Path:
    """A random NoMaD with the tiny configs' model (tests/helpers/tiny.py), saved as a model checkpoint (for --init)."""
    from tests.helpers.tiny import write_tiny_checkpoint

    return write_tiny_checkpoint(tmp_path_factory.mktemp("init") / "nomad", "nomad", seed=42)


@pytest.fixture(scope="session")
def nomad_ft_reference(tiny_data, tmp_path_factory) -> Path:
    """The work directory of an uninterrupted nomad_ft tiny run with `REFERENCE_SETS` (one device, in process)."""
    from tests.helpers.train_runs import (
        REFERENCE_SAVED,
        REFERENCE_SETS,
        checkpoint_steps,
        run_in_process,
        train_args,
    )

    workdir = tmp_path_factory.mktemp("reference") / "run"
    assert run_in_process(train_args("nomad_ft", workdir, tiny_data, *REFERENCE_SETS)) == 0
    assert checkpoint_steps(workdir) == list(REFERENCE_SAVED)
    return workdir

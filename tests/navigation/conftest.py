"""Tiny random model checkpoints (NoMaD and D-CLING) for fast policy, navigator and export tests."""

from __future__ import annotations

import pytest

from tests.helpers.tiny import write_tiny_checkpoint


@pytest.fixture(scope="session")
def tiny_nomad_checkpoint(tmp_path_factory):
    return write_tiny_checkpoint(tmp_path_factory.mktemp("tiny") / "nomad", "nomad")


@pytest.fixture(scope="session")
def tiny_dcling_checkpoint(tmp_path_factory):
    return write_tiny_checkpoint(tmp_path_factory.mktemp("tiny") / "dcling", "dcling", seed=1, extra={"max_depth_m": 5.0})

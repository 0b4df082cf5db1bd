"""A tiny NoMaD policy with random weights, shared by the offline and diversity tests; they all use the offline
benchmark's default batch size, so its sampler compiles once per session."""

import pytest

from dcling_jax.actions import NOMAD_ACTION_STATS
from dcling_jax.methods import get_method
from dcling_jax.navigation.policy import Policy
from tests.helpers.tiny import TINY, random_params


@pytest.fixture(scope="session")
def tiny_policy():
    return Policy(get_method("nomad"), TINY, random_params("nomad", seed=0), NOMAD_ACTION_STATS)

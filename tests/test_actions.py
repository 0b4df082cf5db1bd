"""Waypoint / delta / normalised-action conversions against the reference formulas and vectors."""

from pathlib import Path

import jax
import numpy as np
import pytest

from dcling_jax import actions

REF = np.load(Path(__file__).parent / "reference" / "nomad_vectors_seed0.npz")
LO, HI = np.array([-2.5, -4.0]), np.array([5.0, 4.0])


def _reference_get_action(naction):
    """The reference's get_action, transcribed in float64."""
    deltas = (naction.astype(np.float64) + 1) / 2 * (HI - LO) + LO
    return np.cumsum(deltas, axis=-2)


@pytest.mark.parametrize("run", ["gc", "ex"])
def test_get_action_matches_reference_waypoints(run):
    waypoints = actions.get_action(REF[f"{run}_final_naction"])
    np.testing.assert_allclose(np.asarray(waypoints), REF[f"{run}_waypoints"], atol=1e-4, rtol=0)
    np.testing.assert_allclose(
        np.asarray(waypoints), _reference_get_action(REF[f"{run}_final_naction"]), atol=1e-4, rtol=0
    )


@pytest.mark.parametrize("run", ["gc", "ex"])
def test_chosen_waypoint_in_metres(run):
    waypoints = actions.get_action(REF[f"{run}_final_naction"])
    chosen = actions.to_metres(waypoints[0, 2], actions.deployment_metres_per_unit(0.2, 4))
    np.testing.assert_allclose(np.asarray(chosen), REF[f"{run}_chosen_waypoint"], atol=1e-5, rtol=0)


def test_training_target_matches_reference():
    naction = actions.naction_from_waypoints(REF["loss_in_actions"])
    np.testing.assert_allclose(np.asarray(naction), REF["loss_naction"], atol=1e-6, rtol=0)
    deltas = np.diff(REF["loss_in_actions"].astype(np.float64), axis=-2, prepend=0.0)
    np.testing.assert_allclose(np.asarray(naction), 2 * (deltas - LO) / (HI - LO) - 1, atol=1e-6, rtol=0)


def test_round_trips_and_jit():
    rng = np.random.default_rng(0)
    waypoints = np.cumsum(rng.uniform(-1, 2, size=(3, 8, 2)), axis=-2)
    back = jax.jit(lambda w: actions.get_action(actions.naction_from_waypoints(w)))(waypoints)
    np.testing.assert_allclose(np.asarray(back), waypoints, atol=1e-5)
    metres = actions.to_metres(waypoints, 0.25)
    np.testing.assert_allclose(np.asarray(actions.from_metres(metres, 0.25)), waypoints, atol=1e-6)
    np.testing.assert_allclose(np.asarray(metres), waypoints * 0.25, atol=1e-6)


def test_bounds_map_to_unit_interval():
    np.testing.assert_allclose(np.asarray(actions.normalise(np.stack([LO, HI]))), [[-1, -1], [1, 1]])
    stats = actions.ActionStats.from_dict({"min": [-1, -2], "max": [1, 2]})
    assert stats.to_dict() == {"min": [-1.0, -2.0], "max": [1.0, 2.0]}
    np.testing.assert_allclose(np.asarray(actions.unnormalise([[0.5, -0.5]], stats)), [[0.5, -1.0]])


def test_stats_are_validated():
    with pytest.raises(ValueError, match="min < max"):
        actions.ActionStats(min=(1.0, 0.0), max=(0.0, 1.0))

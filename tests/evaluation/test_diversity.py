"""Sample diversity: spread and heading variance on constructed samples, sampling from one context, the plot."""

import jax
import numpy as np
import pytest

from dcling_jax.evaluation import diversity

pytestmark = pytest.mark.fast_compile  # plumbing, not numerics: XLA optimisation off (tests/helpers/compile_mode.py)

LINE = np.stack([0.25 * np.arange(1, 9), np.zeros(8)], axis=-1)  # (8, 2) metres along x


def test_identical_samples_have_no_spread():
    out = diversity.spread(np.repeat(LINE[None], 5, axis=0))
    assert out == {"spread_m": pytest.approx(0.0, abs=1e-12), "heading_variance_rad2": pytest.approx(0.0, abs=1e-12)}


def test_spread_is_the_rms_distance_to_the_mean_waypoint():
    # Half the samples 0.3 m to the left, half 0.3 m to the right of the line: every waypoint's RMS radius is 0.3 m.
    offsets = np.array([0.3, -0.3, 0.3, -0.3])
    samples = LINE[None] + np.stack([np.zeros(4), offsets], axis=-1)[:, None]
    assert diversity.spread(samples)["spread_m"] == pytest.approx(0.3, abs=1e-9)
    # Only the last waypoint spread (by 0.8 m): the mean over 8 waypoints is 0.1 m.
    last_only = np.repeat(LINE[None], 2, axis=0)
    last_only[0, -1, 1], last_only[1, -1, 1] = 0.8, -0.8
    assert diversity.spread(last_only)["spread_m"] == pytest.approx(0.1, abs=1e-9)


def test_heading_variance_about_the_circular_mean():
    def fan(angles):
        return np.stack([np.stack([np.cos(a), np.sin(a)], axis=-1) * np.arange(1, 9)[:, None] for a in angles])

    assert diversity.spread(fan([0.2, -0.2]))["heading_variance_rad2"] == pytest.approx(0.04, abs=1e-9)
    # Headings either side of straight backwards: deviations of 0.1 rad after wrapping, not about pi.
    assert diversity.spread(fan([np.pi - 0.1, -np.pi + 0.1]))["heading_variance_rad2"] == pytest.approx(0.01, abs=1e-9)


def test_spread_needs_at_least_two_paths():
    with pytest.raises(ValueError, match="N >= 2"):
        diversity.spread(LINE[None])


def test_samples_of_one_context_differ_and_are_reproducible(tiny_policy):
    rng = np.random.default_rng(0)
    obs = rng.integers(0, 255, (4, 32, 32, 3), dtype=np.uint8)
    goal = rng.integers(0, 255, (32, 32, 3), dtype=np.uint8)
    key = jax.random.key(2)
    samples = diversity.sample_trajectories(tiny_policy, obs, goal, None, key, metres_per_unit=0.15)
    assert samples.shape == (20, 8, 2)
    np.testing.assert_array_equal(samples, diversity.sample_trajectories(tiny_policy, obs, goal, None, key, 0.15))
    assert diversity.spread(samples)["spread_m"] > 0


def test_overlay_plot_is_written(tmp_path):
    rng = np.random.default_rng(0)
    samples = {"a": LINE + 0.1 * rng.standard_normal((20, 8, 2)), "b": LINE + 0.3 * rng.standard_normal((20, 8, 2))}
    path = diversity.plot_overlay(tmp_path / "fig" / "diversity.png", samples, LINE, {"a": "model A"}, "test")
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and path.stat().st_size > 5000

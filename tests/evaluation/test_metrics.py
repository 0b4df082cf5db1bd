"""ADE, FDE, DTW and nDTW on hand-worked paths (metres, start point excluded)."""

import itertools

import jax
import numpy as np
import pytest

from dcling_jax.evaluation import metrics

# Eight waypoints 0.5 m apart along x (the origin is not part of the path).
LINE = np.stack([0.5 * np.arange(1, 9), np.zeros(8)], axis=-1)


def brute_force_dtw(p, r):
    """Textbook O(NM) DTW in float64 with an explicit table, to cross-check the scan."""
    cost = np.linalg.norm(p[:, None] - r[None], axis=-1)
    table = np.full((len(p) + 1, len(r) + 1), np.inf)
    table[0, 0] = 0.0
    for i, j in itertools.product(range(1, len(p) + 1), range(1, len(r) + 1)):
        table[i, j] = cost[i - 1, j - 1] + min(table[i - 1, j], table[i, j - 1], table[i - 1, j - 1])
    return table[-1, -1]


def test_identical_paths_score_perfectly():
    out = metrics.trajectory_metrics(LINE, LINE, ndtw_threshold_m=1.0)
    assert {k: float(v) for k, v in out.items()} == {"ade": 0.0, "fde": 0.0, "dtw": 0.0, "ndtw": 1.0}


def test_path_shifted_by_one_step():
    # Forced pairs (p1, r1) and (p8, r8) cost 0.5 m each; p2..p8 align with r1..r7 at zero cost: DTW 1.0 m.
    shifted = LINE + np.array([0.5, 0.0])
    assert float(metrics.dtw_distance(shifted, LINE)) == pytest.approx(1.0, abs=1e-6)
    assert float(metrics.dtw(shifted, LINE)) == pytest.approx(1.0 / 8, abs=1e-6)
    assert float(metrics.ndtw(shifted, LINE, threshold_m=0.5)) == pytest.approx(np.exp(-0.25), abs=1e-6)
    assert float(metrics.ade(shifted, LINE)) == pytest.approx(0.5, abs=1e-6)
    assert float(metrics.fde(shifted, LINE)) == pytest.approx(0.5, abs=1e-6)


def test_path_against_its_reverse():
    # Cost of pairing p_i with r_j = p_{9-j} is 0.5 |i + j - 9|; the diagonal alignment is optimal:
    # 0.5 * (7 + 5 + 3 + 1 + 1 + 3 + 5 + 7) = 16 m, i.e. 2 m per reference point.
    reverse = LINE[::-1]
    assert float(metrics.dtw_distance(LINE, reverse)) == pytest.approx(16.0, abs=1e-5)
    assert float(metrics.dtw(LINE, reverse)) == pytest.approx(2.0, abs=1e-6)
    assert float(metrics.ade(LINE, reverse)) == pytest.approx(0.5 * 32 / 8, abs=1e-6)
    assert float(metrics.fde(LINE, reverse)) == pytest.approx(3.5, abs=1e-6)


def test_dtw_ignores_time_offsets_that_ade_punishes():
    # The same geometric path traversed with a pause (waypoint repeated): ADE sees the lag, DTW does not.
    lagged = np.concatenate([LINE[:1], LINE[:-1]])
    assert float(metrics.dtw_distance(lagged, LINE)) == pytest.approx(0.5, abs=1e-6)
    assert float(metrics.ade(lagged, LINE)) == pytest.approx(0.5 * 7 / 8, abs=1e-6)


def test_ade_and_fde_on_constructed_errors():
    offset = LINE + np.array([0.3, 0.4])
    assert float(metrics.ade(offset, LINE)) == pytest.approx(0.5, abs=1e-6)
    assert float(metrics.fde(offset, LINE)) == pytest.approx(0.5, abs=1e-6)
    last_off = LINE.copy()
    last_off[-1] += np.array([0.0, 1.6])
    assert float(metrics.ade(last_off, LINE)) == pytest.approx(0.2, abs=1e-6)
    assert float(metrics.fde(last_off, LINE)) == pytest.approx(1.6, abs=1e-6)


def test_dtw_matches_brute_force_batched_and_jitted():
    rng = np.random.default_rng(0)
    pred = rng.normal(size=(3, 5, 8, 2))
    ref = rng.normal(size=(3, 5, 6, 2))
    ours = np.asarray(jax.jit(metrics.dtw_distance)(pred, ref))
    expected = np.array([[brute_force_dtw(pred[a, b], ref[a, b]) for b in range(5)] for a in range(3)])
    assert ours.shape == (3, 5)
    np.testing.assert_allclose(ours, expected, rtol=1e-5)
    np.testing.assert_allclose(np.asarray(metrics.dtw(pred, ref)), expected / 6, rtol=1e-5)


def test_min_over_samples_takes_each_metrics_own_best_sample():
    # Sample 0: small error everywhere but at the end; sample 1: exact at the end only; sample 2: far off.
    close_but_bad_end = LINE + np.array([0.0, 0.1])
    close_but_bad_end[-1] += np.array([0.0, 0.9])
    exact_end = LINE + np.array([0.0, 0.8])
    exact_end[-1] = LINE[-1]
    samples = np.stack([close_but_bad_end, exact_end, LINE + 5.0])
    per_ade = np.asarray(metrics.ade(samples, LINE[None]))
    per_fde = np.asarray(metrics.fde(samples, LINE[None]))
    assert np.argmin(per_ade) == 0 and np.argmin(per_fde) == 1
    best = metrics.best_of_samples_metrics(samples[None], LINE[None], ndtw_threshold_m=1.0)
    assert float(best["min_ade"][0]) == pytest.approx(per_ade[0], abs=1e-6)
    assert float(best["min_fde"][0]) == pytest.approx(0.0, abs=1e-6)
    per_dtw = np.asarray(metrics.dtw(samples, LINE[None]))
    assert float(best["min_dtw"][0]) == pytest.approx(per_dtw.min(), abs=1e-6)
    assert float(best["max_ndtw"][0]) == pytest.approx(np.exp(-per_dtw.min()), abs=1e-6)
    assert float(metrics.min_ade(samples, LINE)) == pytest.approx(per_ade[0], abs=1e-6)


def test_rejects_non_planar_paths():
    with pytest.raises(ValueError, match=r"\(\.\.\., L, 2\)"):
        metrics.ade(np.zeros((8, 3)), np.zeros((8, 3)))

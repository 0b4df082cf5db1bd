"""Trajectory metrics: ADE, FDE, DTW and nDTW, with min-over-samples variants.

Conventions, the same for every metric here and everywhere they are reported:
- Units are metres. Convert waypoints from spacing units first (`dcling_jax.actions.to_metres`).
- A path is the L predicted (or label) waypoints, shape (..., L, 2), L = 8 for NoMaD. The start point (the origin
  of the robot frame) is NOT part of the path: the 8 predicted waypoints are compared with the 8 label waypoints.
- ADE: mean over the L waypoints of the Euclidean error; FDE: the Euclidean error at the last waypoint.
- DTW: exact dynamic time warping between the predicted path P and the reference (label) path R with Euclidean
  point cost, reported normalised as DTW(P, R) / |R| (metres per reference point; lower is better).
- nDTW = exp(-DTW(P, R) / (|R| * d_th)) (Ilharco et al. 2019), with the threshold d_th in metres; in (0, 1],
  higher is better.
- min-over-samples: predictions (..., S, L, 2) against one label (..., L, 2); each metric takes its own best
  sample (minADE and minFDE may come from different samples; min_ndtw is the nDTW of the min-DTW sample).

Every function is batched over leading axes, accepts numpy or jax arrays, is jittable, and returns jax arrays.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax import lax
from jax.typing import ArrayLike


def _paths(pred: ArrayLike, ref: ArrayLike) -> tuple[jax.Array, jax.Array]:
    pred, ref = jnp.asarray(pred, jnp.float32), jnp.asarray(ref, jnp.float32)
    if pred.shape[-1] != 2 or ref.shape[-1] != 2 or pred.ndim < 2 or ref.ndim < 2:
        raise ValueError(f"paths must have shape (..., L, 2), got {pred.shape} and {ref.shape}")
    return pred, ref


def ade(pred: ArrayLike, ref: ArrayLike) -> jax.Array:
    """Average displacement error (m): pred, ref (..., L, 2) -> (...)."""
    pred, ref = _paths(pred, ref)
    return jnp.mean(jnp.linalg.norm(pred - ref, axis=-1), axis=-1)


def fde(pred: ArrayLike, ref: ArrayLike) -> jax.Array:
    """Final displacement error (m): pred, ref (..., L, 2) -> (...)."""
    pred, ref = _paths(pred, ref)
    return jnp.linalg.norm(pred[..., -1, :] - ref[..., -1, :], axis=-1)


def dtw_distance(pred: ArrayLike, ref: ArrayLike) -> jax.Array:
    """Unnormalised DTW (m): the least total Euclidean cost of a monotone alignment of pred (..., N, 2) with
    ref (..., M, 2) that pairs first with first and last with last. Returns (...)."""
    pred, ref = _paths(pred, ref)
    cost = jnp.linalg.norm(pred[..., :, None, :] - ref[..., None, :, :], axis=-1)  # (..., N, M)
    rows = jnp.moveaxis(cost, -2, 0)  # (N, ..., M)

    def next_row(prev, row_cost):
        # D[i, 0] = C[i, 0] + D[i-1, 0]; D[i, j] = C[i, j] + min(D[i-1, j-1], D[i-1, j], D[i, j-1]).
        first = row_cost[..., 0] + prev[..., 0]

        def next_cell(left, inputs):
            cell_cost, up, diag = inputs
            value = cell_cost + jnp.minimum(jnp.minimum(up, diag), left)
            return value, value

        columns = (jnp.moveaxis(a, -1, 0) for a in (row_cost[..., 1:], prev[..., 1:], prev[..., :-1]))
        _, rest = lax.scan(next_cell, first, tuple(columns))
        return jnp.concatenate([first[..., None], jnp.moveaxis(rest, 0, -1)], axis=-1), None

    last, _ = lax.scan(next_row, jnp.cumsum(rows[0], axis=-1), rows[1:])
    return last[..., -1]


def dtw(pred: ArrayLike, ref: ArrayLike) -> jax.Array:
    """DTW normalised by the number of reference points (m per point): pred, ref (..., L, 2) -> (...)."""
    return dtw_distance(pred, ref) / jnp.shape(ref)[-2]


def ndtw(pred: ArrayLike, ref: ArrayLike, threshold_m: float) -> jax.Array:
    """Normalised DTW exp(-DTW / (|R| * threshold_m)), in (0, 1]: pred, ref (..., L, 2) -> (...)."""
    return jnp.exp(-dtw(pred, ref) / threshold_m)


def _per_sample(metric, samples: ArrayLike, ref: ArrayLike) -> jax.Array:
    """Metric of every sample (..., S, L, 2) against ref (..., L, 2) -> (..., S)."""
    return metric(samples, jnp.expand_dims(jnp.asarray(ref), -3))


def min_ade(samples: ArrayLike, ref: ArrayLike) -> jax.Array:
    """Best ADE over samples (m): samples (..., S, L, 2), ref (..., L, 2) -> (...)."""
    return jnp.min(_per_sample(ade, samples, ref), axis=-1)


def min_fde(samples: ArrayLike, ref: ArrayLike) -> jax.Array:
    """Best FDE over samples (m): samples (..., S, L, 2), ref (..., L, 2) -> (...)."""
    return jnp.min(_per_sample(fde, samples, ref), axis=-1)


def min_dtw(samples: ArrayLike, ref: ArrayLike) -> jax.Array:
    """Best normalised DTW over samples (m per point): samples (..., S, L, 2), ref (..., L, 2) -> (...)."""
    return jnp.min(_per_sample(dtw, samples, ref), axis=-1)


def max_ndtw(samples: ArrayLike, ref: ArrayLike, threshold_m: float) -> jax.Array:
    """Best nDTW over samples (that of the min-DTW sample): samples (..., S, L, 2), ref (..., L, 2) -> (...)."""
    return jnp.exp(-min_dtw(samples, ref) / threshold_m)


def trajectory_metrics(pred: ArrayLike, ref: ArrayLike, ndtw_threshold_m: float) -> dict[str, jax.Array]:
    """All four metrics of pred (..., L, 2) against ref (..., L, 2), each (...): keys ade, fde, dtw, ndtw."""
    return {
        "ade": ade(pred, ref),
        "fde": fde(pred, ref),
        "dtw": dtw(pred, ref),
        "ndtw": ndtw(pred, ref, ndtw_threshold_m),
    }


def best_of_samples_metrics(samples: ArrayLike, ref: ArrayLike, ndtw_threshold_m: float) -> dict[str, jax.Array]:
    """Min-over-samples metrics of samples (..., S, L, 2) against ref (..., L, 2), each (...): keys min_ade,
    min_fde, min_dtw, max_ndtw."""
    return {
        "min_ade": min_ade(samples, ref),
        "min_fde": min_fde(samples, ref),
        "min_dtw": min_dtw(samples, ref),
        "max_ndtw": max_ndtw(samples, ref, ndtw_threshold_m),
    }

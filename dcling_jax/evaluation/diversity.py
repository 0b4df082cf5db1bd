"""Sample diversity: N trajectories sampled for one shared observation and goal, per model, and their spread.

For one observation window, start (the robot frame's origin) and goal image, each model samples N = 20
trajectories of 8 waypoints (metres, robot frame: x forward, y left; origin not in the path). Two numbers per
model describe how far the samples disagree:
- spread_m: the mean over the 8 waypoints of the RMS distance of the N samples to their mean waypoint
  (sqrt of the trace of the per-waypoint covariance), metres;
- heading_variance_rad2: the variance, in rad^2, of each sample's heading (the direction from the origin to its
  last waypoint) about their circular mean, every deviation wrapped to [-pi, pi).
`plot_overlay` draws every model's samples over the label in one top-view panel per model, on shared axes
(the paper's figure comparing NoMaD before and after fine-tuning).

The N samples come from `offline.predict_waypoints` on the observation repeated N times (one sample each),
which is the same distribution as N samples of one context and reuses the offline benchmark's compiled
sampler when N equals its batch size.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import jax
import numpy as np

from dcling_jax.evaluation.offline import predict_waypoints

DEFAULT_SAMPLES = 20


def sample_trajectories(policy, obs_frames: np.ndarray, goal_image: np.ndarray, obs_depth: np.ndarray | None,
                        key: jax.Array, metres_per_unit: float, num_samples: int = DEFAULT_SAMPLES) -> np.ndarray:
    """float32 (num_samples, 8, 2) metres: samples of one observation (T, H, W, 3) uint8 toward one goal
    (H, W, 3) uint8; obs_depth (T, H, W) in [0, 1] for policies that read depth."""
    def tile(a):
        return None if a is None else np.repeat(np.asarray(a)[None], num_samples, axis=0)

    waypoints = predict_waypoints(policy, tile(obs_frames), tile(goal_image), tile(obs_depth), key,
                                  num_samples=1, batch_size=num_samples)
    return waypoints[:, 0] * np.float32(metres_per_unit)


def spread(samples_m: np.ndarray) -> dict[str, float]:
    """{spread_m, heading_variance_rad2} of samples (N, L, 2) in metres (module docstring)."""
    samples_m = np.asarray(samples_m, np.float64)
    if samples_m.ndim != 3 or samples_m.shape[-1] != 2 or len(samples_m) < 2:
        raise ValueError(f"samples must be (N >= 2, L, 2), got shape {samples_m.shape}")
    deviation = samples_m - samples_m.mean(axis=0, keepdims=True)
    rms = np.sqrt(np.mean(np.sum(deviation**2, axis=-1), axis=0))  # (L,)
    heading = np.arctan2(samples_m[:, -1, 1], samples_m[:, -1, 0])
    mean_heading = np.angle(np.mean(np.exp(1j * heading)))
    wrapped = (heading - mean_heading + np.pi) % (2 * np.pi) - np.pi
    return {"spread_m": float(np.mean(rms)), "heading_variance_rad2": float(np.mean(wrapped**2))}


def plot_overlay(path: str | Path, samples_m: Mapping[str, np.ndarray], label_m: np.ndarray | None = None,
                 titles: Mapping[str, str] | None = None, suptitle: str = "") -> Path:
    """A PNG with one top-view panel per model (x forward up, y left to the left): its samples (N, L, 2) metres,
    the label (L, 2) and the start, all panels on the same axes."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    titles = titles or {}
    names = list(samples_m)
    points = np.concatenate([np.asarray(s).reshape(-1, 2) for s in samples_m.values()] + ([np.asarray(label_m)] if label_m is not None else []) + [np.zeros((1, 2))])
    lo, hi = points.min(axis=0) - 0.2, points.max(axis=0) + 0.2
    fig, axes = plt.subplots(1, len(names), figsize=(2.6 * len(names), 3.2), squeeze=False)
    for ax, name in zip(axes[0], names):
        for sample in np.asarray(samples_m[name]):
            ax.plot(-sample[:, 1], sample[:, 0], "-", color="tab:blue", alpha=0.35, lw=1)
        if label_m is not None:
            ax.plot(-label_m[:, 1], label_m[:, 0], "k.-", lw=1.5, label="ground truth")
        ax.plot([0], [0], "ko", ms=4)
        stats = spread(samples_m[name])
        ax.set_title(f"{titles.get(name, name)}\nspread {stats['spread_m']:.2f} m, "
                     f"heading var {stats['heading_variance_rad2']:.3f}", fontsize=8)
        ax.set_xlim(-hi[1], -lo[1])
        ax.set_ylim(lo[0], hi[0])
        ax.set_aspect("equal")
        ax.tick_params(labelsize=6)
        ax.set_xlabel("-y (m)", fontsize=7)
    axes[0, 0].set_ylabel("x forward (m)", fontsize=7)
    if label_m is not None:
        axes[0, 0].legend(fontsize=6, loc="lower right")
    if suptitle:
        fig.suptitle(suptitle, fontsize=9)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path

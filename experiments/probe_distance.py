"""Can the temporal distance to the goal be read from these frames, and does a model's context carry it?

    python experiments/probe_distance.py --data DATA.yaml [--model CKPT] [--train-samples 6000] [--test-samples 1000]

DATA.yaml is what `dcling eval offline --data` takes (a training config's `datasets:`, or a data_config.yaml
that `dcling sim generate` wrote); each dataset needs a train and a test split. Per dataset, the test-split mean
squared error (frames^2) of the distance label against:
- `constant`: the best constant, the train labels' mean (the bar a distance head has to clear);
- `ridge_pixels`: a ridge regression on 8x8-pooled |current - goal|, current and goal frames (grey), fitted on the
  train split: whether the frames carry the distance at all, with no learning beyond a linear map;
- with `--model` (a model checkpoint or a training work directory): `head`, the model's own distance head with the
  goal visible, and `ridge_context`, a ridge regression on the model's context (the observation-goal encoding the
  head and the diffusion decoder read): whether the context carries the goal even where the head does not use it.

The ridge penalty is chosen on the last fifth of the train samples, then refitted on all of them. Samples are
drawn as training draws them (`data.loader`, seeded), at the model's image size and context (or the small preset's
without `--model`). Prints a Markdown table; `--out` also writes it as JSON. Issue 13's measurements of why the
small model's distance head predicts the label mean were taken with this probe (BENCHMARKS.md).
"""

from __future__ import annotations

import argparse
import functools
import json
import sys
from pathlib import Path

import numpy as np

PENALTIES = (1e-2, 1e-1, 1.0, 10.0, 100.0, 1000.0)
POOL = 8  # pooled frame side


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--data", type=Path, required=True, help="a YAML with `datasets:` or a data_config.yaml")
    p.add_argument("--model", type=Path, help="a model checkpoint or training work directory to probe")
    p.add_argument("--train-samples", type=int, default=6000, help="per dataset (default 6000)")
    p.add_argument("--test-samples", type=int, default=1000, help="per dataset (default 1000)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=Path, help="also write the results as JSON")
    return p.parse_args(argv)


def ridge_fit(x: np.ndarray, y: np.ndarray, penalty: float) -> np.ndarray:
    """Weights (D + 1,) of a ridge regression of y on standardised x plus an intercept (not penalised)."""
    mean, std = x.mean(0), x.std(0) + 1e-6
    z = np.concatenate([(x - mean) / std, np.ones((len(x), 1))], axis=1)
    reg = penalty * np.eye(z.shape[1])
    reg[-1, -1] = 0.0
    w = np.linalg.solve(z.T @ z + reg, z.T @ y)
    return np.concatenate([w[:-1] / std, [w[-1] - (w[:-1] / std) @ mean]])


def ridge_predict(w: np.ndarray, x: np.ndarray) -> np.ndarray:
    return x @ w[:-1] + w[-1]


def ridge_mse(x_train, y_train, x_test, y_test) -> float:
    """Test MSE of a ridge regression whose penalty is picked on the last fifth of the train samples."""
    cut = len(x_train) * 4 // 5
    errors = {p: np.mean((ridge_predict(ridge_fit(x_train[:cut], y_train[:cut], p), x_train[cut:]) - y_train[cut:]) ** 2)
              for p in PENALTIES}
    w = ridge_fit(x_train, y_train, min(errors, key=errors.get))
    return float(np.mean((ridge_predict(w, x_test) - y_test) ** 2))


def pixel_features(obs_frames: np.ndarray, goal_image: np.ndarray) -> np.ndarray:
    """(N, T, H, W, 3) and (N, H, W, 3) uint8 -> (N, 3 * POOL * POOL): pooled grey |current - goal|, current, goal."""
    def pooled(frames):
        grey = frames.astype(np.float32).mean(-1) / 255.0
        n, h, w = grey.shape
        grey = grey[:, : h // POOL * POOL, : w // POOL * POOL]
        return grey.reshape(n, POOL, h // POOL, POOL, w // POOL).mean((2, 4)).reshape(n, -1)

    current, goal = pooled(obs_frames[:, -1]), pooled(goal_image)
    return np.concatenate([np.abs(current - goal), current, goal], axis=1)


def draw(spec, split: str, count: int, seed: int, sample_args: dict) -> dict:
    """`count` samples of one split, as training draws them, as numpy arrays."""
    from dcling_jax.data.loader import make_loader

    loader = make_loader([spec], split, min(count, 64), seed, drop_remainder=False, **sample_args)
    batches, total = [], 0
    for batch in loader:
        batches.append(batch)
        total += len(batch["distance"])
        if total >= count:
            break
    return {k: np.concatenate([b[k] for b in batches])[:count] for k in batches[0]}


@functools.cache
def _encoder(method, config):
    import jax
    import jax.numpy as jnp

    from dcling_jax import sampler

    return jax.jit(lambda params, obs, goal, depth: sampler.encode(
        method, config, params, obs, goal, jnp.zeros(len(goal), jnp.int32), depth))


def model_outputs(policy, samples: dict, batch_size: int = 64) -> tuple[np.ndarray, np.ndarray]:
    """(context flattened (N, D), predicted distance (N,)) with every goal visible, in batches of `batch_size`
    (the last one padded, so one compilation serves)."""
    import jax

    encode = _encoder(policy.method, policy.config)
    n = len(samples["distance"])
    contexts, distances = [], []
    for start in range(0, n, batch_size):
        rows, keep = np.minimum(np.arange(start, start + batch_size), n - 1), min(batch_size, n - start)
        depth = samples["obs_depth"][rows] if policy.needs_depth else None
        context, distance = encode(policy.params, samples["obs_frames"][rows], samples["goal_image"][rows], depth)
        leaves = [np.asarray(leaf).reshape(batch_size, -1) for leaf in jax.tree.leaves(context)]
        contexts.append(np.concatenate(leaves, axis=1)[:keep])
        distances.append(np.asarray(distance)[:keep])
    return np.concatenate(contexts), np.concatenate(distances)


def probe(spec, args, policy=None) -> dict:
    from dcling_jax.models.config import MODEL_PRESETS

    config = policy.config if policy is not None else MODEL_PRESETS["small"]
    sample_args = {"context_size": config.context_size, "len_traj_pred": config.len_traj_pred,
                   "image_size": tuple(config.image_size), "with_depth": policy is not None and policy.needs_depth}
    if policy is not None:
        sample_args["max_depth_m"] = policy.max_depth_m
    train = draw(spec, "train", args.train_samples, args.seed, sample_args)
    test = draw(spec, "test", args.test_samples, args.seed + 1, sample_args)
    y_train, y_test = train["distance"].astype(np.float64), test["distance"].astype(np.float64)
    row = {
        "train_samples": len(y_train), "test_samples": len(y_test),
        "constant": float(np.mean((y_test - y_train.mean()) ** 2)),
        "ridge_pixels": ridge_mse(pixel_features(train["obs_frames"], train["goal_image"]), y_train,
                                  pixel_features(test["obs_frames"], test["goal_image"]), y_test),
    }
    if policy is not None:
        context_train, _ = model_outputs(policy, train)
        context_test, head = model_outputs(policy, test)
        row["head"] = float(np.mean((head - y_test) ** 2))
        row["ridge_context"] = ridge_mse(context_train, y_train, context_test, y_test)
    return row


def format_table(results: dict) -> str:
    columns = [c for c in ("constant", "ridge_pixels", "head", "ridge_context") if c in next(iter(results.values()))]
    lines = ["| dataset | " + " | ".join(columns) + " |", "|---|" + "---|" * len(columns)]
    for name, row in results.items():
        cells = [f"{row[c]:.2f}" if c == "constant" else f"{row[c]:.2f} ({100 * (1 - row[c] / row['constant']):.0f} % below)"
                 for c in columns]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines + ["", "Test MSE of the distance label (frames^2); in brackets how far below the constant (negative: above)."])


def main(argv=None) -> int:
    args = parse_args(argv)
    from dcling_jax.evaluation.offline import benchmark_specs

    policy = None
    if args.model:
        from dcling_jax.navigation.policy import Policy

        policy = Policy.from_checkpoint(args.model)
    specs = benchmark_specs(args.data)
    missing = [s.name for s in specs if s.train is None]
    if missing:
        raise SystemExit(f"{args.data}: datasets {missing} have no train split to fit the probes on")
    results = {spec.name: probe(spec, args, policy) for spec in specs}
    print(format_table(results))
    if args.out:
        args.out.write_text(json.dumps(results, indent=2))
    return 0


if __name__ == "__main__":
    from dcling_jax.host_memory import configure_process

    configure_process()  # as the `dcling` command does
    sys.exit(main())

"""Policy inference latency: the deployment calls of the public NoMaD navigate loop, full-size NoMaD, float32.

    python experiments/bench_inference.py [--checkpoint CKPT_DIR] [--calls 20]

(a) `single`: one observation (4 frames) + one goal, 8 samples, 10 denoising steps, distance head included
    (`Policy.sample`, one compiled call).
(b) `topomap`: one navigation tick against a 10-node topomap window (`Navigator.step`: encode the 10 goals and
    predict their distances, choose the subgoal, sample 8 trajectories for it; two compiled calls).
Without --checkpoint the weights are random (timing does not depend on them). Frames are uint8 at 96 x 96.
The first call (tracing + XLA compilation) is reported as `compile_s`; then the median, min and max wall time
of `--calls` calls, and the median process CPU time per call (on a shared machine wall time also measures
the neighbours). One JSON line per measurement. Targets on a 2-core CPU: (a) <= 90 ms, (b) <= 230 ms
(the public PyTorch code, same run: `experiments/bench_public.py`).
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

import jax
import numpy as np

from dcling_jax.actions import NOMAD_ACTION_STATS
from dcling_jax.methods import get_method
from dcling_jax.models.config import NomadConfig
from dcling_jax.navigation.policy import Policy
from dcling_jax.navigation.topomap import Navigator


def random_policy(config: NomadConfig) -> Policy:
    """NoMaD with random weights (`Method.random_params`: drawn into the parameter shapes without compiling)."""
    method = get_method("nomad")
    return Policy(method, config, method.random_params(config, seed=0), NOMAD_ACTION_STATS)


def measure(name: str, call, calls: int) -> dict:
    start = time.perf_counter()
    call()
    compile_s = time.perf_counter() - start
    call()
    walls, cpus = [], []
    for _ in range(calls):
        w, c = time.perf_counter(), time.process_time()
        call()
        walls.append(time.perf_counter() - w)
        cpus.append(time.process_time() - c)
    return {
        "bench": name,
        "backend": jax.default_backend(),
        "compile_s": round(compile_s, 2),
        "median_ms": round(1e3 * statistics.median(walls), 1),
        "min_ms": round(1e3 * min(walls), 1),
        "max_ms": round(1e3 * max(walls), 1),
        "cpu_ms_per_call": round(1e3 * statistics.median(cpus), 1),
        "calls": calls,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--checkpoint", default=None, help="a model checkpoint (default: random full-size NoMaD)")
    parser.add_argument("--calls", type=int, default=20)
    parser.add_argument("--only", choices=("single", "topomap"), default=None)
    args = parser.parse_args()

    policy = Policy.from_checkpoint(args.checkpoint) if args.checkpoint else random_policy(NomadConfig())
    w, h = policy.config.image_size
    rng = np.random.default_rng(0)
    obs = rng.integers(0, 256, (policy.config.num_obs_frames, h, w, 3), dtype=np.uint8)
    topomap = rng.integers(0, 256, (20, h, w, 3), dtype=np.uint8)
    key = jax.random.key(0)

    if args.only in (None, "single"):
        def single():
            waypoints, distances = policy.sample(obs, topomap[:1], np.zeros(1, np.int32), 8, key)
            np.asarray(waypoints), np.asarray(distances)

        print(json.dumps(measure("single", single, args.calls)))
    if args.only in (None, "topomap"):
        navigator = Navigator(policy, topomap, num_samples=8)

        def tick():
            navigator.closest_node = 8  # window 4..13: 10 nodes
            navigator.step(obs)

        print(json.dumps(measure("topomap", tick, args.calls)))


if __name__ == "__main__":
    from dcling_jax.host_memory import configure_process

    configure_process()  # as the `dcling` command does
    main()

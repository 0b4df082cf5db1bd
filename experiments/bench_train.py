"""Train-step cost per method: compile time, median step time after warm-up, and peak memory.

Each method runs in its own child process, so that its peak resident set size (`resource.getrusage`
`ru_maxrss`, the process's high-water mark; it includes XLA's compile-time memory) is its own. Parameters are
random draws in the shapes of `jax.eval_shape(model.init)` (the values do not change the cost, and drawing them
needs no compilation); the batch is random uint8 images, depth in [0, 1], waypoints and labels. The optimiser is
AdamW at a constant learning rate. Times are wall-clock seconds on whatever devices JAX uses (here, the CPU);
compile time is `compile_train_step` (the train step's two programs, lowered and compiled); flops are XLA's cost
analysis of the two.

    python experiments/bench_train.py [--methods nomad_ft nomad_ef dcling] [--batch 32] [--steps 3]
        [--warmup 1] [--width-mult 1.0] [--image-size 96]

Per step it also reports the minor page faults and the kernel's CPU time (medians; `resource.getrusage`): what
the host allocator costs (`DCLING_REUSE_MEMORY=on` for `dcling_jax.host_memory`'s settings).

Prints one row per method and the ratios of step time and memory to `nomad_ft` (the issue's target for
D-CLING: at most 1.4x `nomad_ft`'s step time).
"""

from __future__ import annotations

import argparse
import json
import resource
import statistics
import subprocess
import sys
import time

import numpy as np

METHODS = ("nomad_ft", "nomad_ef", "dcling")


def bench_one(name: str, batch: int, steps: int, warmup: int, width_mult: float, image_size: int) -> dict:
    """Compile and time one method's train step in this process; returns the row as a dict."""
    import jax

    from dcling_jax.actions import NOMAD_ACTION_STATS
    from dcling_jax.data.synthetic import random_batch
    from dcling_jax.diffusion import ddpm_schedule
    from dcling_jax.methods import get_method
    from dcling_jax.models.config import NomadConfig
    from dcling_jax.training.loss import LossConfig
    from dcling_jax.training.optim import adamw
    from dcling_jax.training.state import TrainState
    from dcling_jax.training.steps import make_steps

    config = NomadConfig(width_mult=width_mult, depth_mult=width_mult, image_size=(image_size, image_size))
    method = get_method(name)
    frozen, trainable = method.split(method.random_params(config, seed=0))
    n_train, n_frozen = method.log_parameter_counts(frozen, trainable)
    tx = adamw(1e-4)
    steps_fn = make_steps(method, config, tx, ddpm_schedule(config.num_diffusion_iters), NOMAD_ACTION_STATS, LossConfig())
    frozen = jax.device_put(frozen)
    state = TrainState.create(trainable, tx, seed=0)
    data = jax.device_put(random_batch(config, batch, seed=1))

    start = time.perf_counter()
    programs = steps_fn.compile_train_step(frozen, state, data)
    compile_s = time.perf_counter() - start
    costs = [program.cost_analysis() for program in programs]
    flops = sum(float((cost[0] if isinstance(cost, list) else cost).get("flops", float("nan"))) for cost in costs)

    times, faults, system_s = [], [], []
    for _ in range(warmup + steps):
        before, start = resource.getrusage(resource.RUSAGE_SELF), time.perf_counter()
        state, metrics = steps_fn.train_step(frozen, state, data)
        jax.block_until_ready(metrics)
        times.append(time.perf_counter() - start)
        after = resource.getrusage(resource.RUSAGE_SELF)
        faults.append(after.ru_minflt - before.ru_minflt)
        system_s.append(after.ru_stime - before.ru_stime)
    if not np.isfinite(float(metrics["loss"])):
        raise RuntimeError(f"{name}: the benchmark's loss is not finite ({float(metrics['loss'])})")
    peak_kib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return {
        "method": name,
        "trainable": n_train,
        "frozen": n_frozen,
        "compile_s": compile_s,
        "flops": flops,
        "step_s": statistics.median(times[warmup:]),
        "step_times_s": times,
        "page_faults": statistics.median(faults[warmup:]),
        "system_s": statistics.median(system_s[warmup:]),
        "peak_rss_gib": peak_kib / 2**20,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--methods", nargs="+", default=list(METHODS))
    parser.add_argument("--batch", type=int, default=32)
    parser.add_argument("--steps", type=int, default=3, help="timed steps after the warm-up")
    parser.add_argument("--warmup", type=int, default=1, help="untimed steps after compilation")
    parser.add_argument("--width-mult", type=float, default=1.0, help="EfficientNet width and depth multiplier")
    parser.add_argument("--image-size", type=int, default=96)
    parser.add_argument("--one", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.steps < 1:
        parser.error("--steps must be at least 1")

    if args.one:
        row = bench_one(args.one, args.batch, args.steps, args.warmup, args.width_mult, args.image_size)
        print(json.dumps(row))
        return

    rows = []
    for name in args.methods:
        cmd = [sys.executable, __file__, "--one", name, "--batch", str(args.batch), "--steps", str(args.steps),
               "--warmup", str(args.warmup), "--width-mult", str(args.width_mult), "--image-size", str(args.image_size)]
        print(f"{name}: compiling and timing ...", flush=True)
        out = subprocess.run(cmd, check=True, capture_output=True, text=True).stdout
        rows.append(json.loads(out.strip().splitlines()[-1]))
        print(f"{name}: step times {['%.2f' % t for t in rows[-1]['step_times_s']]} s", flush=True)

    print(f"\nbatch {args.batch}, {args.image_size}x{args.image_size}, width/depth mult {args.width_mult}, "
          f"median of {args.steps} steps after {args.warmup} warm-up; peak = ru_maxrss of the method's process")
    print(f"{'method':<10} {'trainable':>12} {'frozen':>12} {'compile s':>10} {'flops':>9} {'step s':>8} "
          f"{'faults':>8} {'system s':>9} {'peak GiB':>9}")
    for r in rows:
        print(f"{r['method']:<10} {r['trainable']:>12,} {r['frozen']:>12,} {r['compile_s']:>10.1f} "
              f"{r['flops']:>9.2e} {r['step_s']:>8.2f} {r['page_faults']:>8.0f} {r['system_s']:>9.2f} "
              f"{r['peak_rss_gib']:>9.2f}")
    base = next((r for r in rows if r["method"] == "nomad_ft"), None)
    if base is not None:
        for r in rows:
            if r is not base:
                print(f"{r['method']}/nomad_ft: step {r['step_s'] / base['step_s']:.2f}x, "
                      f"flops {r['flops'] / base['flops']:.2f}x, memory {r['peak_rss_gib'] / base['peak_rss_gib']:.2f}x")


if __name__ == "__main__":
    from dcling_jax.host_memory import configure_process

    configure_process()  # as the `dcling` command does
    main()

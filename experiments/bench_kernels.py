"""Micro-benchmarks of the CPU kernels against XLA's own path, and the EfficientNet-B0 they serve.

Every figure is the best of `--repeats` timed runs after one compile-and-run, in seconds, float32, on
whatever backend JAX picks (the kernels only differ from the reference on the CPU). Each row prints
the reference (`nn.ops.reference_kernels()`) and the fast path measured in the same process, and
their ratio; on a shared machine only the ratios are worth comparing.

Ops: 3x3 and 5x5 depthwise convolutions at stride 1 and 2 with the EfficientNet pads, GroupNorm and
a 1x1 convolution, each forward and forward+backward (gradients of a scalar loss with respect to
every input). Model: EfficientNet-B0 (GroupNorm) on (batch, 96, 96, 3) images in training mode,
forward and forward+backward of sum(features**2) with respect to the parameters; where torch and
efficientnet-pytorch are installed, the same model in PyTorch (BatchNorm swapped for GroupNorm(C//16),
torch.set_num_threads(--torch-threads)) is timed in the same run as a third column.

    python experiments/bench_kernels.py --ops            # the op table (a minute)
    python experiments/bench_kernels.py --model --batch 160  # the model table (several minutes)
"""

from __future__ import annotations

import argparse
import importlib.util
import time
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np

from dcling_jax.nn import ops
from dcling_jax.nn.efficientnet import EfficientNet


def best_time(fn: Callable, args: tuple, repeats: int) -> float:
    """Best wall time of fn(*args) over `repeats` runs, after one untimed run (compilation)."""
    jax.block_until_ready(fn(*args))
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        jax.block_until_ready(fn(*args))
        times.append(time.perf_counter() - start)
    return min(times)


def forward_and_grad(fn: Callable, num_args: int) -> tuple[Callable, Callable]:
    """Jitted forward and forward+backward (all argument gradients) of fn, traced afresh on first call.

    Both wrap fn in new closures: JAX caches traces per Python function, and the kernel choice is made
    at trace time.
    """

    def forward(*args):
        return fn(*args)

    def loss(*args):
        return jnp.sum(jnp.square(fn(*args)))

    return jax.jit(forward), jax.jit(jax.grad(loss, argnums=tuple(range(num_args))))


def compare(name: str, fn: Callable, args: tuple, repeats: int, reference: Callable | None = None) -> None:
    """One table row: reference and fast path, forward and forward+backward, and the ratios.

    The reference is fn traced under `ops.reference_kernels()` unless another function is given.
    """
    with ops.reference_kernels():
        ref_fwd, ref_grad = forward_and_grad(reference or fn, len(args))
        ref = (best_time(ref_fwd, args, repeats), best_time(ref_grad, args, repeats))
    fast_fwd, fast_grad = forward_and_grad(fn, len(args))
    fast = (best_time(fast_fwd, args, repeats), best_time(fast_grad, args, repeats))
    print(
        f"{name:34s} fwd {ref[0] * 1e3:8.1f} -> {fast[0] * 1e3:7.1f} ms (x{ref[0] / fast[0]:5.1f})"
        f"   fwd+bwd {ref[1] * 1e3:8.1f} -> {fast[1] * 1e3:7.1f} ms (x{ref[1] / fast[1]:5.1f})"
    )


def bench_ops(repeats: int) -> None:
    rng = np.random.default_rng(0)

    def normal(*shape):
        return jnp.asarray(rng.standard_normal(shape), jnp.float32)

    print(f"ops: reference (XLA) -> CPU kernel, best of {repeats}; backend {jax.default_backend()}")
    print("(pointwise: reference = the same product as an N-D einsum, fast = a 2-D matmul)")
    for shape, k, stride, pad in [
        ((32, 48, 48, 96), 3, 1, (1, 1)),
        ((32, 48, 48, 96), 3, 2, (0, 1)),
        ((32, 24, 24, 144), 5, 2, (1, 2)),
        ((32, 12, 12, 240), 5, 1, (2, 2)),
    ]:
        padding = (pad, pad)
        compare(
            f"depthwise {k}x{k} s{stride} {shape}",
            lambda x, w, s=stride, p=padding: ops.depthwise_conv2d(x, w, s, p),
            (normal(*shape), normal(k, k, 1, shape[-1])),
            repeats,
        )
    shape = (32, 48, 48, 96)
    compare(
        f"group_norm G=6 {shape}",
        lambda x, s, b: ops.group_norm(x, s, b, 6, 1e-5),
        (normal(*shape), normal(shape[-1]), normal(shape[-1])),
        repeats,
    )
    compare(
        "pointwise 16->96 (32, 48, 48, 16)",
        ops.pointwise,
        (normal(32, 48, 48, 16), normal(16, 96)),
        repeats,
        reference=lambda x, w: jnp.einsum("...i,io->...o", x, w),
    )


def torch_efficientnet_step(batch: int, threads: int) -> tuple[Callable, Callable] | None:
    """PyTorch forward and forward+backward closures for the same model, or None without torch."""
    if importlib.util.find_spec("torch") is None or importlib.util.find_spec("efficientnet_pytorch") is None:
        return None
    import torch
    from efficientnet_pytorch import EfficientNet as TorchEfficientNet

    torch.set_num_threads(threads)
    model = TorchEfficientNet.from_name("efficientnet-b0")

    def to_group_norm(module):
        for name, child in module.named_children():
            if isinstance(child, torch.nn.BatchNorm2d):
                setattr(module, name, torch.nn.GroupNorm(child.num_features // 16, child.num_features))
            else:
                to_group_norm(child)

    to_group_norm(model)
    model.train()
    images = torch.randn(batch, 3, 96, 96)

    def forward():
        with torch.no_grad():
            return model.extract_features(images)

    def forward_backward():
        model.zero_grad()
        loss = model.extract_features(images).square().sum()
        loss.backward()
        return loss

    return forward, forward_backward


def torch_best_time(fn: Callable, repeats: int) -> float:
    fn()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return min(times)


def bench_model(batch: int, repeats: int, torch_threads: int) -> None:
    model = EfficientNet()
    images = jnp.asarray(np.random.default_rng(0).standard_normal((batch, 96, 96, 3)), jnp.float32)
    params = model.init(jax.random.key(0), images[:1])["params"]
    rngs = {"dropout": jax.random.key(1)}

    def features(p, x):
        return model.apply({"params": p}, x, train=True, rngs=rngs, method=EfficientNet.extract_features)

    print(f"EfficientNet-B0 (GroupNorm), train mode, {batch} x 96 x 96 images, best of {repeats} [s]", flush=True)
    rows = {}

    def report(label, row):
        rows[label] = row
        print(f"  {label:10s} fwd {row[0]:7.3f}   fwd+bwd {row[1]:7.3f}", flush=True)

    fwd, grad = forward_and_grad(features, 1)
    report("fast", (best_time(fwd, (params, images), repeats), best_time(grad, (params, images), repeats)))
    with ops.reference_kernels():
        fwd, grad = forward_and_grad(features, 1)
        report("reference", (best_time(fwd, (params, images), repeats), best_time(grad, (params, images), repeats)))
    torch_fns = torch_efficientnet_step(batch, torch_threads)
    if torch_fns is None:
        print("  (torch column skipped: torch or efficientnet-pytorch is not installed)")
    else:
        report("torch", tuple(torch_best_time(fn, repeats) for fn in torch_fns))
    fast_f, fast_fb = rows["fast"]
    for label in [name for name in rows if name != "fast"]:
        f, fb = rows[label]
        print(f"  {label}/fast ratio: fwd {f / fast_f:5.2f}   fwd+bwd {fb / fast_fb:5.2f}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--ops", action="store_true", help="time the single ops")
    parser.add_argument("--model", action="store_true", help="time EfficientNet-B0")
    parser.add_argument("--batch", type=int, default=160, help="images per model step (NoMaD B=32 -> 160)")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--torch-threads", type=int, default=2)
    args = parser.parse_args()
    if not (args.ops or args.model):
        parser.error("choose --ops, --model or both")
    if args.ops:
        bench_ops(args.repeats)
    if args.model:
        bench_model(args.batch, args.repeats, args.torch_threads)


if __name__ == "__main__":
    from dcling_jax.host_memory import configure_process

    configure_process()  # as the `dcling` command does
    main()

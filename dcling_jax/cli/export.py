"""`dcling export CKPT_DIR out.bin`: a checkpoint's sampler as one self-contained `jax.export` file
(the library: `navigation/export.py`)."""

from __future__ import annotations

import argparse
from pathlib import Path


def add_commands(subparsers) -> None:
    p = subparsers.add_parser(
        "export",
        help="serialise a policy's jitted sample function (parameters included) with jax.export",
        description="Write the sampler of a model checkpoint or training work directory as one file that "
        "dcling_jax.navigation.export.load_exported runs without the model code. Shapes are fixed: "
        "--num-goals goals, --num-samples samples per goal, frames at the model's image size.",
    )
    p.add_argument("ckpt_dir", type=Path, help="a model checkpoint or a training work directory")
    p.add_argument("out", type=Path, help="the file to write (e.g. policy.bin)")
    p.add_argument("--num-goals", type=int, default=1, help="goal images per call (default 1)")
    p.add_argument("--num-samples", type=int, default=8, help="trajectories per goal (default 8)")
    p.add_argument("--force", action="store_true", help="replace OUT if it is a policy `dcling export` wrote")
    p.set_defaults(func=run_export)


def run_export(args: argparse.Namespace) -> int:
    from dcling_jax import compilation_cache
    from dcling_jax.errors import check_output
    from dcling_jax.navigation.export import export_policy, is_exported_policy, save_exported
    from dcling_jax.navigation.policy import Policy

    compilation_cache.enable()
    check_output(args.out, args.force, what="serialised policy", ours=is_exported_policy, file=True)
    policy = Policy.from_checkpoint(args.ckpt_dir)
    exported = export_policy(policy, args.num_goals, args.num_samples)
    save_exported(args.out, exported)
    w, h = policy.config.image_size
    print(
        f"wrote {args.out}: {policy.method.name} policy, {args.num_goals} goal(s) x {args.num_samples} samples, "
        f"frames {w}x{h}, depth input {'yes' if policy.needs_depth else 'no'}, platforms {exported.platforms}"
    )
    return 0

"""`dcling train --config CONFIG.yaml [--method M] [--init CKPT_OR_PTH] [--workdir DIR] [--set key=value ...]`
(the library: `training/`; `--init` is read by `dcling_jax.weights.load_init`)."""

from __future__ import annotations

import argparse
import logging
from pathlib import Path


def add_commands(subparsers) -> None:
    p = subparsers.add_parser(
        "train",
        help="train or fine-tune a method (resumes a work directory that holds checkpoints)",
        description="Train a method from a YAML config. A work directory that already holds checkpoints is "
        "resumed from the newest good one. Several processes (hosts) join with --coordinator / --num-processes / "
        "--process-id, the DCLING_COORDINATOR / DCLING_NUM_PROCESSES / DCLING_PROCESS_ID variables, or a "
        "SLURM allocation with several tasks.",
    )
    p.add_argument("--config", required=True, type=Path, help="experiments/configs/<protocol>.yaml or your own")
    p.add_argument("--method", help="the method to train (the README's Methods); replaces the config's `method:`")
    p.add_argument("--init", type=Path, help="the pre-trained model: nomad.pth, a model checkpoint (NoMaD, or ViNT / GNM from "
                   "`dcling convert`), or a training run of the base model (nomad_ft, vint_ft, gnm_ft)")
    p.add_argument("--workdir", type=Path, help="run directory (default runs/<run_name>, or runs/<config name>_<method>)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a config key, dotted for nested keys (repeatable)")
    p.add_argument("--coordinator", help="HOST:PORT of process 0, for multi-host runs")
    p.add_argument("--num-processes", type=int)
    p.add_argument("--process-id", type=int)
    p.add_argument("--coordinator-timeout", type=int, default=300, metavar="SECONDS",
                   help="how long the processes wait for each other to join (default 300)")
    p.set_defaults(func=run_train)


def run_train(args: argparse.Namespace) -> int:
    from dcling_jax import compilation_cache
    from dcling_jax.training import distributed
    from dcling_jax.training.config import load_config
    from dcling_jax.training.fit import fit
    from dcling_jax.weights import load_init

    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    compilation_cache.enable()
    distributed.initialize(
        distributed.ClusterArgs(args.coordinator, args.num_processes, args.process_id, args.coordinator_timeout)
    )
    config = load_config(args.config, args.overrides, args.method)
    workdir = args.workdir or Path("runs") / (config.run_name or f"{args.config.stem}_{config.method}")
    pretrained = load_init(args.init, config.model) if args.init else None
    result = fit(config, workdir, pretrained)
    print(f"finished at step {result.step}; checkpoints in {workdir / 'checkpoints'}")
    return 0

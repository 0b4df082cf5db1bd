"""`dcling eval offline`: the offline benchmark (`evaluation/offline.py`) of one or more checkpoints."""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def add_commands(subparsers) -> None:
    ev = subparsers.add_parser("eval", help="offline evaluation of checkpoints")
    sub = ev.add_subparsers(dest="eval_command", required=True)
    off = sub.add_parser(
        "offline",
        help="ADE / FDE / DTW / nDTW (metres) on fixed test sequences of each dataset",
        description="The paper's offline protocol: per dataset, N positive test sequences drawn with a fixed seed, "
        "one prediction per sequence (the sampler's first sample), metrics in metres averaged. Prints a table "
        "and writes JSON.",
    )
    off.add_argument("--checkpoint", required=True, nargs="+", type=Path,
                     help="model checkpoint(s) or training checkpoint folder(s); several make one row each")
    off.add_argument("--data", required=True, type=Path,
                     help="a YAML with a `datasets:` mapping (e.g. a training config) or a simulator data_config.yaml")
    off.add_argument("--out", type=Path, help="JSON file for the results")
    off.add_argument("--force", action="store_true", help="replace --out if it holds results of an earlier run")
    off.add_argument("--sequences", type=int, default=100, help="test sequences per dataset (default 100)")
    off.add_argument("--samples", type=int, default=1, help="samples per sequence; >1 adds min-over-samples metrics")
    off.add_argument("--seed", type=int, default=0)
    off.add_argument("--ndtw-threshold", type=float, default=None, help="nDTW threshold d_th in metres (default 0.5)")
    off.add_argument("--units", choices=("metres", "spacing"), default="metres",
                     help="lengths in the printed tables: metres, or the datasets' spacing units (the JSON is in metres)")
    off.set_defaults(func=run_offline)


def _row_names(paths: list[Path]) -> list[str]:
    names = []
    for path in paths:
        parts = [p for p in path.absolute().parts if p != "checkpoints"]
        name = parts[-1]
        while name in names:
            name = f"{name}_{len(names)}"
        names.append(name)
    return names


def _is_results_file(path: Path) -> bool:
    """A file `write_results` could have written: JSON with a `protocol` and a `datasets` mapping."""
    try:
        data = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, ValueError):
        return False
    return isinstance(data, dict) and isinstance(data.get("protocol"), dict) and isinstance(data.get("datasets"), dict)


def run_offline(args: argparse.Namespace) -> int:
    from dcling_jax import compilation_cache
    from dcling_jax.errors import UserError, check_output
    from dcling_jax.evaluation import offline
    from dcling_jax.navigation.policy import Policy

    compilation_cache.enable()
    threshold = offline.NDTW_THRESHOLD_M if args.ndtw_threshold is None else args.ndtw_threshold
    if args.sequences < 1 or args.samples < 1 or not threshold > 0:
        raise UserError("--sequences and --samples must be >= 1 and --ndtw-threshold > 0")
    if args.out:
        check_output(args.out, args.force, what="results file", ours=_is_results_file, file=True)
    specs = offline.benchmark_specs(args.data)
    policies = {name: Policy.from_checkpoint(path) for name, path in zip(_row_names(args.checkpoint), args.checkpoint)}
    results, _ = offline.run_benchmark(policies, specs, args.sequences, args.seed, args.samples, threshold)
    metrics = offline.TABLE_METRICS + ("ndtw",) + (("min_ade", "min_fde", "min_dtw") if args.samples > 1 else ())
    print(offline.format_table(results, metrics, units=args.units))
    for subset in sorted({k for d in results["datasets"].values() for k, n in d["subsets"].items() if n}):
        print(offline.format_table(results, metrics, units=args.units, subset=subset))
    if args.out:
        print(f"wrote {offline.write_results(results, args.out)}")
    return 0

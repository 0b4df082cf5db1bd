"""The `dcling` command: the top layer of the package, which imports everything and which nothing imports.

One module per command group (`convert` and `export-torch`, `export`, `data`, `train`, `eval`, `sim`), each with
an `add_commands(subparsers)` function. Heavy imports happen inside the command handlers, so `dcling --help` is
fast, imports no jax and works without the optional extras. The handlers that compile turn on the persistent
compilation cache first (`dcling_jax.compilation_cache`). `run` is the process's entry point (the `dcling`
script, `python -m dcling_jax.cli`): it first sets up host memory for XLA's CPU runtime (`dcling_jax.host_memory`:
huge pages, restarting the process once to turn them on; freed memory kept with DCLING_REUSE_MEMORY=on), before
anything starts JAX; `main` is the same command without that, for callers inside another program.
"""

from __future__ import annotations

import argparse
import sys

from dcling_jax.cli import convert, data, evaluate, export, sim, train

COMMAND_MODULES = (convert, export, data, train, evaluate, sim)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="dcling", description="NoMaD and D-CLING in JAX: convert, train, evaluate, navigate."
    )
    subparsers = parser.add_subparsers(dest="command", required=True)
    for module in COMMAND_MODULES:
        module.add_commands(subparsers)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run one command. A `UserError` (bad input) prints one line and exits 2; any other error is a bug and
    keeps its traceback."""
    from dcling_jax.errors import UserError

    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except UserError as err:
        print(f"{parser_prog(args)}: {err}", file=sys.stderr)
        return 2


def run() -> None:
    """The `dcling` process: host memory set up (`host_memory.configure_process`), then `main` on sys.argv."""
    from dcling_jax.host_memory import configure_process

    configure_process()
    sys.exit(main())


def parser_prog(args: argparse.Namespace) -> str:
    """`dcling train`, `dcling data check`, ...: the command as typed, for the first word of an error line."""
    words = ["dcling", args.command]
    for key in ("data_command", "eval_command", "sim_command"):
        if getattr(args, key, None):
            words.append(getattr(args, key))
    return " ".join(words)

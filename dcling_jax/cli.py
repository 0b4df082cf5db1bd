"""The `dcling` command.

Each room of the package contributes its own sub-commands through an `add_commands(subparsers)`
function in its `commands.py`; heavy imports happen inside the command handlers, so `dcling --help`
is fast and works without the optional extras.
"""

from __future__ import annotations

import argparse
import importlib
import sys

COMMAND_MODULES = (
    "convert.commands",
    "dcling_jax.navigation.commands",
    "dcling_jax.data.commands",
    "dcling_jax.training.commands",
    "dcling_jax.evaluation.commands",
    "dcling_jax.sim.commands",
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="dcling", description="NoMaD and D-CLING in JAX: convert, train, evaluate, navigate."
    )
    subparsers = parser.add_subparsers(dest="command", required=True)
    for name in COMMAND_MODULES:
        importlib.import_module(name).add_commands(subparsers)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return int(args.func(args) or 0)


if __name__ == "__main__":
    sys.exit(main())

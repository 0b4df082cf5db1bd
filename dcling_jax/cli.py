"""The `dcling` command.

Each part of the package contributes its own sub-commands through an `add_commands(subparsers)`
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
    """Run one command. A `UserError` (bad input) prints one line and exits 2; any other error is a bug and
    keeps its traceback."""
    from dcling_jax.errors import UserError

    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except UserError as err:
        print(f"{parser_prog(args)}: {err}", file=sys.stderr)
        return 2


def parser_prog(args: argparse.Namespace) -> str:
    """`dcling train`, `dcling data check`, ...: the command as typed, for the first word of an error line."""
    words = ["dcling", args.command]
    for key in ("data_command", "eval_command", "sim_command"):
        if getattr(args, key, None):
            words.append(getattr(args, key))
    return " ".join(words)


if __name__ == "__main__":
    sys.exit(main())

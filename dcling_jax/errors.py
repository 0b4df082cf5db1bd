"""What the user got wrong, and the one rule for writing over existing outputs.

`UserError` is the base of every error caused by input the user gave (a file, a flag, a config, a dataset):
the `dcling` command prints its message as one line and exits 2. Anything else is a bug and keeps its
traceback.

`check_output` is the rule every command that writes follows: a new path, or an empty folder, is written; an
existing output is replaced only with `--force` and only when it is something this project wrote (the caller
says how to recognise that); anything else is refused and left untouched.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path


class UserError(Exception):
    """Bad input from the user; the message names the file or key and says what to do."""


def check_output(path: str | Path, force: bool, *, what: str, ours: Callable[[Path], bool], file: bool = False) -> bool:
    """Whether `path` may be written: True if it exists and will be replaced, False if it is new (or, for a
    folder output, an empty folder). Raises UserError, changing nothing, when it is not a `what` this project
    writes (`ours(path)` false, a link, or a folder where a `file` output goes), or when it is one but `force`
    is off."""
    path = Path(path)
    if file and path.is_dir():
        raise UserError(f"{path} is a directory; give the path of the {what} to write")
    if not path.exists() and not path.is_symlink():
        return False
    if path.is_dir() and not path.is_symlink() and not any(path.iterdir()):
        return False
    if path.is_symlink() or not ours(path):
        raise UserError(
            f"{path} exists and is not a {what} as dcling-jax writes it; refusing to replace it (nothing was changed). "
            "Choose another path, or move it away yourself"
        )
    if not force:
        raise UserError(f"{path} already exists; choose another path or pass --force to replace it")
    return True

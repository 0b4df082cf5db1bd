"""What the user got wrong, and the one rule for writing over existing outputs.

`UserError` is the base of every error caused by input the user gave (a file, a flag, a config, a dataset):
the `dcling` command prints its message as one line and exits 2. Anything else is a bug and keeps its
traceback.

`check_output` is the rule every command that writes follows: a new path, or an empty folder, is written; an
existing output is replaced only with `--force` and only when it is something this project wrote (the caller
says how to recognise that); anything else is refused and left untouched. `atomic_directory` and `atomic_file`
then write it so that a crash leaves either the old output or the new one, never a mix.
"""

from __future__ import annotations

import contextlib
import shutil
import tempfile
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


@contextlib.contextmanager
def atomic_directory(out_dir: str | Path, replace: bool = False):
    """Yield a temporary folder that becomes `out_dir` only if the block succeeds.

    `replace` is what `check_output` decided: the existing `out_dir` is moved aside, the new one renamed into
    place, and the old one removed only then (put back if the rename fails). Without it `out_dir` must be new
    or an empty folder; the final rename fails, removing nothing, on anything else."""
    out_dir = Path(out_dir).absolute()
    out_dir.parent.mkdir(parents=True, exist_ok=True)
    holder = Path(tempfile.mkdtemp(prefix=f".{out_dir.name}.tmp-", dir=out_dir.parent))
    try:
        new, old = holder / "new", holder / "old"
        new.mkdir()
        yield new
        if replace:
            out_dir.rename(old)
            try:
                new.rename(out_dir)
            except BaseException:
                old.rename(out_dir)
                raise
        else:
            new.rename(out_dir)
    finally:
        shutil.rmtree(holder)


@contextlib.contextmanager
def atomic_file(path: str | Path):
    """Yield a temporary file path that becomes `path` only if the block succeeds; a file at `path` is
    replaced, so decide that first with `errors.check_output(..., file=True)`."""
    path = Path(path).absolute()
    path.parent.mkdir(parents=True, exist_ok=True)
    holder = Path(tempfile.mkdtemp(prefix=f".{path.name}.tmp-", dir=path.parent))
    try:
        yield holder / "new"
        (holder / "new").replace(path)
    finally:
        shutil.rmtree(holder)

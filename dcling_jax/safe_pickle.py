"""Unpickling with an allow-list of globals, for pickles that come from elsewhere.

A pickle is a program: each global it names (`module.name`) is imported and may be called with arguments the
file chooses, so `os.system` or `builtins.exec` in a `__reduce__` runs code the moment the standard unpickler
reads it. `unpickle` resolves only the globals its caller lists and refuses any other before it is imported or
called. Builtin dicts, lists, tuples, numbers, strings, booleans and None need no global at all.

`DATASET_GLOBALS` is what a NoMaD `traj_data.pkl` holds besides those: numpy arrays (`_reconstruct` and `ndarray`,
or `_frombuffer` in protocol 5), dtypes and scalars, each in the spellings of numpy 2 (`numpy._core`) and numpy 1.x
(`numpy.core`, which the public datasets were written with), and `_codecs.encode`, with which protocol 2 stores bytes
(an array's buffer; it only turns a string into bytes). A caller with other needs (a checkpoint) passes its own list.
"""

from __future__ import annotations

import pickle
from collections.abc import Collection
from typing import IO, Any

from dcling_jax.errors import UserError

DATASET_GLOBALS = frozenset({
    "numpy.ndarray",
    "numpy.dtype",
    "numpy._core.multiarray._reconstruct",
    "numpy.core.multiarray._reconstruct",
    "numpy._core.multiarray.scalar",
    "numpy.core.multiarray.scalar",
    "numpy._core.numeric._frombuffer",
    "numpy.core.numeric._frombuffer",
    "_codecs.encode",
})


class RefusedGlobal(UserError, pickle.UnpicklingError):
    """The pickle names a global outside the allow-list; `name` is its `module.name`. The caller adds the file."""

    def __init__(self, name: str):
        super().__init__(f"refers to {name}, which is not allowed here (unpickling it could run code)")
        self.name = name


class AllowListUnpickler(pickle.Unpickler):
    """A `pickle.Unpickler` that resolves only the `module.name` globals in `allowed` and raises RefusedGlobal for
    any other (usable wherever an unpickler class is expected)."""

    def __init__(self, file: IO[bytes], allowed: Collection[str], **kwargs):
        super().__init__(file, **kwargs)
        self.allowed = frozenset(allowed)

    def find_class(self, module: str, name: str) -> Any:
        if f"{module}.{name}" not in self.allowed:
            raise RefusedGlobal(f"{module}.{name}")
        return super().find_class(module, name)


def unpickle(file: IO[bytes], allowed: Collection[str] = DATASET_GLOBALS) -> Any:
    """The object pickled in the binary file `file`, built from builtins and the globals in `allowed` only."""
    return AllowListUnpickler(file, allowed).load()

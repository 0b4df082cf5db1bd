"""The scripts of experiments/ imported as modules, for the tests that call their functions."""

from __future__ import annotations

import contextlib
import importlib.util
import sys
from collections.abc import Iterator
from pathlib import Path
from types import ModuleType

EXPERIMENTS = Path(__file__).resolve().parents[2] / "experiments"


@contextlib.contextmanager
def experiment_script(name: str) -> Iterator[ModuleType]:
    """experiments/<name>.py as the module `name`, in `sys.modules` while in use (a script's dataclasses resolve
    their annotations through it)."""
    spec = importlib.util.spec_from_file_location(name, EXPERIMENTS / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    try:
        spec.loader.exec_module(module)
        yield module
    finally:
        del sys.modules[name]

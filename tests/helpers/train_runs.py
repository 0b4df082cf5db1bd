"""Helpers of the `dcling train` tests: the command line of a tiny run, running it, reading its checkpoints.

A tiny run is `experiments/configs/finetune_tiny.yaml` with `--method` pointed at a synthetic dataset with `--set`. Runs go
either in this process (`run_in_process`, through `dcling_jax.cli.main`) or in a child process (`command` +
`child_env`), which sees the same persistent compilation cache and optimisation setting (JAX_COMPILATION_CACHE_DIR
and JAX_DISABLE_MOST_OPTIMIZATIONS, set by tests/conftest.py).
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import jax
import numpy as np
import orbax.checkpoint as ocp

from dcling_jax.cli import main
from dcling_jax.training.checkpoint import CHECKSUMS_FILE

ROOT = Path(__file__).resolve().parents[2]
CONFIGS = ROOT / "experiments" / "configs"

QUIET = ("eval_every_steps=0", "eval_freq=0", "image_log_freq=0")
"""--set values that turn evaluation and images off (they cost compilation time, not training behaviour)."""

REFERENCE_STEPS = 8
REFERENCE_SAVED = (2, 4, 6, 8)
REFERENCE_SETS = (f"max_steps={REFERENCE_STEPS}", "checkpoint.save_every_steps=2", "checkpoint.keep=4", *QUIET)
"""The reference run (nomad_ft, a checkpoint every 2 steps, all kept). The schedule depends on max_steps, so
every run with these settings shares one compiled train step."""


def train_args(method: str, workdir: Path, data_root: Path, *sets: str, init: Path | None = None) -> list[str]:
    """The `dcling train` arguments (without the program name) of a tiny run of `method`."""
    data = [
        f"datasets.synthetic.data_folder={data_root / 'data'}",
        f"datasets.synthetic.train={data_root / 'splits' / 'train'}",
        f"datasets.synthetic.test={data_root / 'splits' / 'test'}",
    ]
    args = ["train", "--config", str(CONFIGS / "finetune_tiny.yaml"), "--method", method, "--workdir", str(workdir)]
    for value in (*data, *sets):
        args += ["--set", value]
    if init is not None:
        args += ["--init", str(init)]
    return args


def command(args: list[str]) -> list[str]:
    """A child-process command line for `train_args`."""
    return [sys.executable, "-m", "dcling_jax.cli", *args]


def child_env(**extra: str) -> dict[str, str]:
    """This process's environment (with the compilation cache variables) plus `extra`."""
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    return {**env, "PYTHONPATH": str(ROOT), **extra}


def run_child(args: list[str], timeout: float = 900, **env: str) -> subprocess.CompletedProcess:
    result = subprocess.run(
        command(args), check=False, env=child_env(**env), cwd=ROOT, capture_output=True, text=True, timeout=timeout
    )
    assert result.returncode == 0, f"dcling {' '.join(args)} failed:\n{result.stderr[-4000:]}"
    return result


def run_in_process(args: list[str]) -> int:
    return main(args)


def checkpoint_steps(workdir: Path) -> list[int]:
    """Finished checkpoint steps in a run's work directory: orbax has renamed the step folder and the checkpointer
    has written its checksums, the last file of a save."""
    folder = workdir / "checkpoints"
    if not folder.is_dir():
        return []
    return sorted(int(p.name) for p in folder.iterdir() if p.name.isdigit() and (p / CHECKSUMS_FILE).is_file())


def restore(workdir: Path, step: int) -> dict:
    """{"state": flat {path: array}, "frozen": flat {path: array}} of checkpoint `step` of a run, as numpy
    (whatever devices wrote it)."""
    folder = workdir / "checkpoints" / str(step)
    return {item: _read_item(folder / item) if (folder / item).is_dir() else {} for item in ("state", "frozen")}


def _read_item(path: Path) -> dict[str, np.ndarray]:
    with ocp.PyTreeCheckpointer() as checkpointer:
        tree = checkpointer.metadata(path).item_metadata.tree
        as_numpy = jax.tree.map(lambda _: ocp.RestoreArgs(restore_type=np.ndarray), tree)
        return flatten(checkpointer.restore(path, restore_args=as_numpy))


def flatten(tree) -> dict[str, np.ndarray]:
    """Every leaf of a nested tree (dicts, lists, tuples) as numpy, keyed by its '/'-joined path."""
    leaves, _ = jax.tree_util.tree_flatten_with_path(tree)
    name = lambda entry: str(getattr(entry, "key", getattr(entry, "idx", getattr(entry, "name", entry))))
    return {"/".join(name(e) for e in path): np.asarray(v) for path, v in leaves}


def max_difference(a: dict, b: dict) -> float:
    """Largest absolute difference between two flat trees with the same keys (float leaves)."""
    assert a.keys() == b.keys(), sorted(set(a) ^ set(b))
    return max(float(np.max(np.abs(a[k].astype(np.float64) - b[k].astype(np.float64)), initial=0.0)) for k in a)


def assert_bitwise_equal(a: dict, b: dict) -> None:
    assert a.keys() == b.keys(), sorted(set(a) ^ set(b))
    different = [k for k in a if a[k].dtype != b[k].dtype or not np.array_equal(a[k], b[k])]
    assert not different, f"{len(different)} leaves differ, e.g. {different[:5]}"

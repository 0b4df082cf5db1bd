"""Checkpoints of a training run: orbax `CheckpointManager`, one folder per optimiser step.

Layout of `<directory>/<step>/`, each a separate orbax item:
- `state`: the train-state pytree (trainable parameters, EMA, optimiser state, step, RNG key; whatever the
  caller's state holds), exactly as passed.
- `frozen`: the frozen parameter pytree. It is written into every checkpoint (a few tens of MB for the
  full-size NoMaD) so that each checkpoint stands alone and `keep` can delete any of them. A method with
  nothing frozen (FT, EF) has no `frozen` item (orbax refuses an empty tree); it restores as `{}`.
- `data`: the grain iterator state (one JSON file per process), when an iterator is given.
- `metadata`: JSON with `method`, `config` (`TrainConfig.to_dict()`), `model` (the architecture's config) and
  `action_stats`, enough to build a policy from the checkpoint alone (see `checkpoint_metadata`).

Saves are synchronous and atomic (orbax writes `<step>.orbax-checkpoint-tmp` and renames it when complete, so
a crash during a save leaves the previous checkpoints untouched). Once a save is complete, process 0 writes
`<step>/checksums.json`, the SHA-256 of every file of the step. The newest `keep` checkpoints are kept.

Restoring tries the steps newest first. A checkpoint whose files do not match its checksums (flipped bytes,
a truncated or missing file, or no manifest: a save that did not finish) or that fails to restore is reported
with a warning naming the step and the reason, and the next older one is tried. When training resumes, once an
older one restores, the failed ones are moved to `<directory>/damaged/<step>` (so the run can save those steps
again; the files stay there for inspection, nothing is deleted). Reading a run for inference
(`set_aside=False`) moves nothing.
"""

from __future__ import annotations

import dataclasses
import hashlib
import itertools
import json
import logging
import shutil
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import jax
import numpy as np
import orbax.checkpoint as ocp
from grain.checkpoint import CheckpointRestore, CheckpointSave

from dcling_jax.errors import UserError
from dcling_jax.training.config import TrainConfig

log = logging.getLogger(__name__)

DAMAGED_SUBDIR = "damaged"
CHECKSUMS_FILE = "checksums.json"
FORMAT_VERSION = 2
"""2: every step has a checksum manifest. Steps of format 1 (no manifest) restore with a warning."""


class CheckpointError(UserError):
    """No checkpoint of a directory can be used: none exist, or every one is damaged or of another run."""


@dataclasses.dataclass
class Restored:
    """A restored checkpoint. `damaged`: (step, error) of newer checkpoints that failed, newest first."""

    step: int
    state: Any
    frozen: Any
    metadata: dict
    damaged: list[tuple[int, str]]


def checkpoint_metadata(config: TrainConfig, action_stats: Mapping[str, Any]) -> dict:
    """The JSON stored beside the weights. `action_stats` maps names (e.g. "min", "max") to arrays or lists."""
    return {
        "format_version": FORMAT_VERSION,
        "method": config.method,
        "config": config.to_dict(),
        "model": config.model.to_dict(),
        "action_stats": {k: np.asarray(v).tolist() for k, v in action_stats.items()},
    }


class Checkpointer:
    """Saves and restores the checkpoints of one run in `directory` (created if missing)."""

    def __init__(self, directory: str | Path, save_every_steps: int, keep: int, metadata: Mapping[str, Any]):
        if save_every_steps < 1 or keep < 1:
            raise ValueError(f"save_every_steps ({save_every_steps}) and keep ({keep}) must be at least 1")
        self.directory = Path(directory).absolute()
        self.save_every_steps = save_every_steps
        self.metadata = dict(metadata)
        options = ocp.CheckpointManagerOptions(max_to_keep=keep, create=True, enable_async_checkpointing=False)
        self._manager = ocp.CheckpointManager(self.directory, options=options)

    @classmethod
    def for_run(cls, directory: str | Path, config: TrainConfig, action_stats: Mapping[str, Any]) -> Checkpointer:
        """The checkpointer a run with `config` uses, its intervals from `config.checkpoint`."""
        return cls(
            directory,
            config.checkpoint.save_every_steps,
            config.checkpoint.keep,
            checkpoint_metadata(config, action_stats),
        )

    def steps(self) -> list[int]:
        """Steps of the finished checkpoints on disk, oldest first."""
        return sorted(self._manager.all_steps())

    def save(self, step: int, state, frozen, data_iterator=None, *, force: bool = False) -> bool:
        """Save if `step` is a multiple of `save_every_steps` (or `force`, for the end of a run).

        Returns whether a checkpoint was written; a step that is already saved is not written again.
        """
        step = int(step)
        if step in self._manager.all_steps() or not (force or step % self.save_every_steps == 0):
            return False
        items = {"state": ocp.args.StandardSave(state), "metadata": ocp.args.JsonSave(self.metadata)}
        if jax.tree.leaves(frozen):
            items["frozen"] = ocp.args.StandardSave(frozen)
        if data_iterator is not None:
            items["data"] = CheckpointSave(data_iterator)
        saved = self._manager.save(step, args=ocp.args.Composite(**items), force=True)
        if saved:
            ocp.multihost.sync_global_processes("dcling_checkpoint_saved")
            if jax.process_index() == 0:
                write_checksums(self.directory / str(step))
            ocp.multihost.sync_global_processes("dcling_checkpoint_checksums")
        return saved

    def restore_latest(
        self, state=None, frozen=None, data_iterator=None, *, set_aside: bool = True, weights_only: bool = False
    ) -> Restored | None:
        """Restore the newest checkpoint that restores cleanly; None if the directory holds none.

        `weights_only`: the state's `ema` (and `batch_stats`, where the model has BatchNorm) and the frozen tree
        only, as numpy arrays (what a policy or `--init` reads), without the trainable copy and the optimiser's
        two moments: a quarter of the state's arrays.

        `state` / `frozen`: pytrees whose structure, shapes, dtypes and shardings the restored arrays take (None:
        plain nested dicts of arrays, as saved). `data_iterator`: a fresh grain iterator whose position is set
        in place to the checkpoint's. Newer checkpoints that fail while an older one restores are damaged and
        set aside (unless `set_aside` is off: a reader that only loads weights moves nothing). If every checkpoint
        fails, nothing is moved and CheckpointError is raised: that is more likely a `state` that does not match
        what was saved (another config or model) than damage to all of them; unless every one is an unfinished save
        (`UnfinishedSave`: the run stopped while writing its first checkpoint), which is set aside like damage
        and gives None, so that the run starts afresh.
        """
        damaged, unfinished = [], 0
        for step in sorted(self._manager.all_steps(), reverse=True):
            try:
                verify_checksums(self.directory / str(step))
                restored = self._restore(step, state, frozen, data_iterator, weights_only)
            except Exception as err:  # noqa: BLE001 - any failure to read a checkpoint is reported the same way
                reason = _short_reason(err)
                log.warning("checkpoint %s/%d cannot be restored (%s); trying an older one", self.directory, step, reason)
                damaged.append((step, reason))
                unfinished += isinstance(err, UnfinishedSave)
                continue
            if set_aside:
                self._set_aside(damaged)
            frozen_restored = restored.frozen if "frozen" in restored else {}
            return Restored(step, restored.state, frozen_restored, dict(restored.metadata), damaged)
        if damaged and unfinished == len(damaged):  # the run stopped while saving its first checkpoint
            if set_aside:
                self._set_aside(damaged)
            return None
        if damaged:
            failures = "; ".join(f"step {step}: {reason}" for step, reason in damaged)
            raise CheckpointError(
                f"no checkpoint in {self.directory} can be restored ({failures}). If they were written by a run with "
                "another config or model, start in a fresh workdir"
            )
        return None

    def _restore(self, step: int, state, frozen, data_iterator, weights_only: bool = False):
        absent = _empty_fields_not_saved(state, self.directory / str(step) / "state")
        target = _abstract(state)
        if absent:  # written before those (empty) fields existed: restore the others, keep the target's
            target = {f.name: getattr(target, f.name) for f in dataclasses.fields(target) if f.name not in absent}
        items = {"state": ocp.args.StandardRestore(target), "metadata": ocp.args.JsonRestore()}
        if weights_only:  # the EMA and, for a model with BatchNorm, its statistics
            saved = ocp.PyTreeCheckpointHandler().metadata(self.directory / str(step) / "state").tree
            item = {k: saved[k] for k in ("ema", "batch_stats") if jax.tree.leaves(saved.get(k, {}))}
            as_numpy = jax.tree.map(lambda _: ocp.RestoreArgs(restore_type=np.ndarray), item)
            items["state"] = ocp.args.PyTreeRestore(item=item, restore_args=as_numpy, partial_restore=True)
        if (self.directory / str(step) / "frozen").is_dir():
            items["frozen"] = ocp.args.StandardRestore(_abstract(frozen))
        elif jax.tree.leaves(frozen):
            raise FileNotFoundError(
                f"checkpoint {self.directory}/{step} has no 'frozen' item, but this run has frozen parameters"
            )
        if data_iterator is not None:
            items["data"] = CheckpointRestore(data_iterator)
        restored = self._manager.restore(step, args=ocp.args.Composite(**items))
        if absent:
            restored = ocp.args.Composite(**{**{k: restored[k] for k in restored.keys()},
                                             "state": state.replace(**restored.state)})
        return restored

    def _set_aside(self, damaged: list[tuple[int, str]]) -> None:
        if not damaged:
            return
        if jax.process_index() == 0:
            for step, _ in damaged:
                target = self.directory / DAMAGED_SUBDIR / str(step)
                target = next(t for t in _candidates(target) if not t.exists())
                target.parent.mkdir(parents=True, exist_ok=True)
                shutil.move(self.directory / str(step), target)
                log.warning("moved damaged checkpoint %d to %s", step, target)
        ocp.multihost.sync_global_processes("dcling_checkpoint_set_aside")
        self._manager.reload()

    def close(self) -> None:
        self._manager.close()

    def __enter__(self) -> Checkpointer:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def read_metadata(directory: str | Path, step: int | None = None) -> dict:
    """The JSON metadata of checkpoint `step` (default: the newest) in `directory`, without loading weights."""
    directory = Path(directory)
    if not directory.is_dir():
        raise CheckpointError(f"checkpoint directory {directory} does not exist; check the path")
    with ocp.CheckpointManager(directory, options=ocp.CheckpointManagerOptions(create=False)) as manager:
        steps = sorted(manager.all_steps())
        if not steps:
            raise CheckpointError(f"no checkpoints in {directory}; train first or check the path")
        step = steps[-1] if step is None else step
        if step not in steps:
            raise CheckpointError(f"no checkpoint for step {step} in {directory}; it holds steps {steps}")
        return dict(manager.restore(step, args=ocp.args.Composite(metadata=ocp.args.JsonRestore())).metadata)


def saved_steps(directory: str | Path) -> list[int]:
    """Steps of the finished checkpoints in `directory` (none if it does not exist), without opening them."""
    directory = Path(directory)
    return sorted(int(p.name) for p in directory.iterdir() if p.name.isdigit()) if directory.is_dir() else []


def _step_files(step_dir: Path) -> dict[str, Path]:
    return {p.relative_to(step_dir).as_posix(): p for p in sorted(step_dir.rglob("*")) if p.is_file() and p.name != CHECKSUMS_FILE}


def _sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def write_checksums(step_dir: str | Path) -> None:
    """Write `<step_dir>/checksums.json`: {relative path: SHA-256} of every file of a finished checkpoint."""
    step_dir = Path(step_dir)
    sums = {name: _sha256(path) for name, path in _step_files(step_dir).items()}
    tmp = step_dir / f".{CHECKSUMS_FILE}.tmp"
    tmp.write_text(json.dumps({"sha256": sums}, indent=0))
    tmp.replace(step_dir / CHECKSUMS_FILE)


class ChecksumMismatch(Exception):
    """The files of a checkpoint are not the files that were saved."""


class UnfinishedSave(ChecksumMismatch):
    """A step of the current format without its manifest: the run stopped while saving it."""


def verify_checksums(step_dir: str | Path) -> None:
    """Raise ChecksumMismatch naming the first files that differ from `<step_dir>/checksums.json`. A step of
    format 1 (its metadata says so, and it has no manifest) is accepted with a warning."""
    step_dir = Path(step_dir)
    manifest = step_dir / CHECKSUMS_FILE
    if not manifest.is_file():
        if _format_version(step_dir) < 2:
            log.warning("checkpoint %s predates checksum manifests; restoring it unverified", step_dir)
            return
        raise UnfinishedSave(f"no {CHECKSUMS_FILE}: the save did not finish")
    try:
        want = json.loads(manifest.read_text())["sha256"]
    except (ValueError, KeyError, TypeError) as err:
        raise ChecksumMismatch(f"{CHECKSUMS_FILE} is unreadable ({err})") from None
    files = _step_files(step_dir)
    wrong = sorted(name for name in want.keys() | files.keys() if name not in files or want.get(name) != _sha256(files[name]))
    if wrong:
        shown = ", ".join(wrong[:3]) + (f" and {len(wrong) - 3} more" if len(wrong) > 3 else "")
        raise ChecksumMismatch(f"checksum mismatch in {shown}")


def _format_version(step_dir: Path) -> int:
    try:
        return int(json.loads((step_dir / "metadata" / "metadata").read_text()).get("format_version", 1))
    except (OSError, ValueError, TypeError, AttributeError):
        return FORMAT_VERSION


def _candidates(target: Path):
    """target, target.1, target.2, ...: where a damaged step goes without replacing an earlier one."""
    yield target
    for n in itertools.count(1):
        yield target.with_name(f"{target.name}.{n}")


def _short_reason(err: Exception, limit: int = 300) -> str:
    """The error's type and the first line of its message, without tensorstore's spec and context dumps."""
    text = str(err).splitlines()[0] if str(err) else ""
    for marker in (" [tensorstore_spec", " [source locations", "tensorstore_spec=", " {"):
        text = text.split(marker)[0]
    text = f"{type(err).__name__}: {text.strip()}"
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _empty_fields_not_saved(state, state_dir: Path) -> list[str]:
    """The fields of a dataclass `state` that hold no arrays and that the checkpoint at `state_dir` lacks (a
    checkpoint written before they existed: the train state's `batch_stats`, {} for NoMaD)."""
    if state is None or not dataclasses.is_dataclass(state) or not state_dir.is_dir():
        return []
    saved = ocp.PyTreeCheckpointHandler().metadata(state_dir).tree
    return [f.name for f in dataclasses.fields(state)
            if f.name not in saved and not jax.tree.leaves(getattr(state, f.name))]


def _abstract(tree):
    if tree is None:
        return None
    return jax.tree.map(ocp.utils.to_shape_dtype_struct, tree)

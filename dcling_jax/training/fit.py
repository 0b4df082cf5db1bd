"""The fit loop behind `dcling train`: data, method, jitted steps, checkpoints, evaluation and logging.

A run lives in a work directory: `checkpoints/` (orbax, one folder per saved step), `events/` (TensorBoard)
and `config.yaml` (the resolved config). Starting a run in a work directory that holds checkpoints resumes
from the newest one that restores (parameters, EMA, optimiser state, step, RNG and the data iterator), so a
run killed at any point and started again with the same command ends bitwise identical to an uninterrupted
run. A NaN or Inf loss stops the run with an error before anything is saved from that step; the last good
checkpoint stays the newest.
"""

from __future__ import annotations

import dataclasses
import itertools
import logging
import math
import time
from pathlib import Path

import jax
import numpy as np
import yaml
from flax import traverse_util

from dcling_jax.data.format import ensure_valid
from dcling_jax.data.loader import make_loader
from dcling_jax.diffusion import ddpm_schedule
from dcling_jax.errors import UserError
from dcling_jax.methods import get_method
from dcling_jax.training.checkpoint import Checkpointer, saved_steps
from dcling_jax.training.config import DistHeadInit, TrainConfig
from dcling_jax.training.distributed import DataParallel, wait_for_all_processes
from dcling_jax.training.validation import (
    evaluate,
    make_eval_batch,
    make_sampler,
    waypoint_figure,
)
from dcling_jax.training.events import (
    EventWriter,
    figure_image,
    print_summary,
    progress_bar,
)
from dcling_jax.training.loss import LossConfig
from dcling_jax.training.optim import optimizer_from_config
from dcling_jax.training.state import TrainState
from dcling_jax.training.steps import make_steps

log = logging.getLogger(__name__)

CONFIG_FILE = "config.yaml"


class NonFiniteLossError(UserError, RuntimeError):
    """The loss became NaN or Inf; the run stopped and its last good checkpoint is kept."""


@dataclasses.dataclass
class FitResult:
    step: int
    state: TrainState
    frozen: dict
    metrics: dict


def init_distance_head(params: dict, prefix: tuple[str, ...], init: DistHeadInit) -> dict:
    """`params` with the distance head's biases set by `init`: its hidden layers' to `hidden_bias`, the output's
    to `output_bias`."""
    flat = traverse_util.flatten_dict(params)
    head = prefix + ("dist_pred_net",)
    layers = sorted({k[len(head)] for k in flat if k[: len(head)] == head})
    for layer in layers:
        bias = flat[head + (layer, "bias")]
        flat[head + (layer, "bias")] = np.full_like(bias, init.output_bias if layer == layers[-1] else init.hidden_bias)
    return traverse_util.unflatten_dict(flat)


def fit(config: TrainConfig, workdir: str | Path, pretrained: dict | None = None) -> FitResult:
    """Train `config.method` in `workdir`; `pretrained`, the base model's weights (`weights.load_init`: NoMaD's
    parameters, ViNT's or GNM's with their BatchNorm statistics), initialise it."""
    workdir = Path(workdir)
    method = get_method(config.method)
    model_config = config.model
    _check_workdir(workdir, config, method, pretrained)
    specs = config.dataset_specs()
    lead = jax.process_index() == 0
    for spec in specs:
        for folder in (spec.train, spec.test):
            if folder is not None:
                ensure_valid(spec.data_folder, folder, require_depth=method.needs_depth)

    parallel = DataParallel.over_all_devices()
    local_batch = parallel.check_batch_size(config.batch_size)
    loader_args = dict(
        context_size=model_config.context_size,
        len_traj_pred=model_config.len_traj_pred,
        image_size=model_config.image_size,
        min_dist_cat=config.distance.min_dist_cat,
        max_dist_cat=config.distance.max_dist_cat,
        min_action_distance=config.action.min_dist_cat,
        max_action_distance=config.action.max_dist_cat,
        with_depth=method.needs_depth,
        max_depth_m=config.max_depth_m,
        learn_angle=method.regresses and model_config.learn_angle,
        shard_index=jax.process_index(),
        shard_count=jax.process_count(),
    )
    train_specs = [s for s in specs if s.train is not None]
    train_loader = make_loader(
        train_specs, "train", local_batch, config.seed, worker_count=config.num_workers, **loader_args
    )
    steps_per_epoch = train_loader.steps_per_epoch
    total_steps, _ = config.schedule_steps(steps_per_epoch)

    stats = config.action_stats()
    tx, lr_schedule = optimizer_from_config(config, steps_per_epoch)
    schedule = None if method.regresses else ddpm_schedule(model_config.num_diffusion_iters)
    base_params, base_stats = method.unpack(pretrained) if pretrained is not None else (None, None)
    # An RBG key: initialisation compiles about twice as fast as with threefry, and is as deterministic.
    params = method.init(model_config, jax.random.key(config.seed, impl="rbg"), base_params)
    if config.dist_head_init is not None and pretrained is None:
        params = init_distance_head(params, method.base_prefix, config.dist_head_init)
    frozen, trainable = method.split(params)
    method.log_parameter_counts(frozen, trainable)
    state = TrainState.create(trainable, tx, config.seed, method.init_batch_stats(model_config, base_stats))

    data_iter = iter(train_loader)
    wait_for_all_processes("dcling_fit_initialised")
    checkpointer = Checkpointer.for_run(workdir / "checkpoints", config, stats.to_dict())
    restored = checkpointer.restore_latest(state, frozen, data_iter)
    if restored is not None:
        state, frozen = restored.state, restored.frozen
        log.info("resumed from step %d in %s", restored.step, checkpointer.directory)
    elif lead:
        workdir.mkdir(parents=True, exist_ok=True)
        (workdir / CONFIG_FILE).write_text(_config_text(config))
    state, frozen = parallel.replicate(state), parallel.replicate(frozen)

    steps = make_steps(method, model_config, tx, schedule, stats, LossConfig(config.alpha, config.goal_mask_prob), lr_schedule)
    eval_batch = make_eval_batch(method, model_config, schedule, stats)
    sampler = jax.jit(make_sampler(method, model_config, stats))
    test_sets = [
        (spec, make_loader([spec], "test", local_batch, config.seed, shuffle=True, **loader_args))
        for spec in specs
        if spec.test is not None
    ]
    eval_interval = config.eval_interval_steps(steps_per_epoch)

    writer = EventWriter(workdir / "events", enabled=lead)
    start = int(state.step)
    bar = progress_bar(total_steps, initial=start, desc=f"train {config.method}", enabled=lead)
    metrics: dict = {}
    tick, tick_step = time.perf_counter(), start
    try:
        for step in range(start, total_steps):
            local_batch = next(data_iter)
            batch = parallel.shard_batch(local_batch)
            state, step_metrics = steps.train_step(frozen, state, batch)
            done = step + 1
            log_now = bool(config.print_log_freq) and done % config.print_log_freq == 0
            save_now = done % config.checkpoint.save_every_steps == 0 or done == total_steps
            if log_now or save_now:
                metrics = {k: float(v) for k, v in jax.device_get(step_metrics).items()}
                _check_finite(metrics, done, checkpointer.directory)
            if log_now or done == total_steps:
                now = time.perf_counter()
                metrics["samples_per_second"] = (done - tick_step) * config.batch_size / max(now - tick, 1e-9)
                tick, tick_step = now, done
                writer.scalars(done, metrics, prefix="train")
                bar.set_postfix(loss=f"{metrics['loss']:.4f}")
            if config.image_log_freq and done % config.image_log_freq == 0:
                _log_images(writer, sampler, state, frozen, method, batch, local_batch, done, config)
            if eval_interval and (done % eval_interval == 0 or done == total_steps):
                _evaluate(writer, eval_batch, state, frozen, method, test_sets, done, config, parallel, steps_per_epoch)
            checkpointer.save(done, state, frozen, data_iter, force=done == total_steps)
            bar.update(1)
    finally:
        bar.close()
        writer.close()
        checkpointer.close()
    return FitResult(int(state.step), state, frozen, metrics)


def _config_text(config: TrainConfig) -> str:
    return yaml.safe_dump(config.to_dict(), sort_keys=False)


def _check_workdir(workdir: Path, config: TrainConfig, method, pretrained: dict | None) -> None:
    """Refuse, before any work, a run that would be a wrong experiment or overwrite another run's files: a method
    that starts from a pre-trained model given none (unless it resumes), a distance-head initialisation for a
    model without NoMaD's head, or a first start in a work directory whose config.yaml is another run's (a start
    again of the same command, after a crash before its first checkpoint, is fine)."""
    if config.dist_head_init is not None and method.regresses:
        raise UserError(f"dist_head_init sets NoMaD's distance head; method {method.name}'s head is one linear layer: "
                        "remove the key")
    if saved_steps(workdir / "checkpoints"):
        return
    if method.needs_pretrained and pretrained is None:
        source = ("a nomad.pth, a converted checkpoint or a NoMaD training run" if method.model_type == "nomad" else
                  f"a converted {method.model_type} checkpoint (`dcling convert`) or a {method.model_type} training run")
        raise UserError(
            f"method {method.name} fine-tunes a pre-trained model ({method.description}); pass --init with {source} "
            "(without it, it would freeze or fuse with random weights)"
        )
    written = workdir / CONFIG_FILE
    if written.is_file() and written.read_text() != _config_text(config):
        raise UserError(
            f"{written} belongs to another run (its config differs from this one) and {workdir} holds no checkpoint "
            "to resume; choose a new --workdir"
        )


def _check_finite(metrics: dict, step: int, checkpoints: Path) -> None:
    bad = {k: v for k, v in metrics.items() if not math.isfinite(v)}
    if bad:
        raise NonFiniteLossError(
            f"non-finite training metrics at step {step}: {bad}. The run stopped without saving this step; the "
            f"newest checkpoint in {checkpoints} is the last good state. Lower lr, enable clipping, or check the data."
        )


def _ema_weights(method, state: TrainState, frozen: dict) -> dict:
    """The weights evaluation and the policy use: the EMA parameters with the frozen ones (and the BatchNorm
    statistics)."""
    return method.weights(method.merge(frozen, state.ema), state.batch_stats)


def _log_images(writer, sampler, state, frozen, method, batch, local_batch, step, config) -> None:
    """Sample the whole (global) batch on every process; process 0 draws the rows it loaded itself."""
    params = _ema_weights(method, state, frozen)
    rows = len(local_batch["actions"])
    mask = jax.make_array_from_process_local_data(batch["actions"].sharding, np.zeros(rows, np.int32))
    waypoints, _ = sampler(params, batch, mask, jax.random.fold_in(jax.random.key(config.seed), step))
    if jax.process_index() != 0:
        return
    n = min(config.num_images_log, rows)
    fig = waypoint_figure(local_batch["obs_frames"][:n, -1], _local_rows(waypoints)[:n], local_batch["actions"][:n])
    writer.image("train/waypoints", figure_image(fig), step)
    import matplotlib.pyplot as plt

    plt.close(fig)


def _local_rows(array: jax.Array) -> np.ndarray:
    """The rows of a batch-sharded global array that this process's devices hold, in order."""
    shards = {s.index[0].start or 0: np.asarray(s.data) for s in array.addressable_shards}
    return np.concatenate([shards[start] for start in sorted(shards)])


def _evaluate(writer, eval_batch, state, frozen, method, test_sets, step, config, parallel, steps_per_epoch) -> None:
    params = _ema_weights(method, state, frozen)
    key = jax.random.fold_in(jax.random.key(config.seed + 1), step)
    for spec, loader in test_sets:
        n = max(1, math.ceil(config.eval_fraction * max(loader.steps_per_epoch, 1)))
        if config.eval_max_batches is not None:
            n = min(n, config.eval_max_batches)
        batches = (parallel.shard_batch(b) for b in itertools.islice(iter(loader), n))
        metres_per_unit = spec.metres_per_unit()
        results = evaluate(eval_batch, params, batches, key, metres_per_unit)
        writer.scalars(step, results, prefix=f"eval/{spec.name}")
        if jax.process_index() == 0:
            print_summary(step, {f"{spec.name}/{k}": v for k, v in results.items() if k in SUMMARY_KEYS}, step // max(steps_per_epoch, 1))


SUMMARY_KEYS = ("gc_diffusion_loss", "gc_dist_loss", "gc_dist_constant_loss", "gc_ade_m", "gc_fde_m", "uc_ade_m")

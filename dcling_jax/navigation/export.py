"""A policy as one self-contained file: the jitted `Policy.sample` serialised with `jax.export`.

`dcling export CKPT_DIR out.bin --num-goals G --num-samples S` writes it; `load_exported(path)` runs it with
JAX alone (no model code, no checkpoint). The parameters are constants inside the serialised StableHLO module.
The shapes are fixed when exporting; the platform is the one it was exported on (`Exported.platforms`).

Signature of the exported function (T = context_size + 1 frames, H x W = the model's image_size):

    inputs   obs_frames   uint8   (T, H, W, 3)  RGB camera frames, oldest first, already resized to W x H
                                                (PIL bicubic, no aspect crop, as the deployment code)
             goal_images  uint8   (G, H, W, 3)  RGB goal images (topomap nodes), same size
             goal_mask    int32   (G,)          1 = goal hidden (exploration), 0 = goal-conditioned
             key_data     uint32  (2,)          raw threefry key, `jax.random.key_data(jax.random.key(seed))`
             obs_depth    float32 (T, H, W)     only for depth methods: depth in metres / max_depth_m in [0, 1]
    outputs  waypoints    float32 (G, S, 8, 2)  S sampled trajectories per goal, in spacing units
                                                (x forward, y left; metres = units * max_v / frame_rate)
             distances    float32 (G,)          predicted temporal distance to each goal, in frames

The same inputs and key give the same outputs as `Policy.sample` with `jax.random.wrap_key_data(key_data)`.
ViNT and GNM: len_traj_pred (5) waypoints, the regressed trajectory S times; they always see the goal, so
goal_mask has no effect (`Policy.sample` refuses a masked goal).

File: `MAGIC` (one line naming the format) followed by `Exported.serialize()`; files written before the header
existed (the bare serialisation) still load. The header is how `dcling export --force` recognises a file it may
replace. An exported file is a program: `load_exported` runs its StableHLO (custom calls included), so load only
files you exported yourself or trust as you would trust code.
"""

from __future__ import annotations

from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from jax import export as jax_export

from dcling_jax.errors import UserError

MAGIC = b"dcling-jax exported policy v1\n"


class ExportError(UserError, ValueError):
    """A policy that cannot be exported, or a file that is not an exported policy; the message says which."""


def export_policy(policy, num_goals: int, num_samples: int) -> jax_export.Exported:
    """Trace `policy.serving_function(num_samples)` for `num_goals` goals at the model's image size."""
    if num_goals < 1 or num_samples < 1:
        raise ExportError(f"num_goals ({num_goals}) and num_samples ({num_samples}) must be at least 1")
    w, h = policy.config.image_size
    t = policy.config.num_obs_frames
    args = [
        jax.ShapeDtypeStruct((t, h, w, 3), jnp.uint8),
        jax.ShapeDtypeStruct((num_goals, h, w, 3), jnp.uint8),
        jax.ShapeDtypeStruct((num_goals,), jnp.int32),
        jax.ShapeDtypeStruct((2,), jnp.uint32),
    ]
    if policy.needs_depth:
        args.append(jax.ShapeDtypeStruct((t, h, w), jnp.float32))
    return jax_export.export(jax.jit(policy.serving_function(num_samples)))(*args)


def is_exported_policy(path: str | Path) -> bool:
    """Whether `path` is a regular file that `save_exported` wrote (it starts with `MAGIC`): what
    `dcling export --force` may replace."""
    path = Path(path)
    if not path.is_file():
        return False
    with path.open("rb") as f:
        return f.read(len(MAGIC)) == MAGIC


def save_exported(path: str | Path, exported: jax_export.Exported) -> Path:
    """Write `MAGIC` and the serialised function to `path` (atomically); whether an existing `path` may be
    replaced is the caller's decision (`errors.check_output`)."""
    from dcling_jax.errors import atomic_file

    with atomic_file(path) as tmp:
        tmp.write_bytes(MAGIC + exported.serialize())
    return Path(path)


def load_exported(path: str | Path):
    """The exported function at `path` as a callable (obs_frames, goal_images, goal_mask, key_data[, obs_depth])
    -> (waypoints, distances), numpy in and out; inputs are checked against the exported shapes and dtypes.
    A path that is missing, a folder, or a file that does not deserialise raises ExportError."""
    path = Path(path)
    if path.is_dir():
        raise ExportError(f"{path} is a directory; give the file `dcling export` wrote")
    if not path.is_file():
        raise ExportError(f"{path} does not exist; write it with `dcling export CKPT_DIR {path.name}`")
    data = path.read_bytes()
    try:
        exported = jax_export.deserialize(bytearray(data.removeprefix(MAGIC)))
    except Exception as err:  # the flatbuffer reader fails with many types on bytes that are not an export
        raise ExportError(
            f"{path}: not a policy written by `dcling export` ({type(err).__name__} while reading it); "
            f"export it again with `dcling export CKPT_DIR {path.name}`"
        ) from err
    names = ("obs_frames", "goal_images", "goal_mask", "key_data", "obs_depth")[: len(exported.in_avals)]

    def run(*inputs):
        if len(inputs) != len(names):
            raise TypeError(f"{path.name} takes {len(names)} inputs ({', '.join(names)}), got {len(inputs)}")
        arrays = []
        for name, value, aval in zip(names, inputs, exported.in_avals):
            value = np.asarray(value)
            if value.shape != aval.shape or value.dtype != aval.dtype:
                raise ValueError(f"{path.name}: {name} must be {aval.dtype} {aval.shape}, got {value.dtype} {value.shape}")
            arrays.append(value)
        waypoints, distances = exported.call(*arrays)
        return np.asarray(waypoints), np.asarray(distances)

    run.exported = exported
    return run

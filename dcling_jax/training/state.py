"""The train state: only what training changes. The frozen parameters are passed to the step separately.

    step       int32 scalar, optimiser steps taken
    trainable  the method's trainable parameter tree
    ema        EMA of `trainable` (same structure), used for evaluation and the policy
    opt_state  optax state, for `trainable` only
    rng        the run's base PRNG key (raw uint32[2]); step k uses fold_in(rng, k)
    batch_stats  the model's BatchNorm statistics (ViNT, GNM; {} for NoMaD): the training passes update those of
               every BatchNorm that trains; the policy pairs them with `ema`
"""

from __future__ import annotations

import flax.struct
import jax
import jax.numpy as jnp
import optax


@flax.struct.dataclass
class TrainState:
    step: jax.Array
    trainable: dict
    ema: dict
    opt_state: optax.OptState
    rng: jax.Array
    batch_stats: dict

    @classmethod
    def create(cls, trainable: dict, tx: optax.GradientTransformation, seed: int, batch_stats: dict | None = None
               ) -> "TrainState":
        """The state before the first step, built by one compiled program (outside `jit` every `jnp` call compiles
        a program of its own, one per leaf shape: hundreds for NoMaD's tree)."""

        def build(trainable, batch_stats):
            return cls(
                step=jnp.zeros((), jnp.int32),
                trainable=trainable,
                ema=jax.tree.map(jnp.copy, trainable),
                opt_state=tx.init(trainable),
                rng=jax.random.key_data(jax.random.key(seed)),
                batch_stats=batch_stats,
            )

        return jax.jit(build)(trainable, batch_stats or {})

    def step_key(self) -> jax.Array:
        """The PRNG key of the current step: fold_in(base key, step). Same seed and step -> same draws."""
        return jax.random.fold_in(jax.random.wrap_key_data(self.rng), self.step)

    def to_dict(self) -> dict:
        """Plain nested dict (what a checkpoint holds)."""
        return {"step": self.step, "trainable": self.trainable, "ema": self.ema, "opt_state": self.opt_state, "rng": self.rng,
                "batch_stats": self.batch_stats}

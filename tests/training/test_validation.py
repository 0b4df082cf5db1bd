"""Evaluation during training: quantities averaged over batches, and the distance head's constant reference."""

import jax
import numpy as np
import pytest

from dcling_jax.training.validation import evaluate


def test_constant_reference_is_the_variance_of_every_evaluated_label():
    labels = [np.array([0.0, 4.0, 20.0]), np.array([5.0, 7.0]), np.array([19.0, 1.0, 2.0, 3.0])]
    predicted = 6.0

    def eval_batch(params, batch, key, metres_per_unit):  # what make_eval_batch returns for these labels
        d = batch["distance"]
        return {"gc_dist_loss": (np.sum((predicted - d) ** 2), len(d)), "dist_label": (np.sum(d), len(d)),
                "dist_label_sq": (np.sum(d**2), len(d))}

    out = evaluate(eval_batch, None, [{"distance": d} for d in labels], jax.random.key(0), 0.15)
    everything = np.concatenate(labels)
    assert set(out) == {"gc_dist_loss", "gc_dist_constant_loss"}
    assert out["gc_dist_constant_loss"] == pytest.approx(np.var(everything))
    assert out["gc_dist_loss"] == pytest.approx(np.mean((predicted - everything) ** 2))
    assert out["gc_dist_loss"] > out["gc_dist_constant_loss"]  # a constant 6 is not the best constant

"""The NoMaD loss and its gradients equal the reference's `train_nomad` (eval mode) on the seed-0 vectors.

Tolerance: 1e-4 relative to each reference array's largest entry (a packed attention bias gradient is compared
in its q, k and v parts, each against the whole gradient's scale). `loss_parity_rows` also feeds PARITY.md.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from convert.layout import to_flax
from dcling_jax.actions import NOMAD_ACTION_STATS
from dcling_jax.diffusion import ddpm_schedule
from dcling_jax.methods import get_method
from dcling_jax.models.config import NomadConfig
from dcling_jax.training.loss import loss_terms

RTOL = 1e-4
CONFIG = NomadConfig()
VALUES = {
    "naction": "loss_naction",
    "noisy_action": "loss_noisy_action",
    "context": "loss_obsgoal_cond",
    "dist_pred": "loss_dist_pred",
    "noise_pred": "loss_noise_pred",
    "dist_loss": "loss_dist",
    "diffusion_loss": "loss_diffusion",
    "loss": "loss_total",
}


def loss_and_grads(params, ref):
    method = get_method("nomad_ft")
    b, c, h, w = ref["in_obs_img"].shape
    obs = jnp.asarray(ref["in_obs_img"].reshape(b, c // 3, 3, h, w).transpose(0, 1, 3, 4, 2))
    goal = jnp.asarray(ref["in_goal_img"].transpose(0, 2, 3, 1))

    def fn(params):
        return loss_terms(
            method, CONFIG, params, obs, goal, None,
            jnp.asarray(ref["loss_in_actions"]), jnp.asarray(ref["loss_in_distance"]),
            jnp.asarray(ref["loss_in_action_mask"]), jnp.asarray(ref["loss_in_goal_mask"]),
            jnp.asarray(ref["loss_in_noise"]), jnp.asarray(ref["loss_in_timesteps"]),
            ddpm_schedule(CONFIG.num_diffusion_iters), NOMAD_ACTION_STATS, 1e-4, train=False,
        )

    (_, aux), grads = jax.jit(jax.value_and_grad(fn, has_aux=True))(params)
    return aux, grads


def loss_parity_rows(params, ref) -> dict[str, tuple[np.ndarray, np.ndarray, float]]:
    """name -> (ours, reference, absolute tolerance = RTOL * max |reference|)."""
    aux, grads = loss_and_grads(params, ref)
    rows = {}
    for ours, theirs in VALUES.items():
        reference = np.asarray(ref[theirs])
        rows[theirs] = (np.asarray(aux[ours]), reference, RTOL * float(np.max(np.abs(reference))))
    for name in (k for k in ref.files if k.startswith("loss_grad__")):
        key = name[len("loss_grad__"):]
        theirs = ref[name]
        tol = RTOL * float(np.max(np.abs(theirs)))
        for path, expected in to_flax(key, theirs, CONFIG.mha_num_attention_heads):
            node = grads
            for p in path:
                node = node[p]
            suffix = f"[{path[-2]}]" if key.endswith("in_proj_bias") else ""
            rows[f"{name}{suffix}"] = (np.asarray(node), expected, tol)
    return rows


@pytest.fixture(scope="module")
def rows(seed0_params, ref):
    return loss_parity_rows(seed0_params, ref)


def test_every_loss_array_and_the_13_gradients_are_compared(rows, ref):
    grads = {k.split("[")[0] for k in rows if k.startswith("loss_grad__")}
    assert len(grads) == 13 and grads == {k for k in ref.files if k.startswith("loss_grad__")}
    assert set(VALUES.values()) <= rows.keys()


def test_loss_values_and_gradients_match_reference(rows):
    for name, (ours, reference, tol) in rows.items():
        assert ours.shape == reference.shape, name
        assert float(np.max(np.abs(ours - reference))) < tol, name

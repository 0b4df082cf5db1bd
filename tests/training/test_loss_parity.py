"""The NoMaD loss and its gradients equal the reference's `train_nomad` (eval mode) on the seed-0 vectors."""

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


def rel_err(ours, theirs) -> float:
    ours, theirs = np.asarray(ours, np.float64), np.asarray(theirs, np.float64)
    assert ours.shape == theirs.shape, (ours.shape, theirs.shape)
    return float(np.max(np.abs(ours - theirs)) / max(np.max(np.abs(theirs)), 1e-12))


@pytest.fixture(scope="module")
def loss_and_grads(ref, seed0_params):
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

    (loss, aux), grads = jax.jit(jax.value_and_grad(fn, has_aux=True))(seed0_params)
    return aux, grads


@pytest.mark.parametrize(
    "ours, theirs",
    [
        ("naction", "loss_naction"),
        ("noisy_action", "loss_noisy_action"),
        ("context", "loss_obsgoal_cond"),
        ("dist_pred", "loss_dist_pred"),
        ("noise_pred", "loss_noise_pred"),
        ("dist_loss", "loss_dist"),
        ("diffusion_loss", "loss_diffusion"),
        ("loss", "loss_total"),
    ],
)
def test_loss_values_match_reference(loss_and_grads, ref, ours, theirs):
    aux, _ = loss_and_grads
    assert rel_err(aux[ours], ref[theirs]) < RTOL


def test_gradients_match_reference(loss_and_grads, ref):
    """13 gradients spread over encoders, transformer, U-Net and distance head; error relative to each
    reference gradient's largest entry (a packed attention bias is compared in its q, k and v parts)."""
    _, grads = loss_and_grads
    keys = [k[len("loss_grad__"):] for k in ref.files if k.startswith("loss_grad__")]
    assert len(keys) == 13
    for key in keys:
        theirs = ref[f"loss_grad__{key}"]
        scale = np.max(np.abs(theirs))
        for path, expected in to_flax(key, theirs, CONFIG.mha_num_attention_heads):
            node = grads
            for p in path:
                node = node[p]
            assert np.max(np.abs(np.asarray(node) - expected)) / scale < RTOL, (key, path)

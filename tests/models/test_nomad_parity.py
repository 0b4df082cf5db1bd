"""NoMaD in Flax reproduces the public PyTorch model on the seed-0 reference vectors.

The weights come from a real torch file converted by the `dcling convert` code path (conftest). Inputs are
converted NCHW -> NHWC; outputs compared within the tolerances below (the maxima reached are in PARITY.md).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from dcling_jax.models.config import NomadConfig
from dcling_jax.models.nomad import NoMaD

ATOL = 1e-4
MODEL = NoMaD(NomadConfig())


def obs_frames(ref) -> jnp.ndarray:
    """(B, 12, H, W) stacked frames -> (B, 4, H, W, 3), oldest first."""
    x = ref["in_obs_img"]
    b, c, h, w = x.shape
    return jnp.asarray(x.reshape(b, c // 3, 3, h, w).transpose(0, 1, 3, 4, 2))


def goal_image(ref) -> jnp.ndarray:
    return jnp.asarray(ref["in_goal_img"].transpose(0, 2, 3, 1))


def nhwc(a: np.ndarray) -> np.ndarray:
    return a.transpose(0, 2, 3, 1)


def max_err(a, b) -> float:
    a, b = np.asarray(a), np.asarray(b)
    assert a.shape == b.shape, (a.shape, b.shape)
    return float(np.max(np.abs(a - b)))


@pytest.fixture(scope="module")
def encoded(ref, seed0_params):
    """Encoder outputs and sown intermediates for the three goal masks."""

    @jax.jit
    def run(params, obs, goal, mask):
        return MODEL.apply(
            {"params": params}, obs, goal, mask, method=NoMaD.encode, mutable=["intermediates"]
        )

    out = {}
    for name in ("nomask", "mask", "mixed"):
        mask = jnp.asarray(ref[f"in_goal_mask_{name}"])
        out[name] = run(seed0_params, obs_frames(ref), goal_image(ref), mask)
    return out


@pytest.mark.parametrize("name", ["nomask", "mask", "mixed"])
def test_context_matches_reference(encoded, ref, name):
    context, _ = encoded[name]
    assert max_err(context, ref[f"out_obsgoal_cond_{name}"]) < ATOL


def test_efficientnet_blocks_match_reference(encoded, ref):
    inter = encoded["nomask"][1]["intermediates"]["vision_encoder"]
    obs_enc, goal_enc = inter["obs_encoder"], inter["goal_encoder"]
    # Our frame stack is sample-major (row b*T + f); the reference is frame-major. Row 0 is frame 0 of sample 0 in both.
    assert max_err(obs_enc["stem"][0][0], nhwc(ref["dbg_obs0_stem"])[0]) < ATOL
    assert max_err(goal_enc["stem"][0][0], nhwc(ref["dbg_goal0_stem"])[0]) < ATOL
    for i in range(16):
        assert max_err(obs_enc[f"block_{i:02d}"][0][0], nhwc(ref[f"dbg_obs0_block{i:02d}"])[0]) < ATOL, i
        assert max_err(goal_enc[f"block_{i:02d}"][0][0], nhwc(ref[f"dbg_goal0_block{i:02d}"])[0]) < ATOL, i


def test_features_tokens_and_transformer_match_reference(ref, seed0_params):
    obs, goal = obs_frames(ref), goal_image(ref)
    ve = {"params": seed0_params["vision_encoder"]}
    from dcling_jax.models.nomad import VisionEncoder

    enc = VisionEncoder(NomadConfig())
    b, t = obs.shape[:2]
    feats = enc.apply(ve, obs.reshape(b * t, *obs.shape[2:]), method=lambda m, x: m.obs_encoder.extract_features(x))
    # reference stack is frame-major: row f*B + b
    ref_feats = nhwc(ref["dbg_obs_features"]).reshape(t, b, 3, 3, -1).transpose(1, 0, 2, 3, 4).reshape(b * t, 3, 3, -1)
    assert max_err(feats, ref_feats) < ATOL
    goal_in = jnp.concatenate([obs[:, -1], goal], axis=-1)
    gfeats = enc.apply(ve, goal_in, method=lambda m, x: m.goal_encoder.extract_features(x))
    assert max_err(gfeats, nhwc(ref["dbg_goal_features"])) < ATOL
    tokens = enc.apply(ve, obs, goal, method=VisionEncoder.tokens)
    assert max_err(tokens[:, :4], ref["dbg_obs_tokens"]) < ATOL
    assert max_err(tokens[:, 4], ref["dbg_goal_token"]) < ATOL
    for name in ("nomask", "mask"):
        _, inter = enc.apply(ve, tokens, jnp.asarray(ref[f"in_goal_mask_{name}"]), method=VisionEncoder.pool, mutable=["intermediates"])
        sa_out = inter["intermediates"]["sa_out"][0]
        rows = 5 if name == "nomask" else 4  # a masked goal token's own output is discarded by the reference
        assert max_err(sa_out[:, :rows], ref[f"dbg_sa_out_{name}"][:, :rows]) < ATOL


def test_unet_matches_reference_vector_and_scalar_timestep(ref, seed0_params):
    args = (jnp.asarray(ref["unet_in_sample"]), jnp.asarray(ref["unet_in_timesteps"]), jnp.asarray(ref["unet_in_global_cond"]))
    out, inter = MODEL.apply({"params": seed0_params}, *args, method=NoMaD.predict_noise, mutable=["intermediates"])
    assert max_err(out, ref["unet_out"]) < ATOL
    time_emb = inter["intermediates"]["noise_pred_net"]["time_emb"][0]
    assert max_err(time_emb, ref["unet_dbg_time_emb"]) < ATOL
    scalar = MODEL.apply({"params": seed0_params}, args[0], jnp.asarray(ref["unet_in_scalar_timestep"]), args[2], method=NoMaD.predict_noise)
    assert max_err(scalar, ref["unet_out_scalar_t"]) < ATOL


def test_distance_head_and_localisation_match_reference(ref, seed0_params):
    for name in ("nomask", "mask"):
        dist = MODEL.apply({"params": seed0_params}, jnp.asarray(ref[f"out_obsgoal_cond_{name}"]), method=NoMaD.predict_distance)
        assert max_err(dist, ref[f"dist_out_{name}"]) < ATOL
    obs = jnp.repeat(obs_frames(ref)[:1], 2, axis=0)
    cond = MODEL.apply({"params": seed0_params}, obs, goal_image(ref), jnp.zeros(2, jnp.int32), method=NoMaD.encode)
    assert max_err(cond, ref["loc_obsgoal_cond"]) < ATOL
    dists = MODEL.apply({"params": seed0_params}, cond, method=NoMaD.predict_distance)
    assert max_err(dists, ref["loc_dists"].reshape(dists.shape)) < ATOL


@pytest.mark.parametrize("mask_dtype", [jnp.bool_, jnp.int32, jnp.float32])
def test_goal_mask_dtypes_agree(ref, seed0_params, mask_dtype):
    mask = jnp.asarray(ref["in_goal_mask_mixed"]).astype(mask_dtype)
    cond = MODEL.apply({"params": seed0_params}, obs_frames(ref), goal_image(ref), mask, method=NoMaD.encode)
    assert max_err(cond, ref["out_obsgoal_cond_mixed"]) < ATOL


def test_masked_goal_context_ignores_the_goal_image(ref, seed0_params):
    obs = obs_frames(ref)
    mask = jnp.ones(2, jnp.int32)
    a = MODEL.apply({"params": seed0_params}, obs, goal_image(ref), mask, method=NoMaD.encode)
    b = MODEL.apply({"params": seed0_params}, obs, -goal_image(ref), mask, method=NoMaD.encode)
    np.testing.assert_array_equal(np.asarray(a), np.asarray(b))

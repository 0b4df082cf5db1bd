"""NoMaD in Flax reproduces the public PyTorch model on the seed-0 reference vectors.

The weights come from a real torch file converted by the `dcling convert` code path (conftest). One jitted
function computes every compared array: a single `encode` on a batch of 8 (the reference's inputs under the
goal masks nomask / mask / mixed, then the localisation pair: observation 0 twice against both goals, mask 0),
with the EfficientNet features and pooled features, the tokens, the transformer input and output captured on
the way; the U-Net with per-sample and scalar timesteps; the distance head. Inputs are converted NCHW -> NHWC.

`nomad_parity_rows(params, ref)` returns name -> (ours, reference, tolerance) for every array (also used by
`experiments/parity_report.py`, which writes the maxima reached to PARITY.md). Tolerances are absolute and set
a safe factor above the error reached on CPU, never above 1e-4.
"""

from __future__ import annotations

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from dcling_jax.models.config import NomadConfig
from dcling_jax.models.nomad import NoMaD, VisionEncoder
from dcling_jax.nn.efficientnet import EfficientNet
from dcling_jax.nn.transformer import TransformerEncoder

CONFIG = NomadConfig()
MODEL = NoMaD(CONFIG)
MASKS = ("nomask", "mask", "mixed")
NUM_BLOCKS = 16
B = 2
T = CONFIG.num_obs_frames

# Set 4x or more above the maximum reached on CPU (PARITY.md), in 1-2-5 steps; the error grows with depth.
TOLERANCES = {
    **{f"dbg_{enc}0_stem": 1e-5 for enc in ("obs", "goal")},
    **{f"dbg_{enc}0_block{i:02d}": 5e-5 if i < 6 else 1e-4 for enc in ("obs", "goal") for i in range(NUM_BLOCKS)},
    "dbg_obs_features": 5e-5,
    "dbg_goal_features": 5e-5,
    "dbg_obs_pooled": 2e-5,
    "dbg_goal_pooled": 2e-5,
    "dbg_obs_tokens": 1e-5,
    "dbg_goal_token": 1e-5,
    "dbg_tokens_pe": 1e-5,
    "dbg_sa_out_nomask": 5e-5,
    "dbg_sa_out_mask": 5e-5,
    **{f"out_obsgoal_cond_{m}": 2e-5 for m in MASKS},
    "unet_dbg_time_emb": 1e-5,
    "unet_out": 2e-5,
    "unet_out_scalar_t": 1e-5,
    "dist_out_nomask": 1e-5,
    "dist_out_mask": 1e-5,
    "loc_obsgoal_cond": 2e-5,
    "loc_dists": 5e-6,
}


def obs_frames(ref) -> np.ndarray:
    """(B, 12, H, W) stacked frames -> (B, 4, H, W, 3), oldest first."""
    x = ref["in_obs_img"]
    b, c, h, w = x.shape
    return x.reshape(b, c // 3, 3, h, w).transpose(0, 1, 3, 4, 2)


def goal_image(ref) -> np.ndarray:
    return ref["in_goal_img"].transpose(0, 2, 3, 1)


def nhwc(a: np.ndarray) -> np.ndarray:
    return a.transpose(0, 2, 3, 1)


def _captured(module: nn.Module, method: str) -> bool:
    """What `encode` records besides its sown intermediates: the EfficientNet features and pooled features and
    the tokens."""
    if isinstance(module, EfficientNet):
        return method in ("extract_features", "__call__")
    return isinstance(module, VisionEncoder) and method == "tokens"


def _sample_major(stack: jax.Array) -> jax.Array:
    """Our obs stack (row b*T + f) of the first B samples -> the reference's frame-major order (row f*B + b)."""
    rows = stack[: B * T]
    return rows.reshape(B, T, *rows.shape[1:]).swapaxes(0, 1).reshape(B * T, *rows.shape[1:])


@jax.jit
def _forward(params, obs, goal, masks, unet_sample, unet_timesteps, unet_scalar_timestep, unet_cond, ref_contexts):
    variables = {"params": params}
    loc_obs = jnp.repeat(obs[:1], B, axis=0)
    batch_obs = jnp.concatenate([obs] * len(MASKS) + [loc_obs])
    batch_goal = jnp.concatenate([goal] * (len(MASKS) + 1))
    batch_mask = jnp.concatenate([*masks, jnp.zeros(B, jnp.int32)])

    transformer_inputs = []

    def record_transformer_input(next_fun, args, kwargs, context):
        if isinstance(context.module, TransformerEncoder) and context.method_name == "__call__":
            transformer_inputs.append(args[0])
        return next_fun(*args, **kwargs)

    with nn.intercept_methods(record_transformer_input):
        contexts, state = MODEL.apply(
            variables, batch_obs, batch_goal, batch_mask, method=NoMaD.encode,
            mutable=["intermediates"], capture_intermediates=_captured,
        )
    inter = state["intermediates"]["vision_encoder"]
    obs_enc, goal_enc = inter["obs_encoder"], inter["goal_encoder"]
    tokens = inter["tokens"][0]
    sa_out = inter["sa_out"][0]

    out = {
        "dbg_obs0_stem": obs_enc["stem"][0][0],
        "dbg_goal0_stem": goal_enc["stem"][0][0],
        **{f"dbg_obs0_block{i:02d}": obs_enc[f"block_{i:02d}"][0][0] for i in range(NUM_BLOCKS)},
        **{f"dbg_goal0_block{i:02d}": goal_enc[f"block_{i:02d}"][0][0] for i in range(NUM_BLOCKS)},
        "dbg_obs_features": _sample_major(obs_enc["extract_features"][0]),
        "dbg_goal_features": goal_enc["extract_features"][0][:B],
        "dbg_obs_pooled": _sample_major(obs_enc["__call__"][0]),
        "dbg_goal_pooled": goal_enc["__call__"][0][:B],
        "dbg_obs_tokens": tokens[:B, :T],
        "dbg_goal_token": tokens[:B, T],
        "dbg_tokens_pe": transformer_inputs[0][:B],
        "dbg_sa_out_nomask": sa_out[:B],
        # A masked goal token's own output is discarded by the reference: compare the obs rows only.
        "dbg_sa_out_mask": sa_out[B : 2 * B, :T],
        **{f"out_obsgoal_cond_{m}": contexts[i * B : (i + 1) * B] for i, m in enumerate(MASKS)},
        "loc_obsgoal_cond": contexts[len(MASKS) * B :],
    }
    out["loc_dists"] = MODEL.apply(variables, out["loc_obsgoal_cond"], method=NoMaD.predict_distance)[:, 0]
    for name, context in zip(("nomask", "mask"), ref_contexts):
        out[f"dist_out_{name}"] = MODEL.apply(variables, context, method=NoMaD.predict_distance)
    out["unet_out"], unet_state = MODEL.apply(
        variables, unet_sample, unet_timesteps, unet_cond, method=NoMaD.predict_noise, mutable=["intermediates"]
    )
    out["unet_dbg_time_emb"] = unet_state["intermediates"]["noise_pred_net"]["time_emb"][0]
    out["unet_out_scalar_t"] = MODEL.apply(
        variables, unet_sample, unet_scalar_timestep, unet_cond, method=NoMaD.predict_noise
    )

    # Checks beyond the reference arrays, on the same tokens: the mask's dtype does not matter, and a hidden
    # goal's token (hence the goal image) does not change the context at all.
    def pool(tokens, mask):
        return MODEL.apply(variables, tokens, mask, method=lambda m, x, k: m.vision_encoder.pool(x, k))

    mixed = masks[2]
    out["mask_dtypes"] = jnp.stack([pool(tokens[:B], mixed.astype(d)) for d in (jnp.bool_, jnp.int32, jnp.float32)])
    hidden = jnp.ones(B, jnp.int32)
    other_goal = tokens[:B].at[:, T].set(3.0 - 2.0 * tokens[:B, T])
    out["hidden_goal_pair"] = jnp.stack([pool(tokens[:B], hidden), pool(other_goal, hidden)])
    return out


def nomad_outputs(params, ref) -> dict[str, np.ndarray]:
    """Every array of the port compared below, computed by one jitted call, in the reference's layouts."""
    out = _forward(
        params,
        jnp.asarray(obs_frames(ref)),
        jnp.asarray(goal_image(ref)),
        tuple(jnp.asarray(ref[f"in_goal_mask_{m}"]).astype(jnp.int32) for m in MASKS),
        jnp.asarray(ref["unet_in_sample"]),
        jnp.asarray(ref["unet_in_timesteps"]),
        jnp.asarray(ref["unet_in_scalar_timestep"]),
        jnp.asarray(ref["unet_in_global_cond"]),
        (jnp.asarray(ref["out_obsgoal_cond_nomask"]), jnp.asarray(ref["out_obsgoal_cond_mask"])),
    )
    return {k: np.asarray(v) for k, v in out.items()}


def reference_array(ref, name: str) -> np.ndarray:
    """The reference value of `name`, in the layout `nomad_outputs` uses (NHWC, the obs rows of a masked sa_out)."""
    value = ref[name]
    if name.startswith(("dbg_obs0_", "dbg_goal0_")):
        return nhwc(value)[0]
    if name.endswith("_features"):
        return nhwc(value)
    if name == "dbg_sa_out_mask":
        return value[:, :T]
    return value


def nomad_parity_rows(params, ref, outputs: dict | None = None) -> dict[str, tuple[np.ndarray, np.ndarray, float]]:
    """name -> (ours, reference, absolute tolerance) for every reference array of the forward pass."""
    outputs = nomad_outputs(params, ref) if outputs is None else outputs
    return {name: (outputs[name], reference_array(ref, name), tol) for name, tol in TOLERANCES.items()}


def max_abs_error(ours: np.ndarray, reference: np.ndarray) -> float:
    ours, reference = np.asarray(ours), np.asarray(reference)
    assert ours.shape == reference.shape, (ours.shape, reference.shape)
    return float(np.max(np.abs(ours.astype(np.float64) - reference.astype(np.float64))))


@pytest.fixture(scope="module")
def outputs(seed0_params, ref):
    return nomad_outputs(seed0_params, ref)


@pytest.fixture(scope="module")
def rows(seed0_params, ref, outputs):
    return nomad_parity_rows(seed0_params, ref, outputs)


@pytest.mark.parametrize("name", list(TOLERANCES))
def test_matches_reference(rows, name):
    ours, reference, tol = rows[name]
    assert max_abs_error(ours, reference) < tol


def test_every_reference_activation_is_compared(ref):
    debug = {k for k in ref.files if k.startswith(("dbg_", "out_", "unet_", "dist_", "loc_"))}
    inputs = {k for k in debug if k.startswith("unet_in_")} | {"dbg_pos_enc"}
    assert debug - inputs == set(TOLERANCES)


def test_goal_mask_dtypes_agree(outputs, ref):
    by_dtype = outputs["mask_dtypes"]
    np.testing.assert_array_equal(by_dtype[0], by_dtype[1])
    np.testing.assert_array_equal(by_dtype[0], by_dtype[2])
    assert max_abs_error(by_dtype[0], ref["out_obsgoal_cond_mixed"]) < TOLERANCES["out_obsgoal_cond_mixed"]


def test_masked_goal_context_ignores_the_goal_token(outputs):
    same_tokens, other_goal = outputs["hidden_goal_pair"]
    np.testing.assert_array_equal(same_tokens, other_goal)

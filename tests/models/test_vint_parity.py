"""ViNT in Flax reproduces the public PyTorch model on the seed-0 reference vectors (tests/reference/vint_*).

The weights follow the reference rule (conftest.reference_state_dict) and go through the converter's layout
(`convert.nfm_layout`), whose every shape is checked against a fresh `init`. One jitted function computes every
compared array in eval mode: the stem and each MBConv block of stack row 0 (frame 0 of sample 0) and of the goal
encoder for sample 0, both encoders' features and pooled features (the observation stack in the reference's
frame-major order), the tokens, the transformer's input and each layer's output, the MLP's pre-activations, the
raw and post-processed actions and the distance. The same with non-trivial BatchNorm statistics (`bnstats_*`),
and the public loss block in eval mode with its 16 recorded gradients. Inputs are converted NCHW -> NHWC.
"""

from __future__ import annotations

import flax.linen as nn
import jax
import numpy as np
import pytest

from convert.nfm_layout import state_dict_to_variables, vint_to_flax
from dcling_jax.models.config import ViNTConfig
from dcling_jax.models.vint import ViNT
from dcling_jax.nn.efficientnet import EfficientNet
from dcling_jax.nn.transformer import TransformerEncoderLayer
from tests.conftest import REFERENCE, reference_state_dict
from tests.helpers.nfm import loss_and_grads, reference_inputs, shape_mismatches

CONFIG = ViNTConfig()
MODEL = ViNT(CONFIG)
ALPHA = 0.5  # vint.yaml
B, T = 2, CONFIG.num_obs_frames
NUM_BLOCKS, NUM_LAYERS = 16, CONFIG.mha_num_attention_layers

# 4x or more above the maximum reached on CPU, in 1-2-5 steps (measured maxima in PARITY.md).
TOLERANCES = {
    **{f"dbg_{e}0_stem": 1e-5 for e in ("obs", "goal")},
    **{f"dbg_{e}0_block{i:02d}": 2e-5 if i < 6 else 5e-5 for e in ("obs", "goal") for i in range(NUM_BLOCKS)},
    **{f"dbg_{e}_{k}": 2e-5 for e in ("obs", "goal") for k in ("features", "pooled")},
    "dbg_obs_tokens": 1e-5, "dbg_goal_token": 1e-5, "dbg_tokens_pe": 1e-5,
    **{f"dbg_sa_layer{i}_out": 2e-5 for i in range(NUM_LAYERS)}, "dbg_sa_out": 2e-5,
    **{f"dbg_dec_lin{i}_pre_relu": 5e-5 for i in range(5)}, "dbg_final_repr": 1e-5,
    "dbg_action_raw": 1e-5, "out_dist_pred": 1e-5, "out_action_pred": 2e-5,
}
BNSTATS = ("out_dist_pred", "out_action_pred", "dbg_obs0_stem", "dbg_goal0_stem", "dbg_obs_pooled", "dbg_goal_pooled")
LOSS_RTOL = 1e-4  # of each array's largest entry


@pytest.fixture(scope="module")
def ref():
    return np.load(REFERENCE / "vint_vectors_seed0.npz")


def variables(bnstats: bool = False) -> dict:
    return state_dict_to_variables(reference_state_dict(model="vint", bnstats=bnstats), "vint", "reference")[0]


def _captured(module: nn.Module, method: str) -> bool:
    if isinstance(module, EfficientNet):
        return method in ("extract_features", "__call__")
    return isinstance(module, TransformerEncoderLayer) and method == "__call__"


def _frame_major(stack: jax.Array) -> jax.Array:
    """Our observation stack (row b*T + f) -> the reference's (row f*B + b)."""
    return stack.reshape(B, T, *stack.shape[1:]).swapaxes(0, 1).reshape(B * T, *stack.shape[1:])


@jax.jit
def _forward(variables, obs, goal):
    (distance, actions), state = MODEL.apply(variables, obs, goal, mutable=["intermediates"], capture_intermediates=_captured)
    inter = state["intermediates"]
    obs_enc, goal_enc, decoder = inter["obs_encoder"], inter["goal_encoder"], inter["decoder"]
    out = {
        "dbg_obs0_stem": obs_enc["stem"][0][:1], "dbg_goal0_stem": goal_enc["stem"][0][:1],
        **{f"dbg_obs0_block{i:02d}": obs_enc[f"block_{i:02d}"][0][:1] for i in range(NUM_BLOCKS)},
        **{f"dbg_goal0_block{i:02d}": goal_enc[f"block_{i:02d}"][0][:1] for i in range(NUM_BLOCKS)},
        "dbg_obs_features": _frame_major(obs_enc["extract_features"][0]), "dbg_goal_features": goal_enc["extract_features"][0],
        "dbg_obs_pooled": _frame_major(obs_enc["__call__"][0]), "dbg_goal_pooled": goal_enc["__call__"][0],
        "dbg_obs_tokens": inter["tokens"][0][:, :T], "dbg_goal_token": inter["tokens"][0][:, T],
        "dbg_tokens_pe": decoder["tokens_pe"][0],
        **{f"dbg_sa_layer{i}_out": decoder["sa_decoder"][f"layers_{i}"]["__call__"][0] for i in range(NUM_LAYERS)},
        "dbg_sa_out": decoder["sa_out"][0],
        **{f"dbg_dec_lin{i}_pre_relu": decoder[f"lin{i}_pre_relu"][0] for i in range(5)},
        "dbg_action_raw": inter["action_raw"][0], "out_dist_pred": distance, "out_action_pred": actions,
    }
    out["dbg_final_repr"] = jax.nn.relu(out["dbg_dec_lin4_pre_relu"])
    return out


def _reference_layout(value: np.ndarray) -> np.ndarray:
    return value.transpose(0, 3, 1, 2) if value.ndim == 4 else value  # NHWC -> the reference's NCHW


def vint_parity_rows(ref=None) -> dict[str, tuple[np.ndarray, np.ndarray, float]]:
    """name -> (ours, reference, absolute tolerance): eval mode, and eval mode with the `bnstats` statistics (also
    used by experiments/parity_report.py)."""
    ref = np.load(REFERENCE / "vint_vectors_seed0.npz") if ref is None else ref
    obs, goal = reference_inputs(ref)
    out = jax.device_get(_forward(variables(), obs, goal))
    rows = {name: (_reference_layout(out[name]), ref[name], tol) for name, tol in TOLERANCES.items()}
    out = jax.device_get(_forward(variables(bnstats=True), obs, goal))
    rows |= {f"bnstats_{n}": (_reference_layout(out[n]), ref[f"bnstats_{n}"], TOLERANCES[n]) for n in BNSTATS}
    return rows


def vint_loss_parity_rows(ref=None) -> dict[str, tuple[np.ndarray, np.ndarray, float]]:
    """name -> (ours, reference, tolerance LOSS_RTOL x max |reference|): the loss block's predictions, every loss
    term and each recorded gradient (an attention in_proj split into query / key / value)."""
    ref = np.load(REFERENCE / "vint_vectors_seed0.npz") if ref is None else ref
    terms, distance, actions, grads = loss_and_grads(MODEL, ALPHA, variables(), ref)
    rows = {}
    ours = {"loss_dist_pred": distance, "loss_action_pred": actions} | {f"loss_{k}": v for k, v in terms.items()}
    for name, value in ours.items():
        rows[name] = (np.asarray(value), ref[name], LOSS_RTOL * float(np.abs(ref[name]).max()))
    for name in (k for k in ref.files if k.startswith("loss_grad__")):
        tol = LOSS_RTOL * float(np.abs(ref[name]).max())
        for _, path, expected in vint_to_flax(name[len("loss_grad__"):], ref[name], CONFIG.mha_num_attention_heads):
            node = grads
            for p in path:
                node = node[p]
            suffix = f"[{path[-2]}]" if name.endswith("in_proj_bias") else ""
            rows[name + suffix] = (np.asarray(node), expected, tol)
    return rows


def test_converted_variables_have_the_shapes_of_a_fresh_init():
    assert shape_mismatches(MODEL, variables(), CONFIG) == []


def test_every_reference_array_within_tolerance(ref):
    rows = vint_parity_rows(ref)
    assert len(rows) == len(TOLERANCES) + len(BNSTATS)
    for name, (ours, theirs, tolerance) in rows.items():
        np.testing.assert_allclose(ours, theirs, rtol=0, atol=tolerance, err_msg=name)
    for name in BNSTATS:  # the statistics matter
        assert np.abs(ref[f"bnstats_{name}"] - ref[name]).max() > 100 * TOLERANCES[name], name


@pytest.mark.slow  # the full ViNT's gradient compiles for about a minute; CI runs it after the default set
def test_the_loss_block_and_its_gradients_match_the_reference(ref):
    rows = vint_loss_parity_rows(ref)
    assert len({k.split("[")[0] for k in rows if k.startswith("loss_grad__")}) == 16
    for name, (ours, theirs, tolerance) in rows.items():
        np.testing.assert_allclose(ours, theirs, rtol=0, atol=tolerance, err_msg=name)

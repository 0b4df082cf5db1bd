"""GNM in Flax reproduces the public PyTorch model on the seed-0 reference vectors (tests/reference/gnm_*).

The weights follow the reference rule (conftest.reference_state_dict) and go through the converter's layout
(`convert.nfm_layout`), whose every shape is checked against a fresh `init`. One jitted function computes every
compared array in eval mode: each MobileNetV2 feature of sample 0, the encoders' features, pooled features and
encodings, the MLP's input and output, the raw and the post-processed actions and the distance. The same with the
reference's non-trivial BatchNorm statistics (`bnstats_*`), and one forward in train mode (`trainbn_*`: batch
statistics, and the running statistics torch leaves after it). The loss block: the public `_compute_losses` in
eval mode with its 13 recorded gradients, computed in float64 (see `float64`). Inputs are converted NCHW ->
NHWC.

Tolerances are absolute, set a safe factor above the error reached on CPU (PARITY.md).
"""

from __future__ import annotations

import jax
import numpy as np
import pytest

from convert.nfm_layout import gnm_to_flax, state_dict_to_variables
from dcling_jax.models.config import GNMConfig
from dcling_jax.models.gnm import GNM
from tests.conftest import REFERENCE, reference_state_dict
from tests.helpers.nfm import loss_and_grads, reference_inputs, shape_mismatches

CONFIG = GNMConfig()
MODEL = GNM(CONFIG)
ALPHA = 0.5  # gnm.yaml
FEATURES = 19
ENCODERS = {"obs": "obs_mobilenet", "goal": "goal_mobilenet"}

# 4x or more above the maximum reached on CPU (2.6e-6 / 4.8e-6 on the stems' ReLU6 outputs up to 6, at most
# 6e-7 on every later array, 1e-7 on the distance), in 1-2-5 steps.
TOLERANCES = {
    **{f"dbg_{e}0_feat{i:02d}": 2e-5 if i < 2 else 5e-6 for e in ENCODERS for i in range(FEATURES)},
    **{f"dbg_{e}_{k}": 5e-6 for e in ENCODERS for k in ("features", "pooled", "encoding")},
    "dbg_z_in": 5e-6, "dbg_z": 5e-6, "dbg_action_raw": 5e-6,
    "out_dist_pred": 1e-6, "out_action_pred": 5e-6,
}
# Train mode normalises the last layers with the statistics of 2 samples x 2 x 3 positions, which amplifies
# float32 rounding: 3.4e-6 on the distance, 1.1e-5 on the waypoints, 5.3e-5 on the unit heading vector, 1.5e-5 on
# the updated running statistics (unbiased batch variance).
TRAIN_TOLERANCES = {"distance": 2e-5, "waypoints": 5e-5, "heading": 5e-4, "statistics": 1e-4}


@pytest.fixture(scope="module")
def ref():
    return np.load(REFERENCE / "gnm_vectors_seed0.npz")


def variables(bnstats: bool = False) -> dict:
    return state_dict_to_variables(reference_state_dict(model="gnm", bnstats=bnstats), "gnm", "reference")[0]


@jax.jit
def _forward(variables, obs, goal):
    (distance, actions), state = MODEL.apply(variables, obs, goal, mutable=["intermediates"])
    inter = state["intermediates"]
    out = {"out_dist_pred": distance, "out_action_pred": actions}
    for name, encoder in ENCODERS.items():
        out |= {f"dbg_{name}0_feat{i:02d}": inter[encoder][f"feat{i:02d}"][0][:1] for i in range(FEATURES)}
        out[f"dbg_{name}_features"] = inter[encoder][f"feat{FEATURES - 1:02d}"][0]
    for key in ("obs_pooled", "goal_pooled", "obs_encoding", "goal_encoding", "z_in", "z", "action_raw"):
        out[f"dbg_{key}"] = inter[key][0]
    return out


@jax.jit
def _train_forward(variables, obs, goal):
    (distance, actions), state = MODEL.apply(variables, obs, goal, train=True, mutable=["batch_stats"])
    return distance, actions, state["batch_stats"]


def _reference_layout(name: str, value: np.ndarray) -> np.ndarray:
    return value.transpose(0, 3, 1, 2) if value.ndim == 4 else value  # NHWC -> the reference's NCHW


def test_converted_variables_have_the_shapes_of_a_fresh_init():
    assert shape_mismatches(MODEL, variables(), CONFIG) == []


BNSTATS = ("out_dist_pred", "out_action_pred", "dbg_obs0_feat00", "dbg_goal0_feat00", "dbg_obs_pooled", "dbg_goal_pooled")
TRAIN_STATISTICS = {"obs_mobilenet.0.1": ("obs_mobilenet", "features_0", "bn"),
                    "goal_mobilenet.18.1": ("goal_mobilenet", "features_18", "bn")}


def gnm_parity_rows(ref=None) -> dict[str, tuple[np.ndarray, np.ndarray, float]]:
    """name -> (ours, reference, absolute tolerance) for every compared array: eval mode, eval mode with the
    `bnstats` statistics, train mode (also used by experiments/parity_report.py)."""
    ref = np.load(REFERENCE / "gnm_vectors_seed0.npz") if ref is None else ref
    obs, goal = reference_inputs(ref)
    out = jax.device_get(_forward(variables(), obs, goal))
    rows = {name: (_reference_layout(name, out[name]), ref[name], tol) for name, tol in TOLERANCES.items()}
    out = jax.device_get(_forward(variables(bnstats=True), obs, goal))
    rows |= {f"bnstats_{name}": (_reference_layout(name, out[name]), ref[f"bnstats_{name}"], TOLERANCES[name])
             for name in BNSTATS}
    distance, actions, stats = jax.device_get(_train_forward(variables(), obs, goal))
    expected = ref["trainbn_action_pred"]
    rows["trainbn_dist_pred"] = (distance, ref["trainbn_dist_pred"], TRAIN_TOLERANCES["distance"])
    rows["trainbn_action_pred (waypoints)"] = (actions[..., :2], expected[..., :2], TRAIN_TOLERANCES["waypoints"])
    rows["trainbn_action_pred (heading)"] = (actions[..., 2:], expected[..., 2:], TRAIN_TOLERANCES["heading"])
    for torch_name, path in TRAIN_STATISTICS.items():
        node = stats
        for p in path:
            node = node[p]
        for ours, theirs in (("mean", "running_mean"), ("var", "running_var")):
            key = f"trainbn_{theirs}__{torch_name}"
            rows[key] = (node[ours], ref[key], TRAIN_TOLERANCES["statistics"])
    return rows


def test_every_reference_array_within_tolerance(ref):
    rows = gnm_parity_rows(ref)
    assert len(rows) == len(TOLERANCES) + len(BNSTATS) + 3 + 2 * len(TRAIN_STATISTICS)
    for name, (ours, theirs, tolerance) in rows.items():
        np.testing.assert_allclose(ours, theirs, rtol=0, atol=tolerance, err_msg=name)


def test_the_variants_differ_from_the_eval_outputs(ref):
    """The bnstats and train-mode rows test something: their references are far from the eval arrays."""
    for name in BNSTATS:
        assert np.abs(ref[f"bnstats_{name}"] - ref[name]).max() > 100 * TOLERANCES[name], name
    assert np.abs(ref["trainbn_action_pred"] - ref["out_action_pred"]).max() > 100 * TRAIN_TOLERANCES["heading"]
    for torch_name in TRAIN_STATISTICS:  # moved away from the constructor's 0 and 1
        assert np.abs(ref[f"trainbn_running_mean__{torch_name}"]).max() > 0.01
        assert np.abs(ref[f"trainbn_running_var__{torch_name}"] - 1.0).max() > 0.01


LOSS_RTOL = 2e-5  # of each array's largest entry; at most 1.6e-6 reached (the action head's gradients)


def float64(a):
    """float32 arrays -> float64, the rest as they are. The loss block runs in float64: on the reference inputs
    two of the goal encoder's pre-activations lie within 1e-6 of ReLU6's kink at 0 (features_1 and features_4,
    depthwise), where float32 rounding decides the side, and so whether a gradient passes. On one CPU ours agreed
    with the reference's float32 run (5e-9 on goal_mobilenet.0.0.weight); on another (AMD EPYC, AVX-512) one mask
    flipped and that gradient moved by 1.5e-5 of its 2e-3. In float64 each side is the exact computation's, which
    the reference's float32 run also took (2e-9 from ours)."""
    return np.asarray(a, np.float64) if np.asarray(a).dtype == np.float32 else a


def gnm_loss_parity_rows(ref=None) -> dict[str, tuple[np.ndarray, np.ndarray, float]]:
    """name -> (ours, reference, tolerance LOSS_RTOL x max |reference|): the loss block's predictions, every
    loss term and the 13 gradients the reference records."""
    ref = np.load(REFERENCE / "gnm_vectors_seed0.npz") if ref is None else ref
    weights = jax.tree.map(float64, variables())
    inputs = {k: float64(ref[k]) for k in ref.files if k.startswith(("in_", "loss_in_"))}
    with jax.enable_x64(True):
        terms, distance, actions, grads = loss_and_grads(MODEL, ALPHA, weights, inputs)
    ours = {"loss_dist_pred": distance, "loss_action_pred": actions} | {f"loss_{k}": v for k, v in terms.items()}
    for name in (k for k in ref.files if k.startswith("loss_grad__")):
        key = name[len("loss_grad__"):]
        ((_, path, _),) = gnm_to_flax(key, ref[name])
        node = grads
        for p in path:
            node = node[p]
        ours[name] = np.asarray(node).transpose(3, 2, 0, 1) if node.ndim == 4 else (node.T if node.ndim == 2 else node)
    return {name: (np.asarray(value), ref[name], LOSS_RTOL * float(np.abs(ref[name]).max())) for name, value in ours.items()}


def test_the_loss_block_and_its_gradients_match_the_reference(ref):
    rows = gnm_loss_parity_rows(ref)
    assert sum(k.startswith("loss_grad__") for k in rows) == 13
    assert float(ref["loss_total_loss"]) != pytest.approx(float(ref["loss_action_loss"]))  # both terms count
    for name, (ours, theirs, tolerance) in rows.items():
        np.testing.assert_allclose(ours, theirs, rtol=0, atol=tolerance, err_msg=name)

"""`dcling convert` of the public ViNT and GNM training checkpoints (real torch files in the public format) into
model checkpoints, and `dcling export-torch` back: every tensor bitwise, in order, loadable with strict=True; the
converted variables compute the reference outputs; hostile and mistaken files are refused and run nothing."""

import json

import numpy as np
import pytest
import torch

from convert.torch_nomad import ConversionError
from dcling_jax.cli import main as dcling
from tests.conftest import REFERENCE, reference_state_dict
from tests.helpers.public_checkpoints import PUBLIC_CLASSES, public_model, save_public_checkpoint
from tests.test_safe_pickle import Payload


@pytest.mark.parametrize("model, data_parallel", [("vint", False), ("gnm", True)])
def test_a_public_checkpoint_converts_and_exports_back_bitwise(model, data_parallel, tmp_path, capsys):
    state = reference_state_dict(model=model, bnstats=True)
    path, out, back = tmp_path / f"{model}.pth", tmp_path / "ckpt", tmp_path / "back.pth"
    saved = save_public_checkpoint(path, state, model, data_parallel)
    assert dcling(["convert", str(path), str(out)]) == 0
    printed = capsys.readouterr().out
    module_name, class_name = PUBLIC_CLASSES[model]
    assert f"found a {class_name} training checkpoint ({module_name}.{class_name}, {len(state)} state_dict entries" in printed
    assert json.loads((out / "model.json").read_text())["model"] == model

    assert dcling(["export-torch", str(out), str(back)]) == 0
    written = torch.load(back, weights_only=True)
    assert list(written) == list(saved)
    for key, value in saved.items():
        assert written[key].numpy().dtype == value.dtype and tuple(written[key].shape) == value.shape, key
        np.testing.assert_array_equal(written[key].numpy(), value, err_msg=key)
    _, fresh = public_model({k: np.zeros_like(v) for k, v in saved.items()}, model)
    result = fresh.load_state_dict(written, strict=True)
    assert not result.missing_keys and not result.unexpected_keys


def test_the_converted_gnm_computes_the_reference_outputs(tmp_path):
    import jax

    from dcling_jax.models.gnm import GNM
    from dcling_jax.models.store import load_model
    from tests.helpers.nfm import reference_inputs

    path = tmp_path / "gnm_large.pth"
    save_public_checkpoint(path, reference_state_dict(model="gnm", bnstats=True), "gnm")
    assert dcling(["convert", str(path), str(tmp_path / "ckpt"), "--model", "gnm"]) == 0
    variables, meta = load_model(tmp_path / "ckpt")
    assert set(variables) == {"params", "batch_stats"} and meta.model == "gnm" and meta.method == "gnm"
    ref = np.load(REFERENCE / "gnm_vectors_seed0.npz")
    obs, goal = reference_inputs(ref)
    distance, actions = jax.jit(GNM(meta.config).apply)(variables, obs, goal)
    # the parity tests' tolerances (tests/models/test_gnm_parity.py), on the BatchNorm statistics the file holds
    np.testing.assert_allclose(distance, ref["bnstats_out_dist_pred"], atol=1e-6, rtol=0)
    np.testing.assert_allclose(actions, ref["bnstats_out_action_pred"], atol=5e-6, rtol=0)


def test_a_nomad_file_passed_as_vint_is_refused(seed0_pth, tmp_path, capsys):
    out = tmp_path / "ckpt"
    assert dcling(["convert", str(seed0_pth), str(out), "--model", "vint"]) == 2
    err = capsys.readouterr().err
    assert "nomad_seed0.pth: holds a NoMaD state_dict or another file, not the ViNT checkpoint asked for" in err
    assert not out.exists()


def test_a_gnm_file_passed_as_nomad_is_refused(tmp_path, capsys):
    path = tmp_path / "gnm_large.pth"
    save_public_checkpoint(path, {"linear_layers.0.weight": np.zeros((2, 2), np.float32)}, "gnm")
    assert dcling(["convert", str(path), str(tmp_path / "ckpt"), "--model", "nomad"]) == 2
    assert "holds a GNM training checkpoint, not the NoMaD checkpoint asked for" in capsys.readouterr().err


@pytest.mark.parametrize("kind", ["os.system", "exec"])
def test_a_crafted_vint_checkpoint_is_refused_and_runs_nothing(kind, tmp_path, capsys):
    # the public ViNT class, and a payload hidden in the model object's state
    path, marker = tmp_path / "vint.pth", tmp_path / "ran"
    save_public_checkpoint(path, {"dist_predictor.0.bias": np.zeros(1, np.float32)}, "vint",
                           extra_attributes={"hidden": Payload(kind, marker)})
    assert dcling(["convert", str(path), str(tmp_path / "ckpt")]) == 2
    err = capsys.readouterr().err
    assert "vint.pth: refers to" in err and "which is not allowed" in err and "nothing was run" in err
    assert not marker.exists() and not (tmp_path / "ckpt").exists()


def test_a_vint_checkpoint_that_does_not_match_names_the_keys_and_shapes(tmp_path):
    from convert.files import convert_file

    state = reference_state_dict(model="vint")
    del state["dist_predictor.0.bias"]
    state["action_predictor.0.weight"] = state["action_predictor.0.weight"][:8]
    state["extra.weight"] = np.zeros((3, 3), np.float32)
    path = tmp_path / "vint.pth"
    save_public_checkpoint(path, state, "vint")
    with pytest.raises(ConversionError) as err:
        convert_file(path, tmp_path / "ckpt")
    message = str(err.value)
    assert "vint.pth: does not match the public vint architecture (context_size 5, len_traj_pred 5" in message
    assert "1 variable(s) no entry fills: params/dist_predictor_0/bias" in message
    assert "1 unexpected entries: extra.weight (3, 3)" in message
    assert "action_predictor.0.weight (8, 32) (-> params/action_predictor_0/kernel (32, 8), expected (32, 20))" in message
    assert not (tmp_path / "ckpt").exists()


@pytest.fixture(scope="module")
def converted_gnm(tmp_path_factory):
    out = tmp_path_factory.mktemp("gnm")
    path = out / "gnm_large.pth"
    save_public_checkpoint(path, reference_state_dict(model="gnm", bnstats=True), "gnm")
    assert dcling(["convert", str(path), str(out / "ckpt")]) == 0
    return out / "ckpt"


def test_a_converted_gnm_is_a_gnm_policy_and_is_refused_as_a_nomad_init(converted_gnm):
    from dcling_jax.errors import UserError
    from dcling_jax.models.config import NomadConfig
    from dcling_jax.navigation.policy import Policy
    from dcling_jax.weights import load_init

    policy = Policy.from_checkpoint(converted_gnm)
    assert policy.method.name == "gnm" and policy.method.regresses and not policy.needs_depth
    assert set(policy.params) == {"params", "batch_stats"}
    with pytest.raises(UserError, match="holds a 'gnm' model; this run starts from a pre-trained nomad"):
        load_init(converted_gnm, NomadConfig())


@pytest.mark.slow  # the full-size GNM's compilation: 30 s on 2 cores
def test_the_converted_gnm_policy_computes_the_reference_outputs(converted_gnm):
    import jax.numpy as jnp

    from dcling_jax import sampler
    from dcling_jax.navigation.policy import Policy
    from tests.helpers.nfm import reference_inputs

    policy = Policy.from_checkpoint(converted_gnm)
    ref = np.load(REFERENCE / "gnm_vectors_seed0.npz")
    obs, goal = reference_inputs(ref)
    context, distances = sampler.encode(policy.method, policy.config, policy.params, jnp.asarray(obs), jnp.asarray(goal),
                                        jnp.zeros(2, jnp.int32))
    np.testing.assert_allclose(distances, ref["bnstats_out_dist_pred"][:, 0], atol=1e-6, rtol=0)
    np.testing.assert_allclose(context["actions"], ref["bnstats_out_action_pred"], atol=5e-6, rtol=0)

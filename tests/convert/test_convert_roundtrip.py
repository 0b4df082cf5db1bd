"""Flax -> .pth -> Flax is bitwise lossless, and the exported .pth is what the public PyTorch code loads.

The public model code is not available here, so "loads with strict=True" is checked as what strict loading
requires: exactly the reference manifest's keys, in its order, with its shapes and dtypes, in a file that
`torch.load(weights_only=True)` reads; the weights the forward pass uses equal the original file bit for bit.
"""

from __future__ import annotations

import shutil

import numpy as np
import pytest
import torch

from convert.layout import POS_ENC_KEY
from convert.torch_nomad import (
    load_state_dict,
    params_to_state_dict,
    state_dict_to_params,
)
from dcling_jax.cli import main
from dcling_jax.models.config import NomadConfig


def flat(tree, prefix=""):
    for k, v in tree.items():
        if isinstance(v, dict):
            yield from flat(v, f"{prefix}{k}/")
        else:
            yield f"{prefix}{k}", np.asarray(v)


def assert_trees_bitwise_equal(ours: dict, expected: dict) -> None:
    a, b = dict(flat(ours)), dict(flat(expected))
    assert a.keys() == b.keys()
    for path, value in b.items():
        assert a[path].dtype == value.dtype and a[path].shape == value.shape, path
        np.testing.assert_array_equal(a[path], value, err_msg=path)


def assert_matches_manifest(state, manifest) -> None:
    assert list(state) == [e["key"] for e in manifest], "keys and their order"
    for e in manifest:
        assert tuple(state[e["key"]].shape) == tuple(e["shape"]), e["key"]
        assert state[e["key"]].dtype == getattr(torch, e["dtype"]), e["key"]


@pytest.fixture(scope="module")
def exported_pth(seed0_params, tmp_path_factory):
    """The seed-0 parameters exported with `params_to_state_dict` and written with torch.save."""
    path = tmp_path_factory.mktemp("export") / "exported.pth"
    torch.save(params_to_state_dict(seed0_params, NomadConfig()), path)
    return path


def test_exported_state_dict_has_the_manifest_keys_shapes_dtypes_in_order(exported_pth, manifest):
    state = torch.load(exported_pth, map_location="cpu", weights_only=True)
    assert_matches_manifest(state, manifest)
    assert all(v.is_contiguous() for v in state.values())


def test_round_trip_flax_pth_flax_is_bitwise_identical(exported_pth, seed0_params):
    params, report = state_dict_to_params(load_state_dict(exported_pth), NomadConfig(), source=str(exported_pth))
    assert_trees_bitwise_equal(params, seed0_params)
    assert report["pos_enc_max_error"] < 1e-6


def test_exported_weights_equal_the_original_file(exported_pth, seed0_pth, manifest, ref):
    exported = torch.load(exported_pth, map_location="cpu", weights_only=True)
    original = torch.load(seed0_pth, map_location="cpu", weights_only=True)
    for e in manifest:
        if e["is_parameter"] and e["used_in_forward"]:
            assert torch.equal(exported[e["key"]], original[e["key"]]), e["key"]
    # The buffer is the sinusoid table computed by torch here; torch's float32 sin/cos differ between CPUs by
    # an ulp, so it matches the reference machine's table to rounding, not bitwise.
    np.testing.assert_allclose(exported[POS_ENC_KEY].numpy(), ref["dbg_pos_enc"].reshape(1, 5, 256), atol=3e-7, rtol=0)
    # Stored but unused: the transformer template is a copy of layer 0.
    for key in (k for k in exported if ".sa_layer." in k):
        assert torch.equal(exported[key], exported[key.replace(".sa_layer.", ".sa_encoder.layers.0.")]), key


def test_export_torch_cli_writes_a_loadable_state_dict(capsys, tmp_path, seed0_checkpoint, seed0_params, manifest):
    out = tmp_path / "nomad_export.pth"
    assert main(["export-torch", str(seed0_checkpoint), str(out)]) == 0
    assert str(out) in capsys.readouterr().out
    state = torch.load(out, map_location="cpu", weights_only=True)
    assert_matches_manifest(state, manifest)
    params, _ = state_dict_to_params(load_state_dict(out), NomadConfig(), source=str(out))
    assert_trees_bitwise_equal(params, seed0_params)

    assert main(["export-torch", str(seed0_checkpoint), str(out)]) == 2
    err = capsys.readouterr().err
    assert str(out) in err and "--force" in err
    assert main(["export-torch", str(seed0_checkpoint), str(out), "--force"]) == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == [out.name], "no temporary file left behind"


def bits(tensor: torch.Tensor) -> np.ndarray:
    return tensor.numpy().view(np.uint32)


def test_convert_then_export_torch_gives_back_every_tensor_bitwise_pos_enc_included(tmp_path, seed0_params):
    """A file made on another CPU, whose pos_enc differs from this machine's sinusoid table by an ulp in some
    entries (within the conversion's tolerance): the model checkpoint keeps the buffer and export-torch writes
    it back, so the round trip is the file bit for bit. A checkpoint without the buffer (written before buffers
    were kept) still exports, with the table recomputed here."""
    source = params_to_state_dict(seed0_params, NomadConfig())  # unused entries as export writes them
    table = source[POS_ENC_KEY].numpy()
    other_cpu = table.copy()
    other_cpu.reshape(-1)[1::7] = np.nextafter(other_cpu.reshape(-1)[1::7], np.float32(np.inf))
    source[POS_ENC_KEY] = torch.from_numpy(other_cpu)
    pth, ckpt, back = tmp_path / "other_cpu.pth", tmp_path / "ckpt", tmp_path / "back.pth"
    torch.save(source, pth)

    assert main(["convert", str(pth), str(ckpt)]) == 0
    assert main(["export-torch", str(ckpt), str(back)]) == 0
    original = torch.load(pth, map_location="cpu", weights_only=True)
    exported = torch.load(back, map_location="cpu", weights_only=True)
    assert list(exported) == list(original)
    for key, value in original.items():
        assert exported[key].dtype == value.dtype and exported[key].shape == value.shape, key
        np.testing.assert_array_equal(bits(exported[key]), bits(value), err_msg=key)
    assert not np.array_equal(bits(exported[POS_ENC_KEY]), table.view(np.uint32)), "the file's buffer, not the table"

    shutil.rmtree(ckpt / "buffers")
    assert main(["export-torch", str(ckpt), str(back), "--force"]) == 0
    exported = torch.load(back, map_location="cpu", weights_only=True)
    np.testing.assert_array_equal(bits(exported[POS_ENC_KEY]), table.view(np.uint32))
    for key in (k for k in original if k != POS_ENC_KEY):
        np.testing.assert_array_equal(bits(exported[key]), bits(original[key]), err_msg=key)

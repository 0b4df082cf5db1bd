"""`dcling convert` refuses bad input with one clear paragraph naming the file and the problem.

Every case runs the real CLI (`dcling_jax.cli.main`) on a real file and checks the exit code, the message on
stderr and that no output directory (and no temporary sibling of it) is left behind.
"""

from __future__ import annotations

import collections
import pickle
import zipfile

import numpy as np
import pytest
import torch

from convert.layout import POS_ENC_KEY
from convert.torch_nomad import state_dict_to_params
from dcling_jax.cli import main
from dcling_jax.models.store import load_model

FIRST_KEY = "vision_encoder.obs_encoder._conv_stem.weight"
UNET_KEY = "noise_pred_net.final_conv.1.weight"


class TinyPolicy(torch.nn.Module):
    """Stands in for the pickled ViNT/GNM model object of a `{'model': module, 'epoch': n}` checkpoint."""

    def __init__(self):
        super().__init__()
        self.linear = torch.nn.Linear(4, 2)


class NotATensor:
    """An arbitrary class: a pickle referencing it cannot be loaded with weights_only=True."""

    def __init__(self, value):
        self.value = value


@pytest.fixture(scope="module")
def seed0_state(seed0_pth) -> collections.OrderedDict:
    return torch.load(seed0_pth, map_location="cpu", weights_only=True)


def convert_cli(capsys, pth, out_dir, *flags) -> tuple[int, str]:
    rc = main(["convert", str(pth), str(out_dir), *flags])
    return rc, capsys.readouterr().err


def assert_refused(rc: int, err: str, pth, out_dir, *phrases: str) -> None:
    assert rc == 2
    message = err.strip()
    assert message.startswith("dcling convert: ")
    assert "\n" not in message, "the error is one paragraph"
    assert str(pth) in message, "the error names the file"
    for phrase in phrases:
        assert phrase in message, (phrase, message)
    assert not out_dir.exists()
    assert not any(p.name.startswith(f".{out_dir.name}.") for p in out_dir.parent.iterdir()), "temporary left behind"


def save(tmp_path, name, obj):
    path = tmp_path / name
    torch.save(obj, path)
    return path


def test_truncated_file_is_refused(capsys, tmp_path, seed0_pth):
    path = tmp_path / "truncated.pth"
    path.write_bytes(seed0_pth.read_bytes()[: 10_000_000])
    rc, err = convert_cli(capsys, path, tmp_path / "out")
    assert_refused(rc, err, path, tmp_path / "out", "truncated")


def test_pickle_that_is_not_a_tensor_dict_is_refused_by_weights_only(capsys, tmp_path):
    path = save(tmp_path, "objects.pth", {"weights": NotATensor(3)})
    rc, err = convert_cli(capsys, path, tmp_path / "out")
    assert_refused(rc, err, path, tmp_path / "out", "weights_only=True", "NotATensor", "could run code")


@pytest.mark.filterwarnings("ignore:Detected pickle protocol")
def test_plain_python_pickle_is_refused(capsys, tmp_path):
    path = tmp_path / "plain.pkl"
    path.write_bytes(pickle.dumps({"weights": NotATensor(3)}))
    rc, err = convert_cli(capsys, path, tmp_path / "out")
    assert_refused(rc, err, path, tmp_path / "out", "not a readable PyTorch checkpoint", "could run code")


def test_dict_of_non_tensors_is_refused(capsys, tmp_path):
    path = save(tmp_path, "numbers.pth", {"epoch": 3, "lr": 0.1})
    rc, err = convert_cli(capsys, path, tmp_path / "out")
    assert_refused(rc, err, path, tmp_path / "out", "expected a state_dict", "non-tensor values")


@pytest.mark.parametrize("model", [TinyPolicy, torch.nn.Linear], ids=["custom_module", "torch_module"])
def test_vint_style_checkpoint_is_refused(capsys, tmp_path, model):
    module = model() if model is TinyPolicy else model(4, 2)
    path = save(tmp_path, "vint.pth", {"model": module, "epoch": 3})
    rc, err = convert_cli(capsys, path, tmp_path / "out")
    assert_refused(rc, err, path, tmp_path / "out", "ViNT/GNM", "state_dict")


def test_missing_key_is_named(capsys, tmp_path, seed0_state):
    state = collections.OrderedDict((k, v) for k, v in seed0_state.items() if k != UNET_KEY)
    path = save(tmp_path, "missing.pth", state)
    rc, err = convert_cli(capsys, path, tmp_path / "out")
    assert_refused(rc, err, path, tmp_path / "out", "1 missing key(s)", UNET_KEY)


def test_unexpected_key_is_named(capsys, tmp_path, seed0_state):
    state = collections.OrderedDict(seed0_state)
    state["noise_pred_net.extra_head.weight"] = torch.zeros(3, 3)
    path = save(tmp_path, "unexpected.pth", state)
    rc, err = convert_cli(capsys, path, tmp_path / "out")
    assert_refused(rc, err, path, tmp_path / "out", "1 unexpected key(s)", "noise_pred_net.extra_head.weight")


def test_wrong_shape_is_named_with_both_shapes(capsys, tmp_path, seed0_state):
    state = collections.OrderedDict(seed0_state)
    state[FIRST_KEY] = torch.zeros(32, 3, 5, 5)
    path = save(tmp_path, "shape.pth", state)
    rc, err = convert_cli(capsys, path, tmp_path / "out")
    assert_refused(rc, err, path, tmp_path / "out", "1 wrong shape(s)", f"{FIRST_KEY} (32, 3, 5, 5) (expected (32, 3, 3, 3))")


def test_damaged_positional_encoding_is_refused(capsys, tmp_path, seed0_state):
    state = collections.OrderedDict(seed0_state)
    state[POS_ENC_KEY] = state[POS_ENC_KEY] + 1e-3
    path = save(tmp_path, "pos_enc.pth", state)
    rc, err = convert_cli(capsys, path, tmp_path / "out")
    assert_refused(rc, err, path, tmp_path / "out", POS_ENC_KEY, "sinusoid table")


def test_an_existing_folder_of_the_users_is_refused_without_suggesting_force(capsys, tmp_path, seed0_pth):
    out = tmp_path / "existing"
    out.mkdir()
    (out / "keep.txt").write_text("mine")
    rc, err = convert_cli(capsys, seed0_pth, out)
    assert rc == 2
    assert str(out) in err and "is not a model checkpoint" in err and "--force" not in err
    assert (out / "keep.txt").read_text() == "mine", "a refused conversion leaves the directory alone"


def test_nan_in_one_tensor_is_refused_naming_that_key(capsys, tmp_path, seed0_state):
    state = collections.OrderedDict(seed0_state)
    state[UNET_KEY] = state[UNET_KEY].clone()
    state[UNET_KEY].view(-1)[3] = float("nan")
    path = save(tmp_path, "nan.pth", state)
    rc, err = convert_cli(capsys, path, tmp_path / "out")
    assert_refused(rc, err, path, tmp_path / "out", "1 tensor(s) hold NaN or infinite values", UNET_KEY)
    assert FIRST_KEY not in err


def test_integer_tensor_is_refused_naming_key_and_dtype(capsys, tmp_path, seed0_state):
    state = collections.OrderedDict(seed0_state)
    state[UNET_KEY] = torch.ones(seed0_state[UNET_KEY].shape, dtype=torch.int64)
    path = save(tmp_path, "int64.pth", state)
    rc, err = convert_cli(capsys, path, tmp_path / "out")
    assert_refused(rc, err, path, tmp_path / "out", "1 tensor(s) are not floating point", f"{UNET_KEY} (int64)")


@pytest.mark.parametrize(
    "make", [lambda t: t.to_sparse(), lambda t: torch.empty(t.shape, device="meta")], ids=["sparse", "meta"]
)
def test_tensor_without_dense_data_is_refused_naming_the_key(capsys, tmp_path, seed0_state, make):
    state = collections.OrderedDict(seed0_state)
    state[UNET_KEY] = make(seed0_state[UNET_KEY])
    path = save(tmp_path, "not_dense.pth", state)
    rc, err = convert_cli(capsys, path, tmp_path / "out")
    assert_refused(rc, err, path, tmp_path / "out", "1 tensor(s) cannot be read as dense arrays", UNET_KEY)


@pytest.mark.parametrize("dtype", [torch.float16, torch.bfloat16], ids=["float16", "bfloat16"])
def test_half_precision_state_dict_converts_to_the_float32_cast_of_its_tensors(capsys, tmp_path, seed0_state, dtype):
    half = collections.OrderedDict((k, v.to(dtype)) for k, v in seed0_state.items())
    path = save(tmp_path, "half.pth", half)
    out = tmp_path / "out"
    assert main(["convert", str(path), str(out)]) == 0
    name = str(dtype).removeprefix("torch.")
    assert f"cast to float32: {len(half)} {name} tensors" in capsys.readouterr().out
    params, meta = load_model(out)
    assert meta.extra["cast_to_float32"] == {name: len(half)}

    # The float32 cast of every tensor, through the float32 path (pos_enc is a checked constant, not a parameter).
    cast = {k: v.float().numpy() for k, v in half.items()}
    cast[POS_ENC_KEY] = seed0_state[POS_ENC_KEY].numpy()
    expected, _ = state_dict_to_params(cast)
    flat_ours, flat_expected = dict(_flat(params)), dict(_flat(expected))
    assert flat_ours.keys() == flat_expected.keys()
    for key, value in flat_expected.items():
        assert flat_ours[key].dtype == np.float32, key
        np.testing.assert_array_equal(flat_ours[key], value, err_msg=key)


def test_zip_that_is_not_a_torch_file_is_called_not_a_pytorch_checkpoint(capsys, tmp_path):
    path = tmp_path / "notes.pth"
    with zipfile.ZipFile(path, "w") as zf:
        zf.writestr("notes/readme.txt", "not a checkpoint")
    rc, err = convert_cli(capsys, path, tmp_path / "out")
    assert_refused(rc, err, path, tmp_path / "out", "not a PyTorch checkpoint", "torch.save")
    assert "damaged" not in err and "StopIteration" not in err


def test_directory_given_as_the_pth_is_called_a_directory(capsys, tmp_path):
    path = tmp_path / "nomad.pth"
    path.mkdir()
    rc, err = convert_cli(capsys, path, tmp_path / "out")
    assert_refused(rc, err, path, tmp_path / "out", "is a directory", "a .pth file is expected")
    assert "no such file" not in err


def test_module_prefix_is_accepted(tmp_path, seed0_state, seed0_params):
    from convert.files import convert_file

    state = collections.OrderedDict((f"module.{k}", v) for k, v in seed0_state.items())
    out = tmp_path / "prefixed"
    convert_file(save(tmp_path, "prefixed.pth", state), out)
    params, meta = load_model(out)
    assert meta.method == "nomad"
    flat_ours = dict(_flat(params))
    flat_ref = dict(_flat(seed0_params))
    assert flat_ours.keys() == flat_ref.keys()
    for path, value in flat_ref.items():
        np.testing.assert_array_equal(flat_ours[path], value, err_msg=path)


def _flat(tree, prefix=""):
    for k, v in tree.items():
        if isinstance(v, dict):
            yield from _flat(v, f"{prefix}{k}/")
        else:
            yield f"{prefix}{k}", np.asarray(v)

"""Reading the public ViNT / GNM checkpoint format (a torch.save of the whole model object) without the public code
and without running anything the file names: real torch files in the public layout, a hostile one, a NoMaD one."""

import sys

import numpy as np
import pytest
import torch

from convert.torch_pickle import CheckpointReadError, read_model_state_dict
from tests.conftest import reference_state_dict
from tests.helpers.public_checkpoints import save_public_checkpoint
from tests.test_safe_pickle import KINDS, Payload, global_name


PUBLIC_MODULE = "vint_train.models.gnm.gnm"


@pytest.fixture(scope="module")
def state():
    return reference_state_dict(model="gnm", bnstats=True)


@pytest.mark.parametrize("data_parallel", [False, True])
def test_a_public_checkpoint_gives_the_state_dict_bitwise_in_order(state, tmp_path, data_parallel):
    path = tmp_path / "gnm.pth"
    saved = save_public_checkpoint(path, state, "gnm", data_parallel)
    assert "vint_train" not in sys.modules  # the public code is not there to import
    model_class, read = read_model_state_dict(path)
    assert model_class == f"{PUBLIC_MODULE}.GNM"
    assert list(read) == list(state) == list(saved)
    for key, value in saved.items():
        assert read[key].dtype == value.dtype and read[key].shape == value.shape, key
        np.testing.assert_array_equal(read[key], value, err_msg=key)


@pytest.mark.parametrize("kind", KINDS)
def test_a_crafted_checkpoint_is_refused_and_runs_nothing(tmp_path, kind):
    path, marker = tmp_path / "gnm.pth", tmp_path / "ran"
    torch.save({"epoch": 1, "model": Payload(kind, marker)}, path)
    with pytest.raises(CheckpointReadError, match=rf"gnm.pth: refers to {global_name(kind)}, which is not allowed"):
        read_model_state_dict(path)
    assert not marker.exists()


def test_a_nomad_state_dict_is_sent_to_dcling_convert(tmp_path):
    path = tmp_path / "nomad.pth"
    torch.save({"vision_encoder.obs_encoder._conv_stem.weight": torch.zeros(32, 3, 3, 3)}, path)
    with pytest.raises(CheckpointReadError, match="a state_dict of tensors .NoMaD's format: `dcling convert` reads it"):
        read_model_state_dict(path)


def test_a_file_that_is_not_an_archive_is_named(tmp_path):
    path = tmp_path / "gnm.pth"
    path.write_bytes(b"not a zip file")
    with pytest.raises(CheckpointReadError, match="gnm.pth: cannot read the archive"):
        read_model_state_dict(path)


def test_a_storage_shorter_than_the_file_says_is_named(tmp_path):
    import zipfile

    good, bad = tmp_path / "good.pth", tmp_path / "gnm.pth"
    torch.save({"epoch": 1, "model": torch.zeros(4, 4)}, good)
    with zipfile.ZipFile(good) as src, zipfile.ZipFile(bad, "w") as dst:
        for info in src.infolist():
            data = src.read(info)
            dst.writestr(info, data[:8] if info.filename.endswith("/data/0") else data)  # 2 of the 16 floats
    with pytest.raises(CheckpointReadError, match="gnm.pth: .*storage 0 holds 2 numbers, the file says 16"):
        read_model_state_dict(bad)


def test_views_scalars_and_empty_tensors_are_rebuilt_as_torch_holds_them(tmp_path):
    from convert.torch_pickle import read_checkpoint_object

    base = torch.arange(12.0).reshape(3, 4)
    tensors = {"transposed": base.t(), "sliced": base[1:, ::2], "scalar": torch.tensor(7, dtype=torch.int64),
               "empty": torch.zeros(0, 3), "half": base.half()}
    path = tmp_path / "views.pth"
    torch.save(tensors, path)
    read = read_checkpoint_object(path)
    for name, tensor in tensors.items():
        assert read[name].dtype == tensor.numpy().dtype and read[name].shape == tuple(tensor.shape), name
        np.testing.assert_array_equal(np.asarray(read[name]), tensor.numpy(), err_msg=name)

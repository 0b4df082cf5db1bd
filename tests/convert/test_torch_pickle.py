"""Reading the public ViNT / GNM checkpoint format (a torch.save of the whole model object) without the public code
and without running anything the file names: real torch files in the public layout, a hostile one, a NoMaD one."""

import sys
import types

import numpy as np
import pytest
import torch

from convert.torch_pickle import CheckpointReadError, read_model_state_dict
from tests.conftest import reference_state_dict
from tests.test_safe_pickle import KINDS, Payload, global_name


PUBLIC_MODULE = "vint_train.models.gnm.gnm"


def _public_gnm(state: dict[str, np.ndarray]):
    """A torch module whose class is the public `vint_train.models.gnm.gnm.GNM` (a stand-in registered only while
    the file is written) and whose state_dict is `state`, submodules as plain nn.Modules."""
    module = types.ModuleType(PUBLIC_MODULE)
    gnm_class = type("GNM", (torch.nn.Module,), {"__module__": PUBLIC_MODULE})
    module.GNM = gnm_class
    model = gnm_class()
    for key, value in state.items():
        *path, leaf = key.split(".")
        node = model
        for name in path:
            if name not in node._modules:
                node.add_module(name, torch.nn.Module())
            node = node._modules[name]
        tensor = torch.from_numpy(value.copy())
        if tensor.is_floating_point() and "running_" not in leaf:
            node.register_parameter(leaf, torch.nn.Parameter(tensor))
        else:
            node.register_buffer(leaf, tensor)
    return module, model


def _save_public_checkpoint(path, state, data_parallel: bool = False) -> dict[str, np.ndarray]:
    """Write the checkpoint the public training loop writes after one step; -> the model's state_dict as saved."""
    module, model = _public_gnm(state)
    packages = [PUBLIC_MODULE.rsplit(".", i)[0] for i in range(PUBLIC_MODULE.count(".") + 1)]  # the module, then its parents
    sys.modules |= {name: module if name == PUBLIC_MODULE else types.ModuleType(name) for name in packages}
    try:
        optimizer = torch.optim.Adam(model.parameters(), lr=1e-4)
        sum(p.sum() for p in model.parameters()).backward()
        optimizer.step()  # the optimiser's state holds tensors too
        saved = torch.nn.DataParallel(model) if data_parallel else model
        torch.save({"epoch": 3, "model": saved, "optimizer": optimizer, "avg_total_test_loss": np.float64(1.5),
                    "scheduler": None}, path)
        return {k: v.detach().numpy().copy() for k, v in model.state_dict().items()}
    finally:
        for name in packages:
            del sys.modules[name]


@pytest.fixture(scope="module")
def state():
    return reference_state_dict(model="gnm", bnstats=True)


@pytest.mark.parametrize("data_parallel", [False, True])
def test_a_public_checkpoint_gives_the_state_dict_bitwise_in_order(state, tmp_path, data_parallel):
    path = tmp_path / "gnm.pth"
    saved = _save_public_checkpoint(path, state, data_parallel)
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


def test_dcling_convert_names_the_public_model_it_found(state, tmp_path, capsys):
    from dcling_jax.cli import main as cli_main

    path = tmp_path / "gnm_large.pth"
    _save_public_checkpoint(path, state)
    assert cli_main(["convert", str(path), str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert f"a ViNT/GNM-style training checkpoint of a {PUBLIC_MODULE}.GNM ({len(state)} state_dict entries" in err
    assert not (tmp_path / "out").exists()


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

"""`dcling export-torch CKPT OUT.pth` refuses a CKPT it cannot use with one line naming it, and writes nothing.

The errors come from the readers (`store.load_model`, `weights.read_checkpoint`) as UserErrors, which the
`dcling` command prints; the command itself catches nothing.
"""

from __future__ import annotations

import numpy as np
import pytest

from dcling_jax.actions import NOMAD_ACTION_STATS
from dcling_jax.cli import main
from dcling_jax.models.config import NomadConfig
from dcling_jax.models.store import ModelMeta, save_model


def saved_model(path, method: str = "nomad"):
    meta = ModelMeta(method, NomadConfig(), NOMAD_ACTION_STATS.to_dict())
    return save_model(path, {"w": np.zeros(3, np.float32)}, meta)


def missing(tmp_path):
    return tmp_path / "missing"


def folder_of_notes(tmp_path):
    folder = tmp_path / "notes"
    folder.mkdir()
    (folder / "notes.txt").write_text("mine\n")
    return folder


def model_json_not_json(tmp_path):
    ckpt = saved_model(tmp_path / "ckpt")
    (ckpt / "model.json").write_text("{ not json")
    return ckpt


def model_json_without_method(tmp_path):
    ckpt = saved_model(tmp_path / "ckpt")
    (ckpt / "model.json").write_text('{"config": {}}')
    return ckpt


def params_damaged(tmp_path):
    ckpt = saved_model(tmp_path / "ckpt")
    for f in (ckpt / "params").rglob("*"):
        if f.is_file():
            f.write_bytes(b"damaged")
    return ckpt


def dcling_model(tmp_path):
    return saved_model(tmp_path / "ckpt", method="dcling")


@pytest.mark.parametrize(
    "make_ckpt, phrase",
    [
        (missing, "does not exist"),
        (folder_of_notes, "neither a model checkpoint"),
        (model_json_not_json, "model.json: not the model description"),
        (model_json_without_method, "model.json: not the model description"),
        (params_damaged, "the parameters cannot be read"),
        (dcling_model, "only NoMaD checkpoints"),
    ],
)
def test_unusable_checkpoint_is_one_line_and_nothing_is_written(capsys, tmp_path, make_ckpt, phrase):
    ckpt = make_ckpt(tmp_path)
    out = tmp_path / "out.pth"
    rc = main(["export-torch", str(ckpt), str(out)])
    message = capsys.readouterr().err.strip()
    assert rc == 2
    assert message.startswith("dcling export-torch: ") and "\n" not in message, message
    assert str(ckpt) in message and phrase in message, message
    assert not out.exists()
    assert not [p.name for p in tmp_path.iterdir() if ".tmp-" in p.name]

"""`dcling convert --force` and `dcling export-torch --force` replace only what this project wrote.

The rule (`errors.check_output`): a new path or an empty folder is written; an existing output is replaced only
with --force and only when it is what the command writes (for convert a folder exactly as `save_model` leaves
it, for export-torch a regular file in torch.save's format); anything else is refused with one line and left
byte-identical. Every case runs the real CLI on real files.
"""

from __future__ import annotations

import json
import shutil
import zipfile

import numpy as np
import pytest
import torch

from dcling_jax.actions import NOMAD_ACTION_STATS
from dcling_jax.cli import main
from dcling_jax.models.config import NomadConfig
from dcling_jax.models.store import ModelMeta, is_saved_model, save_model


def snapshot(root) -> dict:
    """Every path under `root` (and root itself) -> its bytes (None for a folder, the target for a symlink)."""
    paths = [root, *sorted(root.rglob("*"))] if root.is_dir() and not root.is_symlink() else [root]

    def content(p):
        if p.is_symlink():
            return ("link", str(p.readlink()))
        return None if p.is_dir() else p.read_bytes()

    return {str(p.relative_to(root.parent)): content(p) for p in paths}


def one_line_refusal(capsys, argv: list[str], path, *phrases: str) -> str:
    rc = main(argv)
    message = capsys.readouterr().err.strip()
    assert rc == 2
    assert message.startswith(f"dcling {argv[0]}: ") and "\n" not in message, message
    assert str(path) in message
    for phrase in phrases:
        assert phrase in message, (phrase, message)
    return message


def assert_no_temporaries(folder) -> None:
    assert not [p.name for p in folder.iterdir() if ".tmp-" in p.name], "temporary left behind"


def tiny_saved_model(path):
    """A real model checkpoint (save_model) of a one-array tree: what convert --force may replace."""
    meta = ModelMeta("nomad", NomadConfig(), NOMAD_ACTION_STATS.to_dict())
    return save_model(path, {"w": np.zeros(3, np.float32)}, meta)


def notes_and_sub(out):
    (out / "sub").mkdir(parents=True)
    (out / "notes.txt").write_text("my notes\n")
    (out / "sub" / "data.bin").write_bytes(bytes(range(256)))


def checkpoint_plus_notes(out):
    tiny_saved_model(out)
    (out / "notes.txt").write_text("my notes\n")


def model_json_with_other_keys(out):
    (out / "params").mkdir(parents=True)
    (out / "model.json").write_text(json.dumps({"method": "nomad", "owner": "me"}))


def model_json_not_json(out):
    (out / "params").mkdir(parents=True)
    (out / "model.json").write_text("my model, version 2\n")


def params_is_a_file(out):
    tiny_saved_model(out)
    shutil.rmtree(out / "params")
    (out / "params").write_text("my parameters\n")


USERS_FOLDERS = [
    notes_and_sub, checkpoint_plus_notes, model_json_with_other_keys, model_json_not_json, params_is_a_file
]


@pytest.mark.parametrize("make_folder", USERS_FOLDERS)
def test_convert_force_leaves_a_users_folder_byte_identical(capsys, tmp_path, seed0_pth, make_folder):
    out = tmp_path / "mine"
    make_folder(out)
    before = snapshot(out)
    one_line_refusal(
        capsys, ["convert", str(seed0_pth), str(out), "--force"], out, "not a model checkpoint as dcling-jax writes it"
    )
    assert snapshot(out) == before
    assert_no_temporaries(tmp_path)


def test_convert_writes_into_an_empty_folder_and_force_replaces_a_converted_checkpoint(capsys, tmp_path, seed0_pth):
    out = tmp_path / "ckpt"
    out.mkdir()
    assert main(["convert", str(seed0_pth), str(out)]) == 0, "an empty folder is written without --force"
    assert is_saved_model(out)

    other = tmp_path / "other.pth"
    shutil.copyfile(seed0_pth, other)
    one_line_refusal(capsys, ["convert", str(other), str(out)], out, "--force")
    assert json.loads((out / "model.json").read_text())["extra"]["converted_from"] == seed0_pth.name

    assert main(["convert", str(other), str(out), "--force"]) == 0
    assert is_saved_model(out)
    assert json.loads((out / "model.json").read_text())["extra"]["converted_from"] == "other.pth"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ckpt", "other.pth"], "no temporary or old copy left"


def test_convert_force_onto_a_regular_file_is_one_line(capsys, tmp_path, seed0_pth):
    out = tmp_path / "model.txt"
    out.write_text("my model notes\n")
    one_line_refusal(
        capsys, ["convert", str(seed0_pth), str(out), "--force"], out, "not a model checkpoint as dcling-jax writes it"
    )
    assert out.read_text() == "my model notes\n"


def test_convert_force_onto_a_symlink_to_a_checkpoint_is_refused(capsys, tmp_path, seed0_pth):
    target = tiny_saved_model(tmp_path / "real")
    link = tmp_path / "link"
    link.symlink_to(target)
    before = snapshot(target), snapshot(link)
    one_line_refusal(capsys, ["convert", str(seed0_pth), str(link), "--force"], link, "refusing to replace it")
    assert (snapshot(target), snapshot(link)) == before


def users_text(path):
    path.write_text("my notes about the robot\n")


def users_zip(path):
    with zipfile.ZipFile(path, "w") as zf:
        zf.writestr("photos/readme.txt", "holiday")


@pytest.mark.parametrize("make_file", [users_text, users_zip])
def test_export_torch_force_leaves_a_users_file_byte_identical(capsys, tmp_path, seed0_checkpoint, make_file):
    out = tmp_path / "nomad.pth"
    make_file(out)
    before = out.read_bytes()
    one_line_refusal(
        capsys,
        ["export-torch", str(seed0_checkpoint), str(out), "--force"],
        out,
        "not a PyTorch .pth file as dcling-jax writes it",
    )
    assert out.read_bytes() == before
    assert_no_temporaries(tmp_path)


@pytest.mark.parametrize("contents", [False, True], ids=["empty", "with_notes"])
def test_export_torch_never_replaces_a_directory(capsys, tmp_path, seed0_checkpoint, contents):
    out = tmp_path / "nomad.pth"
    out.mkdir()
    if contents:
        (out / "notes.txt").write_text("mine\n")
    before = snapshot(out)
    one_line_refusal(capsys, ["export-torch", str(seed0_checkpoint), str(out), "--force"], out, "is a directory")
    assert snapshot(out) == before


def test_export_torch_force_refuses_a_symlink_to_a_torch_file(capsys, tmp_path, seed0_checkpoint):
    target = tmp_path / "theirs.pth"
    torch.save({"w": torch.zeros(3)}, target)
    link = tmp_path / "nomad.pth"
    link.symlink_to(target)
    before = target.read_bytes()
    argv = ["export-torch", str(seed0_checkpoint), str(link), "--force"]
    one_line_refusal(capsys, argv, link, "refusing to replace it")
    assert link.is_symlink() and target.read_bytes() == before

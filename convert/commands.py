"""`dcling convert nomad.pth OUT_DIR` and `dcling export-torch CKPT_DIR out.pth`."""

from __future__ import annotations

import argparse
from pathlib import Path


def add_commands(subparsers) -> None:
    p = subparsers.add_parser(
        "convert",
        help="convert a public NoMaD nomad.pth into a model checkpoint",
        description="Convert a public NoMaD checkpoint (a PyTorch state_dict) into a dcling-jax model checkpoint. "
        "Strict: every key is consumed or knowingly dropped and every shape checked.",
    )
    p.add_argument("pth", type=Path, help="the PyTorch state_dict file (nomad.pth)")
    p.add_argument("out_dir", type=Path, help="the model checkpoint directory to write")
    p.add_argument(
        "--force", action="store_true", help="replace OUT_DIR if it is a model checkpoint (never another folder)"
    )
    p.set_defaults(func=run_convert)

    p = subparsers.add_parser(
        "export-torch",
        help="write a NoMaD checkpoint back as a .pth the public PyTorch code loads",
        description="Write the NoMaD parameters of a model checkpoint (or the EMA weights of a training run of "
        "the nomad or nomad_ft method) as a PyTorch state_dict that the public code loads with strict=True.",
    )
    p.add_argument("ckpt_dir", type=Path, help="a model checkpoint or a training work directory")
    p.add_argument("out", type=Path, help="the .pth file to write")
    p.add_argument("--force", action="store_true", help="replace OUT if it is a PyTorch .pth file")
    p.set_defaults(func=run_export_torch)


def convert_file(pth: Path, out_dir: Path, force: bool = False) -> dict:
    """nomad.pth -> model checkpoint at out_dir. Returns the conversion report. An existing out_dir is replaced
    only with `force` and only if it is a model checkpoint (`store.check_model_output`), checked before the
    conversion starts."""
    from convert.torch_nomad import load_state_dict, state_dict_to_params
    from dcling_jax.actions import NOMAD_ACTION_STATS
    from dcling_jax.models.config import NomadConfig
    from dcling_jax.models.store import ModelMeta, check_model_output, save_model

    check_model_output(out_dir, force)
    config = NomadConfig()
    params, report = state_dict_to_params(load_state_dict(pth), config, source=str(pth))
    meta = ModelMeta("nomad", config, NOMAD_ACTION_STATS.to_dict(), {"converted_from": pth.name, **report})
    save_model(out_dir, params, meta, force=force)
    return report


def run_convert(args: argparse.Namespace) -> int:
    report = convert_file(args.pth, args.out_dir, args.force)
    dropped = ", ".join(f"{k} ({n} tensors)" for k, n in report["dropped"].items())
    print(f"converted {args.pth} -> {args.out_dir}")
    if report["cast_to_float32"]:
        cast = ", ".join(f"{n} {dtype}" for dtype, n in report["cast_to_float32"].items())
        print(f"cast to float32: {cast} tensors")
    print(f"dropped as unused or checked: {dropped}; pos_enc max error {report['pos_enc_max_error']:.2g}")
    return 0


def export_file(ckpt_dir: Path, out: Path, force: bool = False) -> None:
    """Model checkpoint (or nomad/nomad_ft training run) -> .pth state_dict. An existing `out` is replaced only
    with `force` and only if it is a regular file in torch.save's format; never a folder or a symlink."""
    import torch

    from convert.torch_nomad import is_torch_archive, params_to_state_dict
    from dcling_jax.errors import check_output
    from dcling_jax.models.store import atomic_file
    from dcling_jax.navigation.policy import load_nomad_params

    check_output(out, force, what="PyTorch .pth file", ours=is_torch_archive, file=True)
    params, config = load_nomad_params(ckpt_dir)
    state = params_to_state_dict(params, config)
    with atomic_file(out) as tmp:
        torch.save(state, tmp)


def run_export_torch(args: argparse.Namespace) -> int:
    export_file(args.ckpt_dir, args.out, args.force)
    print(f"wrote {args.out}")
    return 0

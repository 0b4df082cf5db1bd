"""`dcling convert nomad.pth OUT_DIR` and `dcling export-torch CKPT_DIR out.pth`."""

from __future__ import annotations

import argparse
import sys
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
    p.add_argument("--force", action="store_true", help="replace OUT_DIR if it exists")
    p.set_defaults(func=run_convert)

    p = subparsers.add_parser(
        "export-torch",
        help="write a NoMaD checkpoint back as a .pth the public PyTorch code loads",
        description="Write the NoMaD parameters of a model checkpoint (or the EMA weights of a training run of "
        "the nomad or nomad_ft method) as a PyTorch state_dict that the public code loads with strict=True.",
    )
    p.add_argument("ckpt_dir", type=Path, help="a model checkpoint or a training work directory")
    p.add_argument("out", type=Path, help="the .pth file to write")
    p.add_argument("--force", action="store_true", help="replace OUT if it exists")
    p.set_defaults(func=run_export_torch)


def convert_file(pth: Path, out_dir: Path, force: bool = False) -> dict:
    """nomad.pth -> model checkpoint at out_dir. Returns the conversion report."""
    from convert.torch_nomad import load_state_dict, state_dict_to_params
    from dcling_jax.actions import NOMAD_ACTION_STATS
    from dcling_jax.models.config import NomadConfig
    from dcling_jax.models.store import ModelMeta, save_model

    if out_dir.exists() and not force:
        raise FileExistsError(f"{out_dir} already exists; choose another directory or pass --force to replace it")
    config = NomadConfig()
    params, report = state_dict_to_params(load_state_dict(pth), config, source=str(pth))
    meta = ModelMeta("nomad", config, NOMAD_ACTION_STATS.to_dict(), {"converted_from": pth.name, **report})
    save_model(out_dir, params, meta, force=force)
    return report


def run_convert(args: argparse.Namespace) -> int:
    from convert.torch_nomad import ConversionError

    try:
        report = convert_file(args.pth, args.out_dir, args.force)
    except (ConversionError, FileExistsError) as err:
        print(f"dcling convert: {err}", file=sys.stderr)
        return 2
    dropped = ", ".join(f"{k} ({n} tensors)" for k, n in report["dropped"].items())
    print(f"converted {args.pth} -> {args.out_dir}")
    print(f"dropped as unused or checked: {dropped}; pos_enc max error {report['pos_enc_max_error']:.2g}")
    return 0


def export_file(ckpt_dir: Path, out: Path, force: bool = False) -> None:
    """Model checkpoint (or nomad/nomad_ft training run) -> .pth state_dict."""
    import torch

    from convert.torch_nomad import params_to_state_dict
    from dcling_jax.navigation.policy import load_nomad_params

    if out.exists() and not force:
        raise FileExistsError(f"{out} already exists; choose another file or pass --force to replace it")
    params, config = load_nomad_params(ckpt_dir)
    state = params_to_state_dict(params, config)
    tmp = out.with_name(f".{out.name}.tmp")
    torch.save(state, tmp)
    tmp.replace(out)


def run_export_torch(args: argparse.Namespace) -> int:
    from convert.torch_nomad import ConversionError

    try:
        export_file(args.ckpt_dir, args.out, args.force)
    except (ConversionError, FileExistsError, FileNotFoundError, ValueError) as err:
        print(f"dcling export-torch: {err}", file=sys.stderr)
        return 2
    print(f"wrote {args.out}")
    return 0

"""`dcling convert nomad.pth OUT_DIR` and `dcling export-torch CKPT_DIR out.pth` (the library: `convert/`)."""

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


def run_convert(args: argparse.Namespace) -> int:
    from convert.files import convert_file

    report = convert_file(args.pth, args.out_dir, args.force)
    dropped = ", ".join(f"{k} ({n} tensors)" for k, n in report["dropped"].items())
    print(f"converted {args.pth} -> {args.out_dir}")
    if report["cast_to_float32"]:
        cast = ", ".join(f"{n} {dtype}" for dtype, n in report["cast_to_float32"].items())
        print(f"cast to float32: {cast} tensors")
    print(
        f"dropped as unused: {dropped}; kept buffers: {', '.join(report['buffers'])} "
        f"(pos_enc max error against the sinusoid table {report['pos_enc_max_error']:.2g})"
    )
    return 0


def run_export_torch(args: argparse.Namespace) -> int:
    from convert.files import write_pth
    from convert.torch_nomad import is_torch_archive
    from dcling_jax.errors import check_output
    from dcling_jax.weights import read_nomad_checkpoint

    check_output(args.out, args.force, what="PyTorch .pth file", ours=is_torch_archive, file=True)
    ckpt = read_nomad_checkpoint(args.ckpt_dir)
    write_pth(args.out, ckpt.params, ckpt.config, ckpt.buffers)
    print(f"wrote {args.out}")
    return 0

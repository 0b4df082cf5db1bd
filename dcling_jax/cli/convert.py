"""`dcling convert FILE OUT_DIR` and `dcling export-torch CKPT_DIR out.pth` (the library: `convert/`)."""

from __future__ import annotations

import argparse
from pathlib import Path

MODELS = ("nomad", "vint", "gnm")


def add_commands(subparsers) -> None:
    p = subparsers.add_parser(
        "convert",
        help="convert a public NoMaD, ViNT or GNM checkpoint into a model checkpoint",
        description="Convert a public checkpoint into a dcling-jax model checkpoint: NoMaD's nomad.pth (a PyTorch "
        "state_dict), or a ViNT or GNM training checkpoint (vint.pth, gnm_large.pth: the pickled model object, "
        "read without running any of it). Says which it found. Strict: every key consumed or knowingly kept, "
        "every shape checked.",
    )
    p.add_argument("pth", type=Path, help="the checkpoint file (nomad.pth, vint.pth, gnm_large.pth)")
    p.add_argument("out_dir", type=Path, help="the model checkpoint directory to write")
    p.add_argument("--model", choices=MODELS, help="what the file must hold (default: whatever it holds)")
    p.add_argument(
        "--force", action="store_true", help="replace OUT_DIR if it is a model checkpoint (never another folder)"
    )
    p.set_defaults(func=run_convert)

    p = subparsers.add_parser(
        "export-torch",
        help="write a model checkpoint back as a .pth state_dict the public PyTorch code loads",
        description="Write a model checkpoint as a PyTorch state_dict that the public code loads with "
        "strict=True: the NoMaD parameters of a model checkpoint or the EMA weights of a training run of the "
        "nomad or nomad_ft method, or a converted ViNT / GNM checkpoint (every tensor of its source file, bitwise).",
    )
    p.add_argument("ckpt_dir", type=Path, help="a model checkpoint or a training work directory")
    p.add_argument("out", type=Path, help="the .pth file to write")
    p.add_argument("--force", action="store_true", help="replace OUT if it is a PyTorch .pth file")
    p.set_defaults(func=run_export_torch)


def run_convert(args: argparse.Namespace) -> int:
    from convert.files import MODEL_NAMES, convert_file

    report = convert_file(args.pth, args.out_dir, args.force, args.model)
    name = MODEL_NAMES[report["model"]]
    if report["model"] == "nomad":
        print(f"found a {name} state_dict; converted {args.pth} -> {args.out_dir}")
    else:
        print(f"found a {name} training checkpoint ({report['model_class']}, {report['entries']} state_dict entries, "
              f"read without running its code); converted {args.pth} -> {args.out_dir}")
    if report["cast_to_float32"]:
        cast = ", ".join(f"{n} {dtype}" for dtype, n in report["cast_to_float32"].items())
        print(f"cast to float32: {cast} tensors")
    if report["model"] == "nomad":
        dropped = ", ".join(f"{k} ({n} tensors)" for k, n in report["dropped"].items())
        print(
            f"dropped as unused: {dropped}; kept buffers: {', '.join(report['buffers'])} "
            f"(pos_enc max error against the sinusoid table {report['pos_enc_max_error']:.2g})"
        )
    else:
        print(f"kept as they are (not computed with, written back by export-torch): {report['kept']} entries")
    return 0


def run_export_torch(args: argparse.Namespace) -> int:
    from convert.files import nfm_state_dict, write_nomad_pth, write_pth
    from convert.torch_nomad import is_torch_archive
    from dcling_jax.errors import check_output
    from dcling_jax.models.store import is_model_checkpoint, load_buffers, load_meta, load_model
    from dcling_jax.weights import read_nomad_checkpoint

    check_output(args.out, args.force, what="PyTorch .pth file", ours=is_torch_archive, file=True)
    if is_model_checkpoint(args.ckpt_dir) and load_meta(args.ckpt_dir).model != "nomad":
        variables, meta = load_model(args.ckpt_dir)
        write_pth(args.out, nfm_state_dict(variables, meta, load_buffers(args.ckpt_dir)))
    else:
        ckpt = read_nomad_checkpoint(args.ckpt_dir)
        write_nomad_pth(args.out, ckpt.params, ckpt.config, ckpt.buffers)
    print(f"wrote {args.out}")
    return 0

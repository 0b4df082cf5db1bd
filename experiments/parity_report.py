"""Parity of the Flax NoMaD, ViNT and GNM with the public PyTorch models: the maximum absolute error of every compared array.

Builds the seed-0 reference weights (the rule of tests/reference), writes them with `torch.save`, converts the
file through the `dcling convert` code path, then runs each section's producer: a function
`(params, ref) -> {name: (ours, reference, tolerance)}` that the section's test file also uses, so the
tolerances printed here are the ones the tests enforce. Prints one line per array and writes PARITY.md.
Exit status 1 if any array exceeds its tolerance.

    python experiments/parity_report.py [--out PARITY.md]

To add a section, add its producer to `SECTIONS` (title -> (module, function)), or to `NFM_SECTIONS` for a
producer that takes no arguments (it builds the ViNT or GNM weights itself, by the reference rule).
"""

from __future__ import annotations

import argparse
import collections
import importlib
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
# The producers live beside the tests they feed; make the repository root importable when run as a script.
sys.path.insert(0, str(ROOT))

COMMAND = "python experiments/parity_report.py"
SECTIONS = {
    "NoMaD forward pass": ("tests.models.test_nomad_parity", "nomad_parity_rows"),
    "DDPM sampling with the U-Net (gc: goal-conditioned, ex: exploration)": ("tests.test_sampler_parity", "sampler_parity_rows"),
    "Training loss and gradients (train_nomad in eval mode; tolerance 1e-4 of each array's largest entry)": (
        "tests.training.test_loss_parity",
        "loss_parity_rows",
    ),
}
NFM_SECTIONS = {  # ViNT and GNM: producers that build their own weights
    "ViNT forward pass (eval; eval with non-trivial BatchNorm statistics, `bnstats_`)": (
        "tests.models.test_vint_parity",
        "vint_parity_rows",
    ),
    "ViNT training loss and gradients (the public `_compute_losses` in eval mode; tolerance 1e-4 of each array's largest entry)": (
        "tests.models.test_vint_parity",
        "vint_loss_parity_rows",
    ),
    "GNM forward pass (eval; eval with non-trivial BatchNorm statistics, `bnstats_`; train mode, `trainbn_`)": (
        "tests.models.test_gnm_parity",
        "gnm_parity_rows",
    ),
    "GNM training loss and gradients (the public `_compute_losses` in eval mode, ours in float64 (`tests/models/test_gnm_parity.float64` says why); tolerance 2e-5 of each array's largest entry)": (
        "tests.models.test_gnm_parity",
        "gnm_loss_parity_rows",
    ),
}


def seed0_params(workdir: Path) -> dict:
    """The seed-0 weights as a real torch file, converted by the `dcling convert` code path."""
    import torch

    from convert.files import convert_file
    from dcling_jax.models.store import load_model
    from tests.conftest import reference_state_dict

    pth = workdir / "nomad_seed0.pth"
    torch.save(collections.OrderedDict((k, torch.from_numpy(v)) for k, v in reference_state_dict().items()), pth)
    convert_file(pth, workdir / "nomad_seed0")
    params, _ = load_model(workdir / "nomad_seed0")
    return params


def max_abs_error(ours, reference) -> float:
    ours, reference = np.asarray(ours, np.float64), np.asarray(reference, np.float64)
    if ours.shape != reference.shape:
        raise ValueError(f"shape {ours.shape} does not match the reference's {reference.shape}")
    return float(np.max(np.abs(ours - reference)))


def write_markdown(path: Path, results: dict[str, list[tuple[str, float, float]]]) -> None:
    import jax
    import torch

    intro = (
        f"Printed by `{COMMAND}` (seed-0 reference weights and vectors of `tests/reference/`, float32, "
        f"jax {jax.__version__} on {jax.default_backend()}, torch {torch.__version__.split('+')[0]} for the "
        "file). Errors are the maximum absolute difference over the array; the tolerance is what the tests "
        "enforce."
    )
    lines = ["# Parity with the public PyTorch NoMaD, ViNT and GNM", "", intro]
    for title, rows in results.items():
        lines += ["", f"## {title}", "", "| array | max abs error | tolerance |", "|---|---|---|"]
        lines += [f"| `{name}` | {err:.2e} | {tol:.0e} |" for name, err, tol in rows]
    path.write_text("\n".join(lines) + "\n")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, default=ROOT / "PARITY.md", help="the Markdown file to write")
    args = parser.parse_args(argv)

    ref = np.load(ROOT / "tests" / "reference" / "nomad_vectors_seed0.npz")
    with tempfile.TemporaryDirectory() as tmp:
        params = seed0_params(Path(tmp))
    results, failed = {}, []
    producers = {title: (module, function, (params, ref)) for title, (module, function) in SECTIONS.items()}
    producers |= {title: (module, function, ()) for title, (module, function) in NFM_SECTIONS.items()}
    for title, (module, function, inputs) in producers.items():
        print(f"== {title}")
        rows = getattr(importlib.import_module(module), function)(*inputs)
        results[title] = []
        for name, (ours, reference, tol) in rows.items():
            err = max_abs_error(ours, reference)
            results[title].append((name, err, tol))
            status = "ok" if err < tol else "EXCEEDS TOLERANCE"
            print(f"{name:32s} {err:.2e}  (tolerance {tol:.0e})  {status}")
            if err >= tol:
                failed.append(name)
    write_markdown(args.out, results)
    print(f"wrote {args.out}")
    if failed:
        print(f"{len(failed)} array(s) exceed their tolerance: {', '.join(failed)}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())

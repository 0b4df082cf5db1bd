"""Imports run one way only (DESIGN.md, section 2): every module of `dcling_jax/` and `convert/` sits in a layer,
and no import, at module level or inside a function, reaches a higher layer.

The layers, lowest first (a module may import its own layer and those below it):

- the package root, `errors`, `compilation_cache` and `host_memory`: no project imports;
- `safe_pickle` and `config_reader` (the one reader of typed configs), then `actions` (waypoint normalisation, no model code);
- `data/`, then `sim/`: arrays and files, no model code (a closed-loop episode takes the policy as a callable);
- `nn/`, then `models/` (which composes `nn/`), then `convert/` (which needs `models/` for parameter shapes,
  never the other way; `weights.py` imports it lazily, only for a `.pth`);
- `diffusion` and `methods` (how the upper layers reach the models), then `sampler` (the one sampler);
- `evaluation/metrics.py`: pure functions of arrays, below `training/`, whose validation reports ADE and FDE;
- `training/` (never `navigation/`), then `weights` (reads training checkpoints), then `navigation/`
  (the Policy), then `evaluation/` (which may use the Policy);
- `cli/`: imports everything, and nothing imports it.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("dcling_jax", "convert")

LAYERS = (
    ("dcling_jax", "dcling_jax.errors", "dcling_jax.compilation_cache", "dcling_jax.host_memory"),
    ("dcling_jax.safe_pickle", "dcling_jax.config_reader"),
    ("dcling_jax.actions",),
    ("dcling_jax.data",),
    ("dcling_jax.sim",),
    ("dcling_jax.nn",),
    ("dcling_jax.models",),
    ("convert",),
    ("dcling_jax.diffusion", "dcling_jax.methods"),
    ("dcling_jax.sampler",),
    ("dcling_jax.evaluation.metrics",),
    ("dcling_jax.training",),
    ("dcling_jax.weights",),
    ("dcling_jax.navigation",),
    ("dcling_jax.evaluation",),
    ("dcling_jax.cli",),
)


def module_name(path: Path) -> str:
    parts = path.relative_to(ROOT).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def project_modules() -> dict[str, Path]:
    return {module_name(p): p for package in PACKAGES for p in sorted((ROOT / package).rglob("*.py"))}


MODULES = project_modules()


def layer_of(module: str) -> int:
    """The index in LAYERS of the longest entry that is `module` or a package above it."""
    best, best_len = None, -1
    for index, entries in enumerate(LAYERS):
        for entry in entries:
            matches = module == entry or (entry != "dcling_jax" and module.startswith(entry + "."))
            if matches and len(entry) > best_len:
                best, best_len = index, len(entry)
    if best is None:
        raise AssertionError(f"{module} is in no layer; place it in tests/test_layers.py's LAYERS")
    return best


def imported_modules(node: ast.AST, importer: str, is_package: bool) -> list[str]:
    """The project modules an Import / ImportFrom node loads (`from pkg import name` counts as `pkg.name`
    when that is a module)."""
    if isinstance(node, ast.Import):
        names = [alias.name for alias in node.names]
    else:
        if node.level:
            base = importer.split(".")
            base = base[: len(base) - node.level + (1 if is_package else 0)]
            prefix = ".".join(base + ([node.module] if node.module else []))
        else:
            prefix = node.module
        names = [f"{prefix}.{alias.name}" if f"{prefix}.{alias.name}" in MODULES else prefix for alias in node.names]
    return [name for name in names if name.split(".")[0] in PACKAGES]


def upward_imports(sources: dict[str, str] | None = None) -> list[str]:
    """One line per import that reaches a higher layer: file, line, importer and imported module. `sources`
    replaces the text of the modules it names (for testing the checker)."""
    problems = []
    for importer, path in MODULES.items():
        own = layer_of(importer)
        source = (sources or {}).get(importer)
        tree = ast.parse(path.read_text() if source is None else source, filename=str(path))
        for node in ast.walk(tree):
            if not isinstance(node, (ast.Import, ast.ImportFrom)):
                continue
            for imported in imported_modules(node, importer, path.name == "__init__.py"):
                if layer_of(imported) > own:
                    problems.append(
                        f"{path.relative_to(ROOT)}:{node.lineno}: {importer} (layer {LAYERS[own][0]}) imports "
                        f"{imported} (layer {LAYERS[layer_of(imported)][0]}), which runs back up the layers"
                    )
    return problems


def test_every_module_is_in_a_layer_and_every_layer_names_modules():
    for module in MODULES:
        layer_of(module)
    stale = [entry for entries in LAYERS for entry in entries if entry not in MODULES]
    assert not stale, f"LAYERS names modules that do not exist: {stale}"


def test_no_import_runs_back_up_the_layers():
    problems = upward_imports()
    assert not problems, "\n".join(problems)


@pytest.mark.parametrize(
    "importer, source, expected",
    [
        ("dcling_jax.training.fit", "from dcling_jax.navigation.policy import Policy", "dcling_jax.navigation.policy"),
        ("dcling_jax.data.loader", "from dcling_jax import methods", "dcling_jax.methods"),
        ("dcling_jax.nn.layers", "from . import ops", "dcling_jax.nn.ops"),
        ("dcling_jax.cli", "from dcling_jax.cli import train", "dcling_jax.cli.train"),
        ("dcling_jax.weights", "import convert.torch_nomad", "convert.torch_nomad"),
    ],
)
def test_the_checker_resolves_absolute_relative_and_package_imports(importer, source, expected):
    node = ast.parse(source).body[0]
    assert imported_modules(node, importer, importer == "dcling_jax.cli") == [expected]


def test_the_checker_names_the_file_line_and_module_of_an_upward_import():
    source = "import numpy\n\n\ndef f():\n    from dcling_jax.navigation.policy import Policy\n"
    problems = upward_imports({module: "" for module in MODULES} | {"dcling_jax.training.fit": source})
    assert problems == [
        "dcling_jax/training/fit.py:5: dcling_jax.training.fit (layer dcling_jax.training) imports "
        "dcling_jax.navigation.policy (layer dcling_jax.navigation), which runs back up the layers"
    ]

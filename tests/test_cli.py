"""The `dcling` command's own behaviour: its help is fast because building the parser imports no jax."""

from __future__ import annotations

import subprocess
import sys
import textwrap

HEAVY = ("jax", "jaxlib", "flax", "optax", "orbax", "torch", "mujoco", "tensorboardX")


def test_building_the_parser_and_its_help_imports_no_jax():
    script = textwrap.dedent(
        f"""
        import sys
        from dcling_jax.cli import build_parser
        parser = build_parser()
        parser.format_help()
        parser.parse_args(["train", "--config", "c.yaml"])
        print(sorted(m for m in sys.modules if m.split(".")[0] in {HEAVY!r}))
        """
    )
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "[]", f"imported by `dcling --help`: {done.stdout.strip()}"


def test_python_m_dcling_jax_cli_runs_the_command():
    done = subprocess.run([sys.executable, "-m", "dcling_jax.cli", "--help"], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert done.stdout.startswith("usage: dcling ") and "export-torch" in done.stdout

"""The library imports without torch or TensorFlow, even where they are installed (torch is, for the converter
and the tests): training, offline evaluation, the policy and closed-loop episodes load neither."""

import subprocess
import sys

MODULES = [
    "dcling_jax.training.fit",
    "dcling_jax.evaluation.offline",
    "dcling_jax.navigation.policy",
    "dcling_jax.sim.episodes",
]
FORBIDDEN = ["torch", "tensorflow"]


def test_training_evaluation_and_navigation_import_neither_torch_nor_tensorflow():
    script = "; ".join(
        [f"import {module}" for module in MODULES]
        + ["import sys", f"print(sorted(name for name in {FORBIDDEN!r} if name in sys.modules))"]
    )
    result = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, check=True)
    assert result.stdout.strip() == "[]"

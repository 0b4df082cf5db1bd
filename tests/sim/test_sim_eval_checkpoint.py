"""`dcling sim eval --checkpoint` with a real (tiny, random) NoMaD checkpoint runs every scenario end to end."""

from __future__ import annotations

import json

import jax
import numpy as np
from flax import traverse_util

from dcling_jax.actions import NOMAD_ACTION_STATS
from dcling_jax.cli import main
from dcling_jax.methods import get_method
from dcling_jax.models.config import NomadConfig
from dcling_jax.models.nomad import example_inputs
from dcling_jax.models.store import ModelMeta, save_model
from dcling_jax.sim.scenes import SCENARIOS

TINY = NomadConfig(
    encoding_size=64, width_mult=0.25, depth_mult=0.25, mha_num_attention_layers=1,
    down_dims=(16, 32, 64), diffusion_step_embed_dim=32, image_size=(32, 32),
)


def _tiny_nomad_checkpoint(path):
    """Random NoMaD parameters (kernels N(0, 1/fan_in), the rest small), drawn into `eval_shape`'s shapes."""
    shapes = jax.eval_shape(get_method("nomad").model(TINY).init, jax.random.key(0), *example_inputs(TINY))
    rng = np.random.default_rng(0)
    flat = {}
    for name, leaf in traverse_util.flatten_dict(shapes["params"], sep="/").items():
        z = rng.standard_normal(leaf.shape)
        fan_in = max(int(np.prod(leaf.shape[:-1])), 1)
        flat[name] = (1 + 0.1 * z if name.endswith("scale") else 0.1 * z if name.endswith("bias") else z / np.sqrt(fan_in))
    params = traverse_util.unflatten_dict({k: v.astype(np.float32) for k, v in flat.items()}, sep="/")
    return save_model(path, params, ModelMeta("nomad", TINY, NOMAD_ACTION_STATS.to_dict()))


def test_sim_eval_runs_all_scenarios_with_a_checkpoint(tmp_path, capsys):
    ckpt = _tiny_nomad_checkpoint(tmp_path / "nomad_tiny")
    out = tmp_path / "eval"
    argv = ["sim", "eval", "--checkpoint", str(ckpt), "--scenario", "all", "--trials", "1",
            "--image-size", "32", "24", "--max-steps", "4", "--out", str(out)]
    assert main(argv) == 0
    lines = [json.loads(line) for line in capsys.readouterr().out.splitlines() if line.startswith("{")]
    assert [line["scenario"] for line in lines] == list(SCENARIOS)
    for name in SCENARIOS:
        summary = json.loads((out / f"{name}_summary.json").read_text())
        assert 0.0 <= summary["success_rate"] <= 1.0
        assert summary["per_trial"] and (out / f"{name}_trial00.png").is_file()

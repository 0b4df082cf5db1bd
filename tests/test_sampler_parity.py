"""Full-model DDPM sampling reproduces the reference's deployment runs (goal-conditioned `gc_*`, exploration `ex_*`).

The real U-Net with the converted seed-0 weights runs inside `diffusion.sample` from the reference's x_T and
per-step noise, conditioned on the reference's `gc_obs_cond` / `ex_obs_cond` (both runs in one batch of 16, one
jitted call). Every step's noise prediction, clipped x_0 estimate and sample, the final normalised deltas, the
waypoints (`actions.get_action`) and the executed waypoint (`waypoints[0][2] * max_v / rate`) are compared.

`sampler_parity_rows(params, ref)` returns name -> (ours, reference, tolerance); `experiments/parity_report.py`
writes the maxima reached to PARITY.md.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from dcling_jax import diffusion
from dcling_jax.actions import deployment_metres_per_unit, get_action
from dcling_jax.models.config import NomadConfig
from dcling_jax.models.nomad import NoMaD

CONFIG = NomadConfig()
MODEL = NoMaD(CONFIG)
RUNS = ("gc", "ex")
# At the first step (t = 9) the x_0 estimate divides by sqrt(alphas_cumprod[9]) = 0.0049, which turns the ~2e-6
# float rounding of the noise prediction into ~2e-4; it has its own row. Everything after it is back to ~1e-5,
# but for the next x_0 estimate and sample (1/sqrt(alphas_cumprod[8]) = 6.4), which stay under 4e-5.
TOLERANCES = {
    **{f"{run}_noise_pred": 5e-5 for run in RUNS},
    **{f"{run}_pred_x0_t9": 1e-3 for run in RUNS},
    **{f"{run}_pred_x0": 1e-4 for run in RUNS},
    **{f"{run}_trajectory": 1e-4 for run in RUNS},
    **{f"{run}_final_naction": 2e-5 for run in RUNS},
    **{f"{run}_waypoints": 1e-4 for run in RUNS},
    **{f"{run}_chosen_waypoint": 1e-6 for run in RUNS},
}


@jax.jit
def _sample(params, init_noise, step_noises, context):
    schedule = diffusion.ddpm_schedule(CONFIG.num_diffusion_iters)

    def denoise(x, t):
        return MODEL.apply({"params": params}, x, t, context, method=NoMaD.predict_noise)

    result = diffusion.sample(schedule, denoise, init_noise, step_noises)
    waypoints = get_action(result.actions)
    return {
        "noise_pred": result.noise_pred,
        "pred_x0": result.pred_x0,
        "trajectory": result.trajectory,
        "final_naction": result.actions,
        "waypoints": waypoints,
        "chosen_waypoint": waypoints[:, 2] * deployment_metres_per_unit(),
    }


def sampler_outputs(params, ref) -> dict[str, np.ndarray]:
    """`{run}_{array}` for both reference runs, from one jitted sampling call on their concatenated batches."""
    n = ref["gc_init_noise"].shape[0]
    out = _sample(
        params,
        jnp.concatenate([ref[f"{run}_init_noise"] for run in RUNS]),
        jnp.concatenate([ref[f"{run}_step_noise"] for run in RUNS], axis=1),
        jnp.concatenate([ref[f"{run}_obs_cond"] for run in RUNS]),
    )
    rows = {}
    for i, run in enumerate(RUNS):
        part = slice(i * n, (i + 1) * n)
        for name, value in out.items():
            value = np.asarray(value)
            if name == "chosen_waypoint":
                rows[f"{run}_{name}"] = value[i * n]  # the first sample of the run is the one executed
            elif value.ndim == 4:
                rows[f"{run}_{name}"] = value[:, part]
            else:
                rows[f"{run}_{name}"] = value[part]
    return rows


def sampler_parity_rows(params, ref, outputs: dict | None = None) -> dict[str, tuple[np.ndarray, np.ndarray, float]]:
    """name -> (ours, reference, absolute tolerance) for both deployment sampling runs. `{run}_pred_x0_t9` is
    step 0 (timestep 9) of the x_0 estimates, `{run}_pred_x0` the other nine steps."""
    outputs = sampler_outputs(params, ref) if outputs is None else outputs
    pairs = {}
    for run in RUNS:
        pairs[f"{run}_pred_x0_t9"] = (outputs[f"{run}_pred_x0"][0], ref[f"{run}_pred_x0"][0])
        pairs[f"{run}_pred_x0"] = (outputs[f"{run}_pred_x0"][1:], ref[f"{run}_pred_x0"][1:])
        for name in ("noise_pred", "trajectory", "final_naction", "waypoints", "chosen_waypoint"):
            pairs[f"{run}_{name}"] = (outputs[f"{run}_{name}"], ref[f"{run}_{name}"])
    assert pairs.keys() == TOLERANCES.keys()
    return {name: (*pairs[name], tol) for name, tol in TOLERANCES.items()}


@pytest.fixture(scope="module")
def rows(seed0_params, ref):
    return sampler_parity_rows(seed0_params, ref)


@pytest.mark.parametrize("name", list(TOLERANCES))
def test_sampling_matches_reference(rows, name):
    ours, reference, tol = rows[name]
    assert ours.shape == reference.shape
    assert float(np.max(np.abs(ours - reference))) < tol


def test_runs_use_the_reference_timesteps_and_conditions(ref):
    schedule = diffusion.ddpm_schedule(CONFIG.num_diffusion_iters)
    for run in RUNS:
        np.testing.assert_array_equal(np.asarray(schedule.timesteps), ref[f"{run}_timesteps"])
    np.testing.assert_array_equal(ref["gc_obs_cond"], np.repeat(ref["out_obsgoal_cond_nomask"][:1], 8, axis=0))
    np.testing.assert_array_equal(ref["ex_obs_cond"], np.repeat(ref["out_obsgoal_cond_mask"][1:], 8, axis=0))

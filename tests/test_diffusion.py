"""DDPM schedule and sampler against the public diffusers 0.11.1 scheduler (tests/reference vectors)."""

from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from dcling_jax import diffusion

REF = np.load(Path(__file__).parent / "reference" / "nomad_vectors_seed0.npz")
STEP_TOL = 1e-5


@pytest.fixture(scope="module")
def schedule():
    return diffusion.ddpm_schedule(10)


def test_schedule_matches_reference_bitwise(schedule):
    np.testing.assert_array_equal(np.asarray(schedule.betas), REF["ddpm_betas"])
    np.testing.assert_array_equal(np.asarray(schedule.alphas_cumprod), REF["ddpm_alphas_cumprod"])
    np.testing.assert_array_equal(np.asarray(schedule.timesteps), REF["ddpm_timesteps"])
    assert schedule.betas[-1] == np.float32(0.999)


def test_add_noise_matches_reference_training_path(schedule):
    noisy = diffusion.add_noise(
        schedule, REF["loss_naction"], REF["loss_in_noise"], jnp.asarray(REF["loss_in_timesteps"])
    )
    np.testing.assert_allclose(np.asarray(noisy), REF["loss_noisy_action"], atol=1e-6, rtol=0)


def _replay(schedule, run):
    """Sample with the reference's own per-step noise predictions as the model output."""
    noise_pred = jnp.asarray(REF[f"{run}_noise_pred"])
    last = schedule.num_train_timesteps - 1

    def denoise_fn(x, t):
        return noise_pred[last - t]

    return jax.jit(lambda x, z: diffusion.sample(schedule, denoise_fn, x, z))(
        REF[f"{run}_init_noise"], REF[f"{run}_step_noise"]
    )


@pytest.mark.parametrize("run", ["gc", "ex"])
def test_sampler_step_chain_matches_reference(schedule, run):
    result = _replay(schedule, run)
    np.testing.assert_array_equal(np.asarray(result.noise_pred), REF[f"{run}_noise_pred"])
    for name, ours in [
        ("pred_x0", result.pred_x0),
        ("trajectory", result.trajectory),
        ("final_naction", result.actions),
    ]:
        np.testing.assert_allclose(np.asarray(ours), REF[f"{run}_{name}"], atol=STEP_TOL, rtol=0, err_msg=name)


def test_final_step_adds_no_noise(schedule):
    x = jnp.linspace(-2, 2, 16).reshape(1, 8, 2)
    eps = jnp.full_like(x, 0.3)
    out_a, _ = diffusion.ddpm_step(schedule, eps, jnp.int32(0), x, jnp.zeros_like(x))
    out_b, _ = diffusion.ddpm_step(schedule, eps, jnp.int32(0), x, jnp.full_like(x, 5.0))
    np.testing.assert_array_equal(np.asarray(out_a), np.asarray(out_b))
    out_c, _ = diffusion.ddpm_step(schedule, eps, jnp.int32(3), x, jnp.full_like(x, 5.0))
    assert not np.allclose(np.asarray(out_a), np.asarray(out_c))


def test_pred_x0_is_clipped(schedule):
    x = jnp.full((2, 8, 2), 3.0)
    _, pred_x0 = diffusion.ddpm_step(schedule, jnp.zeros_like(x), jnp.int32(5), x, jnp.zeros_like(x))
    np.testing.assert_array_equal(np.asarray(pred_x0), 1.0)


def test_sampling_noise_is_seeded_and_zero_at_last_step(schedule):
    init_a, steps_a = diffusion.sampling_noise(jax.random.key(3), schedule, (4, 8, 2))
    init_b, steps_b = diffusion.sampling_noise(jax.random.key(3), schedule, (4, 8, 2))
    init_c, _ = diffusion.sampling_noise(jax.random.key(4), schedule, (4, 8, 2))
    assert init_a.shape == (4, 8, 2) and steps_a.shape == (10, 4, 8, 2)
    np.testing.assert_array_equal(np.asarray(init_a), np.asarray(init_b))
    np.testing.assert_array_equal(np.asarray(steps_a), np.asarray(steps_b))
    assert not np.allclose(np.asarray(init_a), np.asarray(init_c))
    np.testing.assert_array_equal(np.asarray(steps_a[-1]), 0.0)
    assert float(jnp.std(steps_a[:-1])) == pytest.approx(1.0, abs=0.1)


def test_sampler_with_zero_noise_model_converges_into_clip_range(schedule):
    init, steps = diffusion.sampling_noise(jax.random.key(0), schedule, (16, 8, 2))
    result = jax.jit(lambda a, b: diffusion.sample(schedule, lambda x, t: jnp.zeros_like(x), a, b))(init, steps)
    assert result.trajectory.shape == (10, 16, 8, 2)
    assert float(jnp.max(jnp.abs(result.actions))) <= 1.0 + 1e-6
    np.testing.assert_array_equal(np.asarray(result.actions), np.asarray(result.trajectory[-1]))


def test_sampler_rejects_mismatched_step_noise(schedule):
    with pytest.raises(ValueError, match="step_noises"):
        diffusion.sample(schedule, lambda x, t: x, jnp.zeros((2, 8, 2)), jnp.zeros((9, 2, 8, 2)))

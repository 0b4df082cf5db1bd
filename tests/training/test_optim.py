"""The optimiser, LR schedule and EMA against hand-computed values and torch.optim.AdamW."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest
import torch

from dcling_jax.training.config import config_from_dict
from dcling_jax.training.optim import adamw, ema_decay, ema_update, lr_schedule, optimizer_from_config


def test_lr_schedule_warms_up_from_zero_then_follows_the_cosine_to_the_floor():
    lr, floor, total, warmup = 1e-3, 1e-5, 10, 4
    schedule = lr_schedule(lr, total, warmup, floor)

    def cosine(k):
        return floor + (lr - floor) * (1 + math.cos(math.pi * (k - warmup) / (total - warmup))) / 2

    expected = {0: 0.0, 1: lr / 4, 2: lr / 2, 4: lr, 5: cosine(5), 7: cosine(7), 9: cosine(9), 10: floor, 25: floor}
    for step, value in expected.items():
        assert float(schedule(step)) == pytest.approx(value, rel=1e-6, abs=1e-12), step


def test_lr_schedule_without_warmup_starts_at_the_peak():
    schedule = lr_schedule(2e-4, 8)
    assert float(schedule(0)) == pytest.approx(2e-4)
    assert float(schedule(4)) == pytest.approx(1e-4, rel=1e-6)
    assert float(schedule(8)) == pytest.approx(0.0, abs=1e-12)


def test_lr_schedule_refuses_a_warmup_as_long_as_the_run():
    with pytest.raises(ValueError, match="warmup_epochs"):
        lr_schedule(1e-3, 5, 5)


def test_optimizer_from_config_counts_epochs_in_steps():
    dataset = {"d": {"data_folder": "x", "train": "t", "metric_waypoint_spacing": 0.25}}
    config = config_from_dict({"method": "dcling", "datasets": dataset, "epochs": 3, "warmup_epochs": 1, "lr": 1e-3})
    _, schedule = optimizer_from_config(config, steps_per_epoch=5)
    assert float(schedule(0)) == 0.0
    assert float(schedule(5)) == pytest.approx(1e-3)
    assert float(schedule(10)) == pytest.approx(5e-4, rel=1e-5)
    assert float(schedule(15)) == pytest.approx(0.0, abs=1e-12)


def _grads(seed, shapes):
    rng = np.random.default_rng(seed)
    return [rng.normal(size=s).astype(np.float32) for s in shapes]


def test_adamw_two_steps_match_the_hand_computed_update():
    lr, wd, b1, b2, eps = 1e-2, 0.01, 0.9, 0.999, 1e-8
    shapes = [(3, 4), (5,)]
    params = _grads(0, shapes)
    grads = [_grads(1, shapes), _grads(2, shapes)]
    tx = adamw(lr, wd)
    state = tx.init(params)
    p_jax = params
    for g in grads:
        updates, state = tx.update(g, state, p_jax)
        p_jax = optax.apply_updates(p_jax, updates)

    p = [x.astype(np.float64) for x in params]
    m = [np.zeros_like(x) for x in p]
    v = [np.zeros_like(x) for x in p]
    for t, g in enumerate(grads, start=1):
        for i, gi in enumerate(g):
            m[i] = b1 * m[i] + (1 - b1) * gi
            v[i] = b2 * v[i] + (1 - b2) * gi**2
            m_hat, v_hat = m[i] / (1 - b1**t), v[i] / (1 - b2**t)
            p[i] = p[i] - lr * (m_hat / (np.sqrt(v_hat) + eps) + wd * p[i])
    for got, want in zip(p_jax, p):
        np.testing.assert_allclose(np.asarray(got), want, rtol=1e-6, atol=1e-7)


def test_adamw_matches_torch_adamw_with_its_defaults():
    shapes = [(6, 2), (4,)]
    params = _grads(3, shapes)
    steps = [_grads(10 + k, shapes) for k in range(5)]
    lr = 3e-3
    tx = adamw(lr)
    state = tx.init(params)
    p_jax = params
    for g in steps:
        updates, state = tx.update(g, state, p_jax)
        p_jax = optax.apply_updates(p_jax, updates)

    p_torch = [torch.nn.Parameter(torch.tensor(x)) for x in params]
    optimizer = torch.optim.AdamW(p_torch, lr=lr)
    for g in steps:
        for param, gi in zip(p_torch, g):
            param.grad = torch.tensor(gi)
        optimizer.step()
    for got, want in zip(p_jax, p_torch):
        np.testing.assert_allclose(np.asarray(got), want.detach().numpy(), rtol=1e-5, atol=1e-7)


def _run(tx, params, steps):
    state = tx.init(params)
    for g in steps:
        updates, state = tx.update(g, state, params)
        params = optax.apply_updates(params, updates)
    return params


def test_clipping_clamps_each_gradient_element_as_the_public_train_hook():
    """nomad.yaml's `clipping` / `max_norm`: the public train.py clamps every gradient element with a hook."""
    shapes = [(6, 2), (4,)]
    params = _grads(3, shapes)
    steps = [[3.0 * g for g in _grads(10 + k, shapes)] for k in range(4)]
    lr, max_norm = 3e-3, 0.5
    p_jax = _run(adamw(lr, clamp=max_norm), params, steps)

    p_torch = [torch.nn.Parameter(torch.tensor(x)) for x in params]
    for param in p_torch:
        param.register_hook(lambda grad: torch.clamp(grad, -max_norm, max_norm))
    optimizer = torch.optim.AdamW(p_torch, lr=lr)
    for g in steps:
        optimizer.zero_grad()
        sum((param * torch.tensor(gi)).sum() for param, gi in zip(p_torch, g)).backward()
        optimizer.step()
    for got, want in zip(p_jax, p_torch):
        np.testing.assert_allclose(np.asarray(got), want.detach().numpy(), rtol=1e-5, atol=1e-7)
    unclamped = _run(adamw(lr), params, steps)
    assert not all(np.allclose(a, b, rtol=1e-5) for a, b in zip(unclamped, p_jax))


def test_config_clipping_clamps_elements_and_global_clip_norm_scales_the_norm():
    params = {"w": jnp.ones(4)}
    steps = [{"w": jnp.array([3.0, -4.0, 0.1, 0.0]) * (k + 1)} for k in range(3)]
    base = {"method": "nomad_ft", "datasets": {"d": {"data_folder": "x", "train": "x/train"}}, "warmup": False, "lr": 1e-2}
    clamped, schedule = optimizer_from_config(config_from_dict({**base, "clipping": True, "max_norm": 1.0}), 10)
    scaled, _ = optimizer_from_config(config_from_dict({**base, "global_clip_norm": 1.0}), 10)
    plain = adamw(schedule)
    want_clamped = _run(plain, params, [{"w": jnp.clip(g["w"], -1, 1)} for g in steps])
    want_scaled = _run(plain, params, [{"w": g["w"] / jnp.linalg.norm(g["w"])} for g in steps])
    np.testing.assert_allclose(_run(clamped, params, steps)["w"], want_clamped["w"], rtol=1e-6)
    np.testing.assert_allclose(_run(scaled, params, steps)["w"], want_scaled["w"], rtol=1e-6)
    assert not np.allclose(want_clamped["w"], want_scaled["w"], rtol=1e-5)


def test_ema_decay_follows_the_diffusers_schedule():
    for n in (0, 1):
        assert float(ema_decay(n)) == 0.0
    for n in (2, 3, 10, 1000):
        assert float(ema_decay(n)) == pytest.approx(min(0.9999, 1 - n**-0.75), rel=1e-6)
    assert float(ema_decay(10**7)) == pytest.approx(0.9999, rel=1e-7)


def test_ema_update_matches_its_formula_over_several_steps():
    rng = np.random.default_rng(4)
    params = [{"a": rng.normal(size=(3,)).astype(np.float32), "b": rng.normal(size=(2, 2)).astype(np.float32)}
              for _ in range(6)]
    update = jax.jit(ema_update)
    ema = params[0]
    want = {k: v.astype(np.float64) for k, v in params[0].items()}
    for n, p in enumerate(params[1:]):
        ema = update(ema, p, jnp.asarray(n))
        decay = 0.0 if n <= 1 else min(0.9999, 1 - n**-0.75)
        want = {k: decay * want[k] + (1 - decay) * p[k] for k in want}
    for k in want:
        np.testing.assert_allclose(np.asarray(ema[k]), want[k], rtol=1e-5, atol=1e-7)
        assert ema[k].dtype == jnp.float32
    np.testing.assert_array_equal(update(params[0], params[1], 0)["a"], params[1]["a"])

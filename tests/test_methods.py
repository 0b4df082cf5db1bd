"""D-CLING's zero-init equivalence and ControlNet gradients, the frozen subtree, and the methods' parameter counts.

The tests' tiny model (tests/helpers/tiny.py: EfficientNet width/depth 0.25 at 32 x 32, encoding 64, U-Net
(16, 32), one attention layer) keeps compilation short; every function is jitted once per shape and reused across
hypothesis draws. The NoMaD weights are random draws into the shapes of `jax.eval_shape(init)` (no compilation),
then put in place by `Method.init(config, key, nomad_params)`. Full-size counts use `jax.eval_shape` only.
"""

from __future__ import annotations

import functools
import re

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest
from flax import traverse_util
from hypothesis import given, settings
from hypothesis import strategies as st

from dcling_jax.actions import NOMAD_ACTION_STATS
from dcling_jax.diffusion import ddpm_schedule
from dcling_jax.methods import Method, get_method
from dcling_jax.models.config import NomadConfig
from dcling_jax.models import dcling, early_fusion
from dcling_jax.models.nomad import example_inputs
from dcling_jax.nn.efficientnet import EfficientNet
from dcling_jax.nn.unet1d import block_widths
from dcling_jax.training.loss import LossConfig
from dcling_jax.training.optim import adamw
from dcling_jax.training.state import TrainState
from dcling_jax.training.steps import make_steps
from tests.helpers.compile_mode import fast_compile
from tests.helpers.tiny import BATCH, TINY, random_batch, random_params

DRAWS = settings(max_examples=4, deadline=None)


def n_params(tree) -> int:
    return sum(int(np.prod(np.shape(x))) for x in jax.tree.leaves(tree))


@functools.cache
def param_shapes(method_name: str, config: NomadConfig) -> dict:
    return get_method(method_name).param_shapes(config)


def random_inputs(seed: int, goal_mask, timesteps, depth_scale: float) -> dict:
    """Normalised-range images, depth in [0, depth_scale], noisy actions, the drawn masks and steps."""
    rng = np.random.default_rng(seed)
    w, h = TINY.image_size
    t = TINY.num_obs_frames
    return {
        "obs": rng.standard_normal((BATCH, t, h, w, 3)).astype(np.float32),
        "goal": rng.standard_normal((BATCH, h, w, 3)).astype(np.float32),
        "depth": (depth_scale * rng.uniform(0, 1, (BATCH, t, h, w))).astype(np.float32),
        "mask": np.asarray(goal_mask, np.int32),
        "noisy": rng.standard_normal((BATCH, TINY.len_traj_pred, 2)).astype(np.float32),
        "step": np.asarray(timesteps, np.int32),
    }


@functools.cache
def forward_fn(method_name: str):
    """jit(params, inputs) -> (noise prediction, distance) through the method's three entry points."""
    method = get_method(method_name)

    def forward(params, x):
        depth = x["depth"] if method.needs_depth else None
        context = method.encode(TINY, params, x["obs"], x["goal"], x["mask"], depth)
        noise = method.predict_noise(TINY, params, x["noisy"], x["step"], context)
        return noise, method.predict_distance(TINY, params, context)

    return jax.jit(forward)


@pytest.fixture(scope="module")
def nomad_params():
    return random_params("nomad", seed=0)  # a random 'pre-trained' NoMaD


# dcling_rgb under -m slow (its init and forward compile for about 55 s on 2 cores): it is the same adapter with a
# 3-channel input embedding, so the zero projections are covered in the default run by the dcling case, and what
# differs by test_dcling_rgb_is_dcling_with_a_three_channel_copy.
@pytest.fixture(scope="module", params=["dcling", pytest.param("dcling_rgb", marks=pytest.mark.slow),
                                        pytest.param("dcling_zd", marks=pytest.mark.slow)])
def dcling_at_init(request, nomad_params):
    name = request.param
    with fast_compile():  # the init program of `dcling train --init` (tests/training/test_train_cli.py)
        params = get_method(name).init(TINY, jax.random.key(1, impl="rbg"), nomad_params)
    return name, params, forward_fn(name)


input_draws = dict(
    seed=st.integers(0, 2**31 - 1),
    goal_mask=st.lists(st.integers(0, 1), min_size=BATCH, max_size=BATCH),
    timesteps=st.lists(st.integers(0, TINY.num_diffusion_iters - 1), min_size=BATCH, max_size=BATCH),
    depth_scale=st.sampled_from([0.0, 0.3, 1.0]),
)


@DRAWS
@given(**input_draws)
def test_dcling_at_init_is_nomad_bitwise(dcling_at_init, nomad_params, seed, goal_mask, timesteps, depth_scale):
    """The zero projections make D-CLING's noise prediction and distance equal NoMaD's, bit for bit."""
    name, params, forward = dcling_at_init
    x = random_inputs(seed, goal_mask, timesteps, depth_scale)
    noise, dist = forward(params, x)
    ref_noise, ref_dist = forward_fn("nomad")(nomad_params, x)
    np.testing.assert_array_equal(np.asarray(noise), np.asarray(ref_noise), err_msg=name)
    np.testing.assert_array_equal(np.asarray(dist), np.asarray(ref_dist), err_msg=name)


def test_nomad_ft_init_starts_from_the_given_nomad_and_trains_all_of_it(nomad_params):
    """What `dcling train --init` gives full fine-tuning: exactly the pre-trained NoMaD, every parameter trainable."""
    method = get_method("nomad_ft")
    with fast_compile():  # the init program of `dcling train` for nomad_ft (tests/training/test_train_cli.py)
        params = method.init(TINY, jax.random.key(3, impl="rbg"), nomad_params)
    frozen, trainable = method.split(params)
    assert not jax.tree.leaves(frozen)
    flat, nomad = (traverse_util.flatten_dict(tree, sep="/") for tree in (trainable, nomad_params))
    assert flat.keys() == nomad.keys()
    for key, value in nomad.items():
        np.testing.assert_array_equal(flat[key], value, err_msg=key)


def test_dcling_init_puts_nomad_in_both_branches_and_zeroes_every_projection(dcling_at_init, nomad_params):
    name, params, _ = dcling_at_init
    flat = traverse_util.flatten_dict(params, sep="/")
    nomad = traverse_util.flatten_dict(nomad_params, sep="/")
    for key, value in nomad.items():
        np.testing.assert_array_equal(flat[f"rgb/{key}"], value, err_msg=key)
        if not key.startswith("dist_pred_net/"):
            np.testing.assert_array_equal(flat[f"depth/{key}"], value, err_msg=key)
    zero = [k for k in flat if k.startswith("zero_proj_")]
    assert len(zero) == 2 * (len(block_widths(TINY.down_dims)) + 1 + (name == "dcling_zd"))  # Z_l, Z_0 (, Z_d)
    assert all(not np.any(flat[k]) for k in zero), name
    in_channels = 3 if name == "dcling_rgb" else 4
    np.testing.assert_array_equal(flat["rgbd_input/kernel"], np.eye(in_channels, 3))
    assert not np.any(flat["rgbd_input/bias"])


class _Adapter(nn.Module):
    """A toy method's model with NoMaD's init signature: a NoMaD part, its copy and a fresh layer."""

    config: NomadConfig

    @nn.compact
    def __call__(self, obs, goal, mask, actions, step, depth=None):
        return nn.Dense(3, name="nomad")(actions) + nn.Dense(3, name="copy")(actions) + nn.Dense(3, name="fresh")(actions)


def test_init_draws_only_the_unreplaced_leaves_and_draws_them_as_the_full_initialisation():
    """`Method.init` compiles only the leaves nothing replaces; they equal the full initialisation's bitwise."""
    method = Method("toy", _Adapter, ((r".*", "trainable"),), needs_depth=False, base_prefix=("nomad",),
                    copies=(("copy",),))
    key = jax.random.key(4, impl="rbg")
    full = jax.device_get(jax.jit(_Adapter(TINY).init)(key, *example_inputs(TINY))["params"])
    given = jax.tree.map(lambda x: np.full_like(x, 7.0), full["nomad"])

    params = method.init(TINY, key, given)
    np.testing.assert_array_equal(params["fresh"]["kernel"], full["fresh"]["kernel"])
    assert np.any(params["fresh"]["kernel"])
    for part in ("nomad", "copy"):
        jax.tree.map(np.testing.assert_array_equal, params[part], given)

    scratch = method.init(TINY, key)  # no NoMaD given: its part drawn too, and copied
    for part in ("nomad", "fresh"):
        jax.tree.map(np.testing.assert_array_equal, scratch[part], full[part])
    jax.tree.map(np.testing.assert_array_equal, scratch["copy"], full["nomad"])


def recording(tx: optax.GradientTransformation) -> optax.GradientTransformation:
    """`tx`, with the gradients of the latest update kept as the first part of the optimiser state."""

    def init(params):
        return jax.tree.map(jnp.zeros_like, params), tx.init(params)

    def update(grads, state, params=None):
        updates, inner = tx.update(grads, state[1], params)
        return updates, (grads, inner)

    return optax.GradientTransformation(init, update)


@pytest.fixture(scope="module")
def dcling_training(nomad_params):
    """D-CLING with Z_d (dcling_zd: every zero projection of dcling and one more) from NoMaD with a constant LR
    1e-3 (no warm-up: step 0 already moves the parameters); goals always visible, so that the distance loss, and
    with it Z_d's gradient, is on in every batch."""
    method = get_method("dcling_zd")
    with fast_compile():  # as in `dcling_at_init`
        frozen, trainable = method.split(method.init(TINY, jax.random.key(2, impl="rbg"), nomad_params))
    tx = recording(adamw(1e-3))
    steps = make_steps(method, TINY, tx, ddpm_schedule(TINY.num_diffusion_iters), NOMAD_ACTION_STATS,
                       LossConfig(goal_mask_prob=0.0))
    return method, frozen, trainable, tx, steps


def flat_grads(state) -> dict:
    return traverse_util.flatten_dict(jax.device_get(state.opt_state[0]), sep="/")


@pytest.mark.slow
@settings(max_examples=2, deadline=None)
@given(seed=st.integers(0, 2**31 - 1))
def test_dcling_training_keeps_frozen_bitwise_and_moves_only_through_the_zero_projections(
    dcling_training, nomad_params, seed
):
    method, frozen, trainable, tx, steps = dcling_training
    frozen_before = jax.tree.map(np.array, frozen)
    state = TrainState.create(trainable, tx, seed)
    batch = random_batch(seed)

    state, _ = steps.train_step(frozen, state, batch)
    grads = flat_grads(state)
    for key, g in grads.items():
        if key.startswith(("zero_proj_block_", "zero_proj_dist/")):
            assert np.any(g), f"step 0: {key} got no gradient"
        else:  # the depth copy, rgbd_input and Z_0: every path to the loss passes a zero projection
            assert not np.any(g), f"step 0: {key} has a non-zero gradient {np.max(np.abs(g))}"
    assert any(k.startswith("depth/") for k in grads) and "rgbd_input/kernel" in grads

    state, _ = steps.train_step(frozen, state, batch)
    grads = flat_grads(state)
    assert np.any(grads["zero_proj_cond/kernel"]), "step 1: Z_0 still has no gradient once the Z_l are non-zero"
    assert np.any(grads["depth/noise_pred_net/down_modules_0_0/blocks_0/block_0/kernel"])
    assert np.any(grads["depth/vision_encoder/obs_encoder/conv_stem/kernel"])

    state, _ = steps.train_step(frozen, state, batch)
    jax.tree.map(np.testing.assert_array_equal, jax.device_get(frozen), frozen_before)

    x = random_inputs(seed, [0] * BATCH, [TINY.num_diffusion_iters - 1] * BATCH, 1.0)
    noise, dist = forward_fn(method.name)(method.merge(frozen, jax.device_get(state.trainable)), x)
    ref_noise, ref_dist = forward_fn("nomad")(nomad_params, x)
    assert np.max(np.abs(np.asarray(noise) - np.asarray(ref_noise))) > 1e-6
    assert np.max(np.abs(np.asarray(dist) - np.asarray(ref_dist))) > 0


def test_full_size_nomad_ef_has_the_documented_parameter_count():
    """NoMaD + an EfficientNet-B0 with a 1-channel stem + compress_depth_enc (1280 -> 256) + fusion_proj
    (512 -> 256), counted from the parts; equal to the figure in models/early_fusion.py's docstring."""
    config = NomadConfig()
    d = config.encoding_size
    nomad = n_params(param_shapes("nomad", config))
    depth_encoder = jax.eval_shape(EfficientNet().init, jax.random.key(0), jnp.zeros((1, 96, 96, 1)))["params"]
    head_width = 1280
    expected = nomad + n_params(depth_encoder) + (head_width * d + d) + (2 * d * d + d)
    shapes = param_shapes("nomad_ef", config)
    frozen, trainable = get_method("nomad_ef").split(shapes)
    assert n_params(frozen) == 0
    assert n_params(trainable) == n_params(shapes) == expected
    documented = re.search(r"has ([\d,]+) parameters", early_fusion.__doc__.replace("\n", " ")).group(1)
    assert expected == int(documented.replace(",", ""))


def test_dcling_zd_is_dcling_with_a_distance_projection_and_dcling_keeps_nomads_distance(nomad_params):
    """`dcling` (the paper's literal reading) has no Z_d: its distance is the frozen NoMaD head on c whatever the
    copy's context c' and the trainable parameters hold; `dcling_zd` has D-CLING's tree plus Z_d and reads
    c + Z_d(c')."""
    plain, zd = (traverse_util.flatten_dict(param_shapes(name, TINY), sep="/") for name in ("dcling", "dcling_zd"))
    assert set(zd) - set(plain) == {"zero_proj_dist/kernel", "zero_proj_dist/bias"} and set(plain) <= set(zd)
    trained = get_method("dcling_zd").random_params(TINY, seed=5) | {"rgb": nomad_params}  # Z_d non-zero
    rng = np.random.default_rng(0)
    c, c_depth = (rng.standard_normal((BATCH, TINY.encoding_size)).astype(np.float32) for _ in range(2))

    def distance(name, params, context):
        return np.asarray(get_method(name).predict_distance(TINY, params, context))

    reference = distance("nomad", nomad_params, c)
    without_zd = {k: v for k, v in trained.items() if k != "zero_proj_dist"}
    for depth_context in (c_depth, 10.0 * c_depth):
        np.testing.assert_array_equal(distance("dcling", without_zd, {"rgb": c, "depth": depth_context}), reference)
    z = trained["zero_proj_dist"]
    np.testing.assert_allclose(distance("dcling_zd", trained, {"rgb": c, "depth": c_depth}),
                               distance("nomad", nomad_params, c + c_depth @ z["kernel"] + z["bias"]), rtol=1e-5, atol=1e-5)
    assert np.max(np.abs(distance("dcling_zd", trained, {"rgb": c, "depth": c_depth}) - reference)) > 1e-3


def test_dcling_rgb_is_dcling_with_a_three_channel_copy():
    """The RGB-only ablation has D-CLING's tree and frozen split; only the copy's input embedding differs (3 -> 3
    instead of RGB-D 4 -> 3), and it reads no depth."""
    rgb, rgbd = (traverse_util.flatten_dict(param_shapes(name, TINY), sep="/") for name in ("dcling_rgb", "dcling"))
    assert rgb.keys() == rgbd.keys()
    assert {k for k in rgb if rgb[k].shape != rgbd[k].shape} == {"rgbd_input/kernel"}
    assert (rgb["rgbd_input/kernel"].shape, rgbd["rgbd_input/kernel"].shape) == ((3, 3), (4, 3))
    splits = [
        [set(traverse_util.flatten_dict(part, sep="/")) for part in get_method(name).split(param_shapes(name, TINY))]
        for name in ("dcling_rgb", "dcling")
    ]
    assert splits[0] == splits[1]
    assert not get_method("dcling_rgb").needs_depth and get_method("dcling").needs_depth


def test_full_size_dcling_trains_the_copy_and_projections_and_freezes_nomad():
    """frozen = NoMaD; trainable = NoMaD without its distance head + rgbd_input (4 -> 3) + Z_0 (256 -> 256)
    + one Z_l (w -> w) per U-Net block, and for dcling_zd Z_d (256 -> 256); the figures models/dcling.py's
    docstring states."""
    config = NomadConfig()
    d = config.encoding_size
    nomad_shapes = param_shapes("nomad", config)
    nomad = n_params(nomad_shapes)
    dist_head = n_params(nomad_shapes["dist_pred_net"])
    zero = (d * d + d) + sum(w * w + w for w in block_widths(config.down_dims))
    frozen, trainable = get_method("dcling").split(param_shapes("dcling", config))
    assert n_params(frozen) == nomad
    assert n_params(trainable) == (nomad - dist_head) + (4 * 3 + 3) + zero
    doc = dcling.__doc__.replace("\n", " ")
    assert f"{n_params(frozen):,} frozen" in doc and f"{n_params(trainable):,}" in doc and f"{zero:,}" in doc
    _, trainable_zd = get_method("dcling_zd").split(param_shapes("dcling_zd", config))
    assert n_params(trainable_zd) - n_params(trainable) == d * d + d and f"{d * d + d:,} more" in doc

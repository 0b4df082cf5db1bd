"""The CPU kernels equal XLA's own convolutions and the reference GroupNorm, values and gradients."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from jax import lax

from dcling_jax.nn import cpu_kernels, ops

# Float32 rounding on sums of O(100) products of unit-scale numbers.
ATOL, RTOL = 2e-5, 1e-5


def lax_depthwise(x, kernel, stride, padding):
    return lax.conv_general_dilated(
        x,
        kernel,
        (stride, stride),
        padding,
        dimension_numbers=("NHWC", "HWIO", "NHWC"),
        feature_group_count=x.shape[-1],
        precision=lax.Precision.HIGHEST,
    )


def normal(seed, shape):
    """Test data from numpy (a jax.random draw compiles a kernel per shape)."""
    return jnp.asarray(np.random.default_rng(seed).standard_normal(shape), jnp.float32)


def value_and_grads(fn, args, seed):
    """fn(*args), and the gradients of <fn(*args), r> for a fixed random cotangent r (one compilation)."""

    out_shape = jax.eval_shape(fn, *args).shape
    cotangent = normal(seed, out_shape)

    def run(*primals):
        out, vjp = jax.vjp(fn, *primals)
        return out, vjp(cotangent)

    return jax.jit(run)(*args)


def assert_same(fast, reference):
    fast_out, fast_grads = fast
    ref_out, ref_grads = reference
    np.testing.assert_allclose(fast_out, ref_out, atol=ATOL, rtol=RTOL)
    assert len(fast_grads) == len(ref_grads)
    for got, want in zip(fast_grads, ref_grads):
        np.testing.assert_allclose(got, want, atol=ATOL, rtol=RTOL)


@settings(max_examples=8, deadline=None)
@given(
    kernel_size=st.sampled_from([3, 5]),
    stride=st.sampled_from([1, 2]),
    height=st.integers(5, 11),
    width=st.integers(5, 11),
    pads=st.tuples(*[st.integers(0, 2)] * 4),
    seed=st.integers(0, 2**16),
)
def test_depthwise_matches_lax_conv(kernel_size, stride, height, width, pads, seed):
    padding = ((pads[0], pads[1]), (pads[2], pads[3]))
    x = normal(seed, (2, height, width, 3))
    kernel = normal(seed + 1, (kernel_size, kernel_size, 1, 3))
    fast = value_and_grads(lambda a, b: cpu_kernels.depthwise_conv2d(a, b, stride, padding), (x, kernel), seed)
    ref = value_and_grads(lambda a, b: lax_depthwise(a, b, stride, padding), (x, kernel), seed)
    assert_same(fast, ref)


def test_depthwise_covers_the_efficientnet_paddings():
    """The reference's static pads: k3 s2 -> (0, 1), k5 s2 -> (1, 2), on even and odd sizes."""
    for kernel_size, pad in [(3, (0, 1)), (5, (1, 2))]:
        for size in (12, 13):
            x = normal(size, (3, size, size, 8))
            kernel = normal(kernel_size, (kernel_size, kernel_size, 1, 8))
            padding = (pad, pad)
            fast = value_and_grads(lambda a, b: cpu_kernels.depthwise_conv2d(a, b, 2, padding), (x, kernel), 0)
            ref = value_and_grads(lambda a, b: lax_depthwise(a, b, 2, padding), (x, kernel), 0)
            out = (size + sum(pad) - kernel_size) // 2 + 1
            assert fast[0].shape == (3, out, out, 8)
            assert_same(fast, ref)


@settings(max_examples=6, deadline=None)
@given(
    groups_and_width=st.sampled_from([(1, 4), (2, 6), (3, 12), (8, 16)]),
    spatial=st.sampled_from([(5,), (3, 4), (7, 6)]),
    offset=st.floats(-3.0, 3.0),
    seed=st.integers(0, 2**16),
)
def test_group_norm_matches_reference(groups_and_width, spatial, offset, seed):
    num_groups, channels = groups_and_width
    x = 2.0 * normal(seed, (3, *spatial, channels)) + offset
    scale = normal(seed + 1, (channels,))
    bias = normal(seed + 2, (channels,))
    fast = value_and_grads(lambda *a: cpu_kernels.group_norm(*a, num_groups, 1e-5), (x, scale, bias), seed)
    with ops.reference_kernels():
        ref = value_and_grads(lambda *a: ops.group_norm(*a, num_groups, 1e-5), (x, scale, bias), seed)
    assert_same(fast, ref)


@settings(max_examples=4, deadline=None)
@given(
    groups_and_width=st.sampled_from([(1, 4), (2, 6), (8, 16)]),
    spatial=st.sampled_from([(5,), (3, 4)]),
    seed=st.integers(0, 2**16),
)
def test_group_norm_silu_matches_silu_of_the_reference_norm(groups_and_width, spatial, seed):
    num_groups, channels = groups_and_width
    x = 2.0 * normal(seed, (3, *spatial, channels)) + 0.5
    scale, bias = normal(seed + 1, (channels,)), normal(seed + 2, (channels,))
    fast = value_and_grads(lambda *a: cpu_kernels.group_norm_silu(*a, num_groups, 1e-5), (x, scale, bias), seed)
    with ops.reference_kernels():
        ref = value_and_grads(lambda *a: jax.nn.silu(ops.group_norm(*a, num_groups, 1e-5)), (x, scale, bias), seed)
    assert_same(fast, ref)


def test_group_norm_silu_keeps_only_the_norm_input_for_its_gradients():
    """Its linearisation holds x and per-(sample, channel) statistics, not the normalised values (x.size each):
    the one activation-sized residual is the input itself."""
    x = normal(0, (2, 6, 6, 16))
    scale, bias = jnp.ones(16), jnp.zeros(16)

    def big_residuals(fn):
        _, vjp = jax.vjp(lambda a: fn(a, scale, bias, 4, 1e-5), x)
        return [leaf for leaf in jax.tree.leaves(vjp) if getattr(leaf, "size", 0) >= x.size]

    fused = big_residuals(cpu_kernels.group_norm_silu)
    assert len(fused) == 1 and fused[0] is x
    assert len(big_residuals(lambda *a: jax.nn.silu(cpu_kernels.group_norm(*a)))) > 1


def test_group_norm_silu_gradients_hold_one_activation_less_per_call():
    """XLA's temporaries for the gradient of a chain of GroupNorm-SiLU-matmul layers: the composed form holds three
    activations per layer (the norm's input, its output, the SiLU output the product reads), the kernel two. Without
    the optimisation barrier in its backward XLA merges the recomputation with the forward and holds all three."""
    x = normal(0, (8, 32, 32, 32))
    weights = [normal(i, (32, 32)) / 6 for i in range(4)]
    scale, bias = jnp.ones(32), jnp.zeros(32)

    def temporaries(norm) -> float:
        def loss(x, weights):
            for w in weights:
                x = norm(x, scale, bias, 4, 1e-5) @ w
            return jnp.sum(x * x)

        compiled = jax.jit(jax.grad(loss)).lower(x, weights).compile()
        return compiled.memory_analysis().temp_size_in_bytes / x.nbytes

    composed = temporaries(lambda *a: jax.nn.silu(cpu_kernels.group_norm(*a)))
    assert temporaries(cpu_kernels.group_norm_silu) <= composed - 0.9 * len(weights)


def test_group_norm_statistics_follow_torch_semantics():
    """Contiguous channel groups, biased variance, eps inside the square root."""
    x = np.random.default_rng(0).normal(size=(2, 5, 6)).astype(np.float32)
    y = cpu_kernels.group_norm(jnp.asarray(x), jnp.ones(6), jnp.zeros(6), 2, 1e-3)
    groups = x.reshape(2, 5, 2, 3)
    mean = groups.mean(axis=(1, 3), keepdims=True)
    var = groups.var(axis=(1, 3), keepdims=True)
    want = ((groups - mean) / np.sqrt(var + 1e-3)).reshape(x.shape)
    np.testing.assert_allclose(y, want, atol=1e-5)


def test_ops_choose_cpu_kernels_on_cpu_and_lax_when_forced():
    x = jnp.ones((1, 6, 6, 4))
    kernel = jnp.ones((3, 3, 1, 4))

    def traced_primitives():
        jaxpr = jax.make_jaxpr(lambda a, b: ops.depthwise_conv2d(a, b, 1, ((1, 1), (1, 1))))(x, kernel)
        return {str(eqn.primitive) for eqn in jaxpr.jaxpr.eqns}

    assert jax.default_backend() == "cpu"
    assert "custom_vjp_call" in " ".join(traced_primitives())
    with ops.reference_kernels():
        assert "conv_general_dilated" in traced_primitives()
    assert "conv_general_dilated" not in traced_primitives()


def test_pointwise_is_a_matrix_product_with_its_gradients():
    x = normal(3, (2, 3, 5, 7))
    kernel = normal(4, (7, 4))
    fast = value_and_grads(ops.pointwise, (x, kernel), 1)
    ref = value_and_grads(lambda a, b: jnp.einsum("nhwi,io->nhwo", a, b, precision="highest"), (x, kernel), 1)
    assert_same(fast, ref)


def test_depthwise_refuses_negative_padding():
    with pytest.raises(ValueError, match="non-negative"):
        cpu_kernels.depthwise_conv2d(jnp.ones((1, 6, 6, 2)), jnp.ones((3, 3, 1, 2)), 1, ((-1, 1), (1, 1)))


@pytest.mark.parametrize("length, stride, padding, k", [(8, 1, (1, 1), 3), (8, 2, (1, 1), 3), (5, 2, (1, 1), 3), (4, 1, (0, 0), 1)])
def test_conv1d_matches_lax_with_gradients(length, stride, padding, k):
    rng = np.random.default_rng(length * 10 + stride)
    x = jnp.asarray(rng.standard_normal((3, length, 6)), jnp.float32)
    w = jnp.asarray(rng.standard_normal((k, 6, 5)), jnp.float32)

    def loss(fn, x, w):
        return jnp.sum(jnp.sin(fn(x, w, stride, padding)))

    with ops.reference_kernels():
        want, want_grads = jax.value_and_grad(lambda x, w: loss(ops.conv1d, x, w), argnums=(0, 1))(x, w)
    got, got_grads = jax.value_and_grad(lambda x, w: loss(ops.conv1d, x, w), argnums=(0, 1))(x, w)
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-5)
    for g, r in zip(got_grads, want_grads):
        np.testing.assert_allclose(g, r, rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize(
    "channels, stride, padding, size",
    [(3, 2, ((0, 1), (0, 1)), 12), (6, 2, ((1, 1), (1, 1)), 11), (21, 2, ((1, 1), (1, 1)), 8),
     (4, 1, ((2, 0), (0, 2)), 7)],
)
def test_conv2d_matches_lax_with_gradients(channels, stride, padding, size):
    """The stems' dense convolutions (EfficientNet's asymmetric 'same' padding, GNM's stacked frames)."""
    x = normal(channels, (2, size, size, channels))
    kernel = normal(channels + 1, (3, 3, channels, 5))
    fast = value_and_grads(lambda a, b: ops.conv2d(a, b, stride, padding), (x, kernel), 2)
    ref = value_and_grads(lambda a, b: lax.conv_general_dilated(
        a, b, (stride, stride), padding, dimension_numbers=("NHWC", "HWIO", "NHWC"), precision=lax.Precision.HIGHEST
    ), (x, kernel), 2)
    assert_same(fast, ref)


@pytest.mark.parametrize("length", [2, 4, 5])
def test_conv_transpose1d_matches_lax_with_gradients(length):
    rng = np.random.default_rng(length)
    x = jnp.asarray(rng.standard_normal((2, length, 4)), jnp.float32)
    w = jnp.asarray(rng.standard_normal((4, 4, 3)), jnp.float32)

    def loss(x, w):
        return jnp.sum(jnp.sin(ops.conv_transpose1d(x, w, 2, 1)))

    with ops.reference_kernels():
        want, want_grads = jax.value_and_grad(loss, argnums=(0, 1))(x, w)
    got, got_grads = jax.value_and_grad(loss, argnums=(0, 1))(x, w)
    assert ops.conv_transpose1d(x, w, 2, 1).shape == (2, 2 * length, 3)
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-5)
    for g, r in zip(got_grads, want_grads):
        np.testing.assert_allclose(g, r, rtol=1e-5, atol=1e-5)

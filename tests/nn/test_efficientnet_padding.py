"""EfficientNet's TF-style padding is fixed for a 224 input, as in the reference, whatever size comes in.

At 97 x 97 the reference's fixed pads (k3 s2 -> (0, 1), k5 s2 -> (1, 2), k3 s1 -> (1, 1), k5 s1 -> (2, 2), on
both axes) and XLA's 'SAME' disagree, in shape already at the stride-2 stem. The port's stem and first four
MBConv blocks (covering k3 s1, k3 s2, a residual block and k5 s2), run with the converted seed-0 weights, are
compared with a torch computation written from the specification: `F.pad` with the fixed pads, then the conv.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import torch
import torch.nn.functional as F
from jax import lax

from dcling_jax.nn import ops
from dcling_jax.nn.efficientnet import EfficientNet

SIZE = 97
NUM_BLOCKS = 4
ATOL = 1e-5
PREFIX = "vision_encoder.obs_encoder."
# (kernel, stride) -> torch F.pad order (left, right, top, bottom), for the 224 chain.
FIXED_PADS = {(3, 1): (1, 1, 1, 1), (5, 1): (2, 2, 2, 2), (3, 2): (0, 1, 0, 1), (5, 2): (1, 2, 1, 2)}
# The first blocks of B0: (kernel, stride, expand_ratio, residual).
BLOCKS = [(3, 1, 1, False), (3, 2, 6, False), (3, 1, 6, True), (5, 2, 6, False)]


def group_norm(x: torch.Tensor, w: dict, name: str) -> torch.Tensor:
    c = x.shape[1]
    return F.group_norm(x, c // 16, w[f"{name}.weight"], w[f"{name}.bias"], eps=1e-5)


def reference_chain(x: torch.Tensor, w: dict) -> list[torch.Tensor]:
    """Stem and the first MBConv blocks of efficientnet-b0 with 224-fixed padding, NCHW. -> each output."""
    x = F.conv2d(F.pad(x, FIXED_PADS[(3, 2)]), w["_conv_stem.weight"], stride=2)
    x = F.silu(group_norm(x, w, "_bn0"))
    outs = [x]
    for i, (k, stride, expand, residual) in enumerate(BLOCKS):
        p = f"_blocks.{i}."
        inputs = x
        if expand != 1:
            x = F.silu(group_norm(F.conv2d(x, w[p + "_expand_conv.weight"]), w, p + "_bn0"))
        x = F.conv2d(F.pad(x, FIXED_PADS[(k, stride)]), w[p + "_depthwise_conv.weight"], stride=stride, groups=x.shape[1])
        x = F.silu(group_norm(x, w, p + "_bn1"))
        s = x.mean((2, 3), keepdim=True)
        s = F.silu(F.conv2d(s, w[p + "_se_reduce.weight"], w[p + "_se_reduce.bias"]))
        x = torch.sigmoid(F.conv2d(s, w[p + "_se_expand.weight"], w[p + "_se_expand.bias"])) * x
        x = group_norm(F.conv2d(x, w[p + "_project_conv.weight"]), w, p + "_bn2")
        if residual:
            x = x + inputs
        outs.append(x)
    return outs


def port_chain(module: EfficientNet, x) -> list:
    """The port's own stem and first blocks (the start of `EfficientNet.extract_features`), NHWC."""
    x = jnp.asarray(x)
    x = jax.nn.silu(module.bn0(module.conv_stem(x)))
    outs = [x]
    for block in module.blocks[:NUM_BLOCKS]:
        x = block(x)
        outs.append(x)
    return outs


@pytest.fixture(scope="module")
def image() -> np.ndarray:
    return np.random.default_rng(97).standard_normal((1, SIZE, SIZE, 3)).astype(np.float32)


@pytest.fixture(scope="module")
def torch_outputs(seed0_pth, image):
    state = torch.load(seed0_pth, map_location="cpu", weights_only=True)
    weights = {k[len(PREFIX):]: v for k, v in state.items() if k.startswith(PREFIX)}
    with torch.no_grad():
        outs = reference_chain(torch.from_numpy(image.transpose(0, 3, 1, 2).copy()), weights)
    return [o.numpy().transpose(0, 2, 3, 1) for o in outs]


@pytest.fixture(scope="module")
def port_outputs(seed0_params, image):
    variables = {"params": seed0_params["vision_encoder"]["obs_encoder"]}
    with ops.reference_kernels():
        lax_outs = EfficientNet().apply(variables, image, method=port_chain)
    cpu_outs = EfficientNet().apply(variables, image, method=port_chain)
    return [np.asarray(o) for o in lax_outs], [np.asarray(o) for o in cpu_outs]


def test_fixed_padding_shapes_at_97(torch_outputs, port_outputs):
    expected = [(1, 48, 48, 32), (1, 48, 48, 16), (1, 24, 24, 24), (1, 24, 24, 24), (1, 12, 12, 40)]
    assert [o.shape for o in torch_outputs] == expected
    for outs in port_outputs:
        assert [o.shape for o in outs] == expected


@pytest.mark.parametrize("kernels", ["lax", "cpu"])
def test_port_matches_the_reference_padding_at_97(torch_outputs, port_outputs, kernels):
    outs = port_outputs[0 if kernels == "lax" else 1]
    for i, (ours, theirs) in enumerate(zip(outs, torch_outputs)):
        np.testing.assert_allclose(ours, theirs, atol=ATOL, rtol=0, err_msg=f"output {i} (0 = stem)")


def test_xla_same_padding_would_not_match_the_reference(seed0_params, image, torch_outputs):
    kernel = jnp.asarray(seed0_params["vision_encoder"]["obs_encoder"]["conv_stem"]["kernel"])
    dn = ("NHWC", "HWIO", "NHWC")
    same = lax.conv_general_dilated(jnp.asarray(image), kernel, (2, 2), "SAME", dimension_numbers=dn)
    fixed = lax.conv_general_dilated(jnp.asarray(image), kernel, (2, 2), ((0, 1), (0, 1)), dimension_numbers=dn)
    assert same.shape == (1, 49, 49, 32) != torch_outputs[0].shape
    assert fixed.shape[1:3] == torch_outputs[0].shape[1:3]
    # Cropped to the reference's shape, 'SAME' still reads a shifted window: the values differ too.
    assert float(jnp.max(jnp.abs(same[:, :48, :48] - fixed))) > 0.1

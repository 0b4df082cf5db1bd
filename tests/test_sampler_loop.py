"""What XLA makes of the sampler's denoising loop: every product that does not depend on the noisy sample (the
step encoder, the FiLM biases' step and context parts, D-CLING's context projection) runs once before the loop;
only the U-Net's products on the sample run at each of the ten steps.

Read from the optimised program (`jax.jit(...).lower(...).compile().as_text()`): the products reachable from the
body of the while loop that runs the U-Net, named by the model path in their metadata.
"""

from __future__ import annotations

import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from dcling_jax import sampler
from dcling_jax.actions import NOMAD_ACTION_STATS
from dcling_jax.methods import get_method
from tests.helpers.tiny import TINY, random_batch, random_params

SAMPLE_INDEPENDENT = ("diffusion_step_encoder", "cond_encoder", "zero_proj_cond")
CALLED = re.compile(r"\b(?:calls|to_apply|body|condition)=%([\w.\-]+)")


def computations(hlo: str) -> dict[str, str]:
    """name -> text of every computation in an HLO module's text."""
    blocks = re.split(r"\n(?=(?:ENTRY )?%[\w.\-]+ .*\{\n)", hlo)
    named = (re.match(r"(?:ENTRY )?%([\w.\-]+) ", block) for block in blocks)
    return {m.group(1): block for m, block in zip(named, blocks) if m}


def reachable(comps: dict[str, str], root: str) -> set[str]:
    seen, todo = set(), [root]
    while todo:
        name = todo.pop()
        if name not in seen:
            seen.add(name)
            todo.extend(CALLED.findall(comps[name]))
    return seen


def loop_products(hlo: str) -> list[list[tuple[str, int]]]:
    """(model path, rows) of the products in each while loop's body, for the loops with any: the path from the
    metadata's op_name (else the whole line), the rows the output's leading dimension (1 for a vector)."""
    comps = computations(hlo)
    loops = []
    for body in re.findall(r" while\(.*?body=%([\w.\-]+)", hlo):
        lines = [line for name in reachable(comps, body) for line in comps[name].splitlines() if " dot(" in line]
        loops.append([product(line) for line in lines])
    return [products for products in loops if products]


def product(line: str) -> tuple[str, int]:
    dims = re.search(r"= \w+\[([\d,]*)\]", line).group(1).split(",")
    rows = int(dims[0]) if len(dims) > 1 else 1
    return re.search(r'op_name="([^"]+)"|$', line).group(1) or line.strip(), rows


@pytest.mark.parametrize("method_name", ["nomad", "dcling"])
def test_the_denoising_loop_runs_only_the_products_on_the_sample(method_name):
    method, params = get_method(method_name), random_params(method_name, 0)
    batch = random_batch(0, batch=2)
    inputs = (batch["obs_frames"], batch["goal_image"], np.zeros(2, np.int32), batch["obs_depth"])
    shapes = jax.eval_shape(lambda p: sampler.encode(method, TINY, p, *inputs)[0], params)
    context = jax.tree.map(lambda s: jnp.ones(s.shape, s.dtype), shapes)

    def waypoints(p, c):
        return sampler.sample_waypoints(method, TINY, NOMAD_ACTION_STATS, p, c, jax.random.key(0), 3)

    [products] = loop_products(jax.jit(waypoints).lower(params, context).compile().as_text())
    assert any("noise_pred_net/down_modules_0_0/blocks_0" in name for name, _ in products), products
    # the step's terms are one row for the whole batch; the context's are named
    independent = [(name, rows) for name, rows in products if rows == 1 or any(p in name for p in SAMPLE_INDEPENDENT)]
    assert independent == []

"""What the ViNT and GNM parity tests share: the reference inputs in our layout, the converted-shapes check, and
the public loss block (eval mode, gradients of total_loss w.r.t. the parameters).

The two models take obs_frames (B, 6, H, W, 3) and goal_image (B, H, W, 3) and return (distance, actions); their
reference files hold the same inputs (`in_obs_img` (B, 18, H, W), `in_goal_img`, `loss_in_*`).
"""

from __future__ import annotations

import jax
import numpy as np

from dcling_jax.training.regression_loss import regression_losses


def reference_inputs(ref) -> tuple[np.ndarray, np.ndarray]:
    """(B, 18, H, W) stacked frames -> (B, 6, H, W, 3), oldest first; the goal NHWC."""
    obs = ref["in_obs_img"]
    b, c, h, w = obs.shape
    return obs.reshape(b, c // 3, 3, h, w).transpose(0, 1, 3, 4, 2), ref["in_goal_img"].transpose(0, 2, 3, 1)


def shape_mismatches(model, variables: dict, config) -> list[tuple[str, tuple, tuple]]:
    """(path, converted shape, init shape) of every leaf that differs; raises if the trees differ."""
    w, h = config.image_size
    obs = np.zeros((1, config.num_obs_frames, h, w, 3), np.float32)
    fresh = jax.eval_shape(model.init, jax.random.key(0), obs, obs[:, 0])
    assert jax.tree.structure(variables) == jax.tree.structure(jax.tree.map(lambda x: 0, fresh))
    pairs = zip(jax.tree_util.tree_leaves_with_path(variables), jax.tree.leaves(fresh))
    return [(jax.tree_util.keystr(p), np.shape(a), b.shape) for (p, a), b in pairs if np.shape(a) != b.shape]


def loss_and_grads(model, alpha: float, variables: dict, ref) -> tuple[dict, jax.Array, jax.Array, dict]:
    """The reference's loss block: (loss terms, distance, actions, gradients of total_loss), jitted."""
    obs, goal = reference_inputs(ref)

    def loss(params, obs, goal, dist_label, action_label, action_mask):
        distance, actions = model.apply({**variables, "params": params}, obs, goal)
        terms = regression_losses(distance, actions, dist_label, action_label, action_mask, alpha, model.config.learn_angle)
        return terms["total_loss"], (terms, distance, actions)

    grad = jax.jit(jax.value_and_grad(loss, has_aux=True))
    (_, (terms, distance, actions)), grads = grad(variables["params"], obs, goal, ref["loss_in_dist_label"],
                                                  ref["loss_in_action_label"], ref["loss_in_action_mask"])
    return jax.device_get((terms, distance, actions, grads))

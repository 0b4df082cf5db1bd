"""The ViNT / GNM training loss, as the public `train_utils._compute_losses` computes it.

The two models regress the distance and the actions directly (no diffusion):

    dist_loss   = mean_b (d_hat_b - d_b)^2
    action_loss = reduce(mean_{T x P} (a_hat - a)^2)            reduce(x) = mean_b(x_b * m_b) / (mean_b(m_b) + 0.01)
    total_loss  = alpha * 0.01 * dist_loss + (1 - alpha) * action_loss

m is the action mask (0 for negatives and far goals). The masked reduction divides by mean(m) + 0.01, so with
half the batch masked an unmasked loss L gives 0.5 L / 0.51, not L; the distance loss counts every sample.
Reported besides (not trained on): the cosine similarity of the predicted and labelled waypoints per step
(`action_waypts_cos_sim`) and of the whole flattened path (`multi_action_waypts_cos_sim`), and with
`learn_angle` the same for the (cos, sin) headings (`action_orien_cos_sim`, `multi_action_orien_cos_sim`),
each through the same masked reduction; cosine similarity as torch's, x.y / max(|x| |y|, 1e-8).

Shapes: dist_pred (B, 1) frames, action_pred and action_label (B, T, P) with P = 4 (dx, dy, cos, sin; the
positions as waypoints) or 2, dist_label (B,), action_mask (B,).

`regression_loss` is the same on a loader batch for a ViNT / GNM method, in training or inference mode; the goal is
always visible (these models have no goal masking).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from dcling_jax.methods import Method
from dcling_jax.models.config import ModelConfig
from dcling_jax.training.loss import model_inputs

COSINE_EPS = 1e-8


def _cosine_similarity(x: jax.Array, y: jax.Array) -> jax.Array:
    dot = jnp.sum(x * y, axis=-1)
    norms = jnp.sqrt(jnp.sum(jnp.square(x), axis=-1) * jnp.sum(jnp.square(y), axis=-1))
    return dot / jnp.maximum(norms, COSINE_EPS)


def regression_losses(dist_pred: jax.Array, action_pred: jax.Array, dist_label: jax.Array, action_label: jax.Array,
                      action_mask: jax.Array, alpha: float, learn_angle: bool) -> dict[str, jax.Array]:
    """Every term of the public loss; `total_loss` is what trains."""
    mask = action_mask.astype(jnp.float32)

    def reduce(per_sample: jax.Array) -> jax.Array:
        per_sample = per_sample.reshape(len(per_sample), -1).mean(axis=-1)
        return jnp.mean(per_sample * mask) / (jnp.mean(mask) + 1e-2)

    def flat(a: jax.Array) -> jax.Array:
        return a.reshape(len(a), -1)

    dist_loss = jnp.mean(jnp.square(dist_pred[:, 0] - dist_label.astype(jnp.float32)))
    action_loss = reduce(jnp.square(action_pred - action_label))
    out = {
        "dist_loss": dist_loss,
        "action_loss": action_loss,
        "action_waypts_cos_sim": reduce(_cosine_similarity(action_pred[..., :2], action_label[..., :2])),
        "multi_action_waypts_cos_sim": reduce(_cosine_similarity(flat(action_pred[..., :2]), flat(action_label[..., :2]))),
    }
    if learn_angle:
        out["action_orien_cos_sim"] = reduce(_cosine_similarity(action_pred[..., 2:], action_label[..., 2:]))
        out["multi_action_orien_cos_sim"] = reduce(_cosine_similarity(flat(action_pred[..., 2:]), flat(action_label[..., 2:])))
    out["total_loss"] = alpha * 1e-2 * dist_loss + (1 - alpha) * action_loss
    return out


def regression_loss(method: Method, config: ModelConfig, params: dict, batch_stats: dict, batch: dict, key: jax.Array,
                    alpha: float, train: bool = True) -> tuple[jax.Array, dict]:
    """-> (total_loss, every term of `regression_losses` with "loss" = total_loss, the predictions, and
    "batch_stats" after the pass). `key` drives dropout and drop-connect in training."""
    obs, goal, depth = model_inputs(batch, method)
    rngs = {"dropout": key} if train else None
    (dist_pred, action_pred), batch_stats = method.regress(config, params, batch_stats, obs, goal, depth, train, rngs)
    out = regression_losses(dist_pred, action_pred, batch["distance"], batch["actions"], batch["action_mask"], alpha,
                            config.learn_angle)
    out.update(loss=out["total_loss"], dist_pred=dist_pred, action_pred=action_pred, batch_stats=batch_stats)
    return out["total_loss"], out

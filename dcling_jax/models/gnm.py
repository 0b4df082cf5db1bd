"""GNM (the General Navigation Model, Shah et al. 2023) as the public `vint_train.models.gnm.gnm.GNM` builds it.

Two MobileNetV2 feature extractors (`nn.mobilenet`): the observation encoder sees the context and the current
frame stacked on channels (3 x 6 = 18), the goal encoder the same frames and the goal (21). Each is average
pooled to 1280 and compressed (observation: Linear + ReLU to `obs_encoding_size`; goal: Linear, ReLU, Linear,
ReLU to `goal_encoding_size`); the two encodings are concatenated and an MLP (-> 256, ReLU, -> 32, ReLU) feeds
two linear heads: the temporal distance (1) and the actions (`len_traj_pred` x 4: dx, dy, cos, sin). The
positions are summed along the horizon into waypoints and (cos, sin) normalised to unit length, as the public
`forward` does in place. BatchNorm is kept (`train=True` uses batch statistics and updates the running ones).

Shapes: obs_frames (B, context_size + 1, H, W, 3) oldest first and goal_image (B, H, W, 3), ImageNet-normalised
float32 at `image_size` (width, height; the public 85 x 64). -> distance (B, 1) in frames, actions (B,
len_traj_pred, 4): waypoints in spacing units and the unit heading vector. Parameter names follow the public
state_dict (`compress_goal.2` -> `compress_goal_2`; the encoders as `nn.mobilenet` names them), so the converter
is a mapping (`convert.nfm_layout`).
"""

from __future__ import annotations

import dataclasses

import flax.linen as nn
import jax
import jax.numpy as jnp

from dcling_jax.actions import regressed_actions
from dcling_jax.models.config import RegressionModelConfig
from dcling_jax.nn.mobilenet import MobileNetV2Features


@dataclasses.dataclass(frozen=True)
class GNMConfig(RegressionModelConfig):
    """GNM's architecture; the defaults are the public model (`train/config/gnm.yaml`)."""

    obs_encoding_size: int = 1024
    goal_encoding_size: int = 1024


def stack_frames(frames: jax.Array) -> jax.Array:
    """(B, T, H, W, 3) -> (B, H, W, 3T), frame f on channels 3f..3f+2, as the public code stacks them."""
    b, t, h, w, c = frames.shape
    return frames.transpose(0, 2, 3, 1, 4).reshape(b, h, w, t * c)


class GNM(nn.Module):
    config: GNMConfig = GNMConfig()

    @nn.compact
    def __call__(self, obs_frames: jax.Array, goal_image: jax.Array, train: bool = False) -> tuple[jax.Array, jax.Array]:
        cfg = self.config
        obs = stack_frames(obs_frames)
        obs_pooled = jnp.mean(MobileNetV2Features(name="obs_mobilenet")(obs, train), axis=(1, 2))
        obs_encoding = nn.relu(nn.Dense(cfg.obs_encoding_size, name="compress_observation_0")(obs_pooled))
        goal_input = jnp.concatenate([obs, goal_image], axis=-1)
        goal_pooled = jnp.mean(MobileNetV2Features(name="goal_mobilenet")(goal_input, train), axis=(1, 2))
        goal_encoding = nn.relu(nn.Dense(cfg.goal_encoding_size, name="compress_goal_0")(goal_pooled))
        goal_encoding = nn.relu(nn.Dense(cfg.goal_encoding_size, name="compress_goal_2")(goal_encoding))
        z_in = jnp.concatenate([obs_encoding, goal_encoding], axis=-1)
        z = nn.relu(nn.Dense(256, name="linear_layers_0")(z_in))
        z = nn.relu(nn.Dense(32, name="linear_layers_2")(z))
        distance = nn.Dense(1, name="dist_predictor_0")(z)
        raw = nn.Dense(cfg.len_traj_pred * cfg.num_action_params, name="action_predictor_0")(z)
        raw = raw.reshape(len(raw), cfg.len_traj_pred, cfg.num_action_params)
        for name, value in (("obs_pooled", obs_pooled), ("obs_encoding", obs_encoding), ("goal_pooled", goal_pooled),
                            ("goal_encoding", goal_encoding), ("z_in", z_in), ("z", z), ("action_raw", raw)):
            self.sow("intermediates", name, value)
        return distance, regressed_actions(raw, cfg.learn_angle)

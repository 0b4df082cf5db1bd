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

import flax.linen as nn
import jax
import jax.numpy as jnp

from dcling_jax.models.config import GNMConfig
from dcling_jax.models.regression import RegressionModel
from dcling_jax.nn.mobilenet import MobileNetV2Features


def stack_frames(frames: jax.Array) -> jax.Array:
    """(B, T, H, W, 3) -> (B, H, W, 3T), frame f on channels 3f..3f+2, as the public code stacks them."""
    b, t, h, w, c = frames.shape
    return frames.transpose(0, 2, 3, 1, 4).reshape(b, h, w, t * c)


LAYER_WIDTHS = (256, 32)  # the MLP after the encodings (linear_layers_0, linear_layers_2)


class GNM(RegressionModel):
    """`encode` (the two encodings concatenated), `decode` (the MLP, with D-CLING's residuals), `heads` (distance
    and actions, `models/regression.py`); `__call__` is the three in turn."""

    config: GNMConfig = GNMConfig()

    @staticmethod
    def control_widths(config: GNMConfig) -> tuple[int, tuple[int, ...]]:
        """(the context's width, each decoder layer output's): where D-CLING's zero projections sit."""
        return config.obs_encoding_size + config.goal_encoding_size, LAYER_WIDTHS

    def setup(self):
        cfg = self.config
        self.obs_mobilenet = MobileNetV2Features()
        self.compress_observation_0 = nn.Dense(cfg.obs_encoding_size)
        self.goal_mobilenet = MobileNetV2Features()
        self.compress_goal_0 = nn.Dense(cfg.goal_encoding_size)
        self.compress_goal_2 = nn.Dense(cfg.goal_encoding_size)
        self.linear_layers_0 = nn.Dense(LAYER_WIDTHS[0])
        self.linear_layers_2 = nn.Dense(LAYER_WIDTHS[1])
        self.dist_predictor_0 = nn.Dense(1)
        self.action_predictor_0 = nn.Dense(cfg.len_traj_pred * cfg.num_action_params)

    def encode(self, obs_frames: jax.Array, goal_image: jax.Array, train: bool = False) -> jax.Array:
        """One window against several goals (obs batch 1, goal batch G) runs the observation encoder once; the
        goal encoder sees the window with each goal."""
        g = goal_image.shape[0]
        obs = stack_frames(obs_frames)
        obs_pooled = jnp.mean(self.obs_mobilenet(obs, train), axis=(1, 2))
        obs_encoding = nn.relu(self.compress_observation_0(obs_pooled))
        obs_encoding = jnp.broadcast_to(obs_encoding, (g,) + obs_encoding.shape[1:])
        goal_input = jnp.concatenate([jnp.broadcast_to(obs, (g,) + obs.shape[1:]), goal_image], axis=-1)
        goal_pooled = jnp.mean(self.goal_mobilenet(goal_input, train), axis=(1, 2))
        goal_encoding = nn.relu(self.compress_goal_2(nn.relu(self.compress_goal_0(goal_pooled))))
        z_in = jnp.concatenate([obs_encoding, goal_encoding], axis=-1)
        for name, value in (("obs_pooled", obs_pooled), ("obs_encoding", obs_encoding), ("goal_pooled", goal_pooled),
                            ("goal_encoding", goal_encoding), ("z_in", z_in)):
            self.sow("intermediates", name, value)
        return z_in

    def decode(self, z_in: jax.Array, residuals=None, train: bool = False) -> tuple[jax.Array, list[jax.Array]]:
        residuals = [0.0, 0.0] if residuals is None else residuals
        hidden = nn.relu(self.linear_layers_0(z_in))
        z = nn.relu(self.linear_layers_2(hidden + residuals[0]))
        self.sow("intermediates", "z", z)
        return z + residuals[1], [hidden, z]

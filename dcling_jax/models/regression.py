"""What ViNT and GNM share: `encode` (frames and goal -> the context), `decode` (the context -> the final features,
with D-CLING's residuals, `models/dcling.py`), and the two linear heads on the final features, which `heads` and
`__call__` run here. A subclass defines `config` (a `RegressionModelConfig`), `encode`, `decode` and, in its
`setup`, the heads `dist_predictor_0` (-> 1) and `action_predictor_0` (-> len_traj_pred x num_action_params), named
as in the public state_dicts."""

from __future__ import annotations

import flax.linen as nn
import jax

from dcling_jax.actions import regressed_actions


class RegressionModel(nn.Module):
    def heads(self, final: jax.Array) -> tuple[jax.Array, jax.Array]:
        """-> distance (B, 1) in frames, actions (B, len_traj_pred, 4): waypoints and the unit heading vector."""
        cfg = self.config
        raw = self.action_predictor_0(final).reshape(len(final), cfg.len_traj_pred, cfg.num_action_params)
        self.sow("intermediates", "action_raw", raw)
        return self.dist_predictor_0(final), regressed_actions(raw, cfg.learn_angle)

    def __call__(self, obs_frames: jax.Array, goal_image: jax.Array, obs_depth=None, train: bool = False
                 ) -> tuple[jax.Array, jax.Array]:
        """`obs_depth` must be None (the model sees RGB only); it is accepted so every method shares the signature."""
        if obs_depth is not None:
            raise ValueError(f"{type(self).__name__} reads no depth: pass obs_depth=None")
        return self.heads(self.decode(self.encode(obs_frames, goal_image, train), train=train)[0])

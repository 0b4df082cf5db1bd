"""The architecture of a NoMaD-family model, with the key names of the public `nomad.yaml`."""

from __future__ import annotations

import dataclasses

from dcling_jax.config_reader import read


@dataclasses.dataclass(frozen=True)
class NomadConfig:
    """NoMaD's architecture. The defaults are the public model (`train/config/nomad.yaml`).

    `width_mult` / `depth_mult` scale the EfficientNet encoders (1.0 / 1.0 = B0, the public model; smaller
    values give the reduced encoders used for CPU experiments). `image_size` is (width, height) as in
    nomad.yaml.
    """

    encoding_size: int = 256
    context_size: int = 3
    width_mult: float = 1.0
    depth_mult: float = 1.0
    mha_num_attention_heads: int = 4
    mha_num_attention_layers: int = 4
    mha_ff_dim_factor: int = 4
    down_dims: tuple[int, ...] = (64, 128, 256)
    diffusion_step_embed_dim: int = 256
    len_traj_pred: int = 8
    num_diffusion_iters: int = 10
    image_size: tuple[int, int] = (96, 96)

    @property
    def num_obs_frames(self) -> int:
        """Observation frames per sample: the context plus the current frame."""
        return self.context_size + 1

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, values: dict) -> "NomadConfig":
        """The config of a mapping (as `to_dict` writes, or stored beside a checkpoint), every key checked."""
        return read(cls, values, "model")


MODEL_PRESETS = {
    "nomad": NomadConfig(),  # the public model
    # reduced encoders and transformer for CPU experiments (`--scale small`)
    "small": NomadConfig(
        encoding_size=128, width_mult=0.5, depth_mult=0.5, mha_num_attention_layers=2, down_dims=(32, 64, 128),
        diffusion_step_embed_dim=128, image_size=(64, 64),
    ),
    # a very small model that exercises the code (the smoke scale and the tests); with encoding_size 32 the
    # distance head's middle layer would have 2 units, which random weights leave dead
    "tiny": NomadConfig(
        encoding_size=64, width_mult=0.25, depth_mult=0.25, mha_num_attention_heads=2, mha_num_attention_layers=1,
        mha_ff_dim_factor=2, down_dims=(16, 32), diffusion_step_embed_dim=32, image_size=(32, 32),
    ),
}
"""Named architectures: a config's `model: small` means MODEL_PRESETS["small"] (keys given beside it override)."""


@dataclasses.dataclass(frozen=True)
class RegressionModelConfig:
    """What ViNT and GNM share: they regress `len_traj_pred` actions (dx, dy and, with `learn_angle`, cos and
    sin of the heading) and the distance from context_size + 1 frames and a goal. The defaults are the public
    `vint.yaml` / `gnm.yaml`; `image_size` is (width, height)."""

    context_size: int = 5
    len_traj_pred: int = 5
    learn_angle: bool = True
    image_size: tuple[int, int] = (85, 64)

    @property
    def num_obs_frames(self) -> int:
        return self.context_size + 1

    @property
    def num_action_params(self) -> int:
        return 4 if self.learn_angle else 2

"""The architectures: NoMaD's (`NomadConfig`, the key names of the public `nomad.yaml`), ViNT's and GNM's
(`ViNTConfig`, `GNMConfig`: `vint.yaml`, `gnm.yaml`), and named presets of each (`MODEL_PRESETS`)."""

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

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


@dataclasses.dataclass(frozen=True)
class ViNTConfig(RegressionModelConfig):
    """ViNT's architecture; the defaults are the public model (`train/config/vint.yaml`). `width_mult` /
    `depth_mult` scale its two EfficientNet-B0 encoders as NoMaD's (1.0 / 1.0: the public model)."""

    obs_encoding_size: int = 512
    mha_num_attention_heads: int = 4
    mha_num_attention_layers: int = 4
    mha_ff_dim_factor: int = 4
    width_mult: float = 1.0
    depth_mult: float = 1.0


@dataclasses.dataclass(frozen=True)
class GNMConfig(RegressionModelConfig):
    """GNM's architecture; the defaults are the public model (`train/config/gnm.yaml`)."""

    obs_encoding_size: int = 1024
    goal_encoding_size: int = 1024


ModelConfig = NomadConfig | ViNTConfig | GNMConfig
MODEL_CONFIGS = {"nomad": NomadConfig, "vint": ViNTConfig, "gnm": GNMConfig}
"""The architectures by model name (a method's `model_type`, model.json's `model`)."""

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
    "vint": ViNTConfig(),  # the public models
    "gnm": GNMConfig(),
    # for CPU experiments (`reproduce.py --scale small --model vint|gnm`): ViNT's encoders and transformer reduced as
    # NoMaD's small preset; GNM's MobileNetV2 has no width multiplier, so only its encodings are narrowed
    "vint_small": ViNTConfig(obs_encoding_size=128, mha_num_attention_layers=2, width_mult=0.5, depth_mult=0.5),
    "gnm_small": GNMConfig(obs_encoding_size=256, goal_encoding_size=256),
    # very small ones that exercise the code (tests); GNM's MobileNetV2 has no width multiplier
    "vint_tiny": ViNTConfig(
        context_size=2, obs_encoding_size=32, mha_num_attention_heads=2, mha_num_attention_layers=1,
        mha_ff_dim_factor=2, width_mult=0.25, depth_mult=0.25, image_size=(32, 32),
    ),
    "gnm_tiny": GNMConfig(context_size=2, obs_encoding_size=64, goal_encoding_size=64, image_size=(32, 32)),
}
"""Named architectures: a config's `model: small` means MODEL_PRESETS["small"] (keys given beside it override)."""


def model_type(config: ModelConfig) -> str:
    """The model name (a key of MODEL_CONFIGS) of an architecture."""
    return next(name for name, cls in MODEL_CONFIGS.items() if type(config) is cls)

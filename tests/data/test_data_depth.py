"""add-depth with a tiny randomly initialised Depth Anything saved to a local folder (no download)."""

import numpy as np
import pytest

from dcling_jax.cli import main
from dcling_jax.data import format as fmt
from dcling_jax.data.depth import relative_to_png
from dcling_jax.data.synthetic import write_synthetic_dataset


def save_tiny_depth_anything(folder, kind):
    from transformers import DepthAnythingConfig, DepthAnythingForDepthEstimation, Dinov2Config, DPTImageProcessor

    backbone = Dinov2Config(hidden_size=32, num_hidden_layers=4, num_attention_heads=2, intermediate_size=64, patch_size=14,
                            image_size=56, out_features=["stage1", "stage2", "stage3", "stage4"], reshape_hidden_states=False)
    config = DepthAnythingConfig(backbone_config=backbone, use_pretrained_backbone=False, reassemble_hidden_size=32,
                                 neck_hidden_sizes=[8, 16, 32, 32], fusion_hidden_size=16, head_hidden_size=8,
                                 depth_estimation_type=kind, max_depth=20)
    DepthAnythingForDepthEstimation(config).save_pretrained(folder)
    DPTImageProcessor(size={"height": 56, "width": 56}, keep_aspect_ratio=True, ensure_multiple_of=14).save_pretrained(folder)


@pytest.mark.parametrize("kind", ["relative", "metric"])
def test_add_depth_writes_valid_depth_and_resumes(tmp_path, kind):
    save_tiny_depth_anything(tmp_path / "tiny_da", kind)
    data, splits = write_synthetic_dataset(tmp_path / "ds", length=12, with_depth=False)
    (data / "straight" / "depth").mkdir()
    fmt.write_depth_meta(data / "straight", "tiny_da", kind)
    fmt.write_depth_png(fmt.depth_path(data / "straight", 0), np.full((120, 160), 7, np.uint16))
    assert main(["data", "add-depth", str(data), "--model", str(tmp_path / "tiny_da"), "--batch-size", "5"]) == 0
    assert fmt.validate_dataset(data, require_depth=True, progress=False) == []
    assert int(fmt.read_depth_png(fmt.depth_path(data / "straight", 0))[0, 0]) == 7  # existing depth kept
    assert {fmt.read_depth_meta(data / name) for name in ("straight", "turn_left", "short")} == {fmt.DepthMeta("tiny_da", kind)}
    depth = fmt.read_depth_png(fmt.depth_path(data / "turn_left", 4))
    assert depth.shape == (120, 160) and depth.min() >= 1
    from dcling_jax.data.depth import add_depth

    assert add_depth(data, tmp_path / "tiny_da", progress=False) == 0


def test_other_model_on_existing_depth_is_refused(tmp_path):
    save_tiny_depth_anything(tmp_path / "tiny_da", "relative")
    data, _ = write_synthetic_dataset(tmp_path / "ds", length=12)
    from dcling_jax.data.depth import add_depth

    with pytest.raises(fmt.DatasetError, match="short/depth.json.*synthetic"):
        add_depth(data, tmp_path / "tiny_da", progress=False)


def test_relative_depth_is_flipped_and_normalised():
    np.testing.assert_array_equal(relative_to_png(np.array([[4.0, 2.0, 0.0]])), [[1, 32768, 65535]])
    np.testing.assert_array_equal(relative_to_png(np.ones((1, 2))), [[1, 1]])

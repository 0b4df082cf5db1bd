"""Image preprocessing with the public NoMaD semantics.

Training frames (NOMAD_SPEC section 7): a PIL image is centre-cropped to 4:3 the way torchvision's `center_crop`
does it (zero padding where the crop is larger than the image), then resized with PIL bicubic to `size` =
(width, height), default (96, 96). Deployment frames (section 8) skip the crop (`center_crop=False`).
Frames leave this module as uint8 (H, W, 3) RGB; ImageNet normalisation is a separate step, written with
operations that work on numpy and jax.numpy arrays alike, so it can run on the accelerator.

Depth maps get the same crop and a nearest-neighbour resize, so an invalid reading (0) never blends into a
valid one. Depth arrays are float32 (H, W) in whatever unit the caller uses.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from PIL import Image

IMAGE_ASPECT_RATIO = 4 / 3
IMAGENET_MEAN = np.array([0.485, 0.456, 0.406], dtype=np.float32)
IMAGENET_STD = np.array([0.229, 0.224, 0.225], dtype=np.float32)


def imagenet_normalize(frames):
    """uint8 (..., H, W, 3) -> float32 ((x / 255) - mean) / std, per RGB channel. Accepts np or jnp arrays."""
    return (frames.astype("float32") / 255.0 - IMAGENET_MEAN) / IMAGENET_STD


def aspect_crop_box(width: int, height: int) -> tuple[int, int, int, int]:
    """The PIL box (left, top, right, bottom) of the reference's 4:3 centre crop of a width x height image.

    Landscape (width > height) keeps the height and crops the width to int(height * 4/3); otherwise the width is
    kept and the height cropped to int(width / (4/3)). Offsets follow torchvision's `center_crop`: a dimension
    that is too small is padded (left/top gets the floor of half the padding), a larger one is cropped starting
    at round((size - crop) / 2). Coordinates outside the image are filled with zeros by `Image.crop`.
    """
    if width > height:
        crop_w, crop_h = int(height * IMAGE_ASPECT_RATIO), height
    else:
        crop_w, crop_h = width, int(width / IMAGE_ASPECT_RATIO)
    left = -((crop_w - width) // 2) if crop_w > width else int(round((width - crop_w) / 2.0))
    top = -((crop_h - height) // 2) if crop_h > height else int(round((height - crop_h) / 2.0))
    return left, top, left + crop_w, top + crop_h


def resize(image: Image.Image | np.ndarray, size: tuple[int, int] = (96, 96), center_crop: bool = True) -> np.ndarray:
    """RGB image (PIL, or uint8 (H, W, 3)) -> uint8 (size[1], size[0], 3): optional 4:3 crop, then PIL bicubic."""
    if isinstance(image, np.ndarray):
        image = Image.fromarray(image)
    image = image.convert("RGB")
    if center_crop:
        image = image.crop(aspect_crop_box(*image.size))
    return np.asarray(image.resize(tuple(size), Image.BICUBIC))


def load_frame(path: str | Path, size: tuple[int, int] = (96, 96), center_crop: bool = True) -> np.ndarray:
    """Decode an image file and `resize` it: uint8 (size[1], size[0], 3)."""
    with Image.open(path) as image:
        return resize(image, size, center_crop)


def resize_depth(depth: np.ndarray, size: tuple[int, int] = (96, 96), center_crop: bool = True) -> np.ndarray:
    """float (H, W) depth -> float32 (size[1], size[0]): the same crop as `resize`, then nearest-neighbour."""
    image = Image.fromarray(np.asarray(depth, dtype=np.float32))
    if center_crop:
        image = image.crop(aspect_crop_box(*image.size))
    return np.asarray(image.resize(tuple(size), Image.NEAREST), dtype=np.float32)

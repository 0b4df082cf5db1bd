"""Depth for datasets without a depth sensor: Depth Anything (V2) through `transformers`, offline.

`add_depth(folder, model_dir)` runs the model saved in the local directory `model_dir` (never a download:
`local_files_only=True`) on every frame of every trajectory of `folder` that has no depth PNG yet, in batches,
and writes `depth/<i>.png` plus `depth.json` (source = the model directory's name, kind = the model's
`depth_estimation_type`). The prediction is resized back to the frame's size by the image processor.
Metric models give metres (stored as millimetres). Relative models give inverse depth up to scale and shift;
it is normalised per frame and flipped so that it grows with distance (see `format` for the PNG encoding).
Re-running resumes: frames with a depth PNG are skipped. Needs torch and transformers (the `depth` extra).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from PIL import Image
from tqdm import tqdm

from dcling_jax.data import format as fmt


def relative_to_png(inverse_depth: np.ndarray) -> np.ndarray:
    """Relative inverse depth (H, W) -> uint16 1 + 65534 * r, r in [0, 1] growing with distance; flat input -> r = 0."""
    inverse_depth = np.asarray(inverse_depth, dtype=np.float64)
    low, high = float(inverse_depth.min()), float(inverse_depth.max())
    r = (high - inverse_depth) / (high - low) if high > low else np.zeros_like(inverse_depth)
    return np.rint(1.0 + (fmt.MAX_DEPTH_PNG - 1) * r).astype(np.uint16)


def add_depth(folder: str | Path, model_dir: str | Path, batch_size: int = 8, device: str = "cpu", progress: bool = True) -> int:
    """Write missing depth PNGs for every trajectory in `folder`; returns the number of frames written."""
    import torch
    from transformers import AutoImageProcessor, AutoModelForDepthEstimation

    model_dir = Path(model_dir)
    if not model_dir.is_dir():
        raise FileNotFoundError(f"{model_dir}: not a directory; --model must be a local folder saved with save_pretrained")
    processor = AutoImageProcessor.from_pretrained(model_dir, local_files_only=True)
    model = AutoModelForDepthEstimation.from_pretrained(model_dir, local_files_only=True).to(device).eval()
    kind = "metric" if getattr(model.config, "depth_estimation_type", "relative") == "metric" else "relative"
    source = model_dir.name
    todo = []
    for name in fmt.list_trajectories(folder):
        traj_dir = Path(folder) / name
        meta = fmt.read_depth_meta(traj_dir)
        if meta is not None and meta != fmt.DepthMeta(source, kind):
            raise fmt.DatasetError(traj_dir / fmt.DEPTH_META, f"holds {meta.kind} depth from {meta.source!r}, not {kind} depth "
                                   f"from {source!r}; delete its depth/ and depth.json to replace it")
        positions, _ = fmt.read_traj_data(traj_dir)
        missing = [i for i in range(len(positions)) if not fmt.depth_path(traj_dir, i).exists()]
        if missing:
            fmt.write_depth_meta(traj_dir, source, kind)
            todo += [(traj_dir, i) for i in missing]
    for start in tqdm(range(0, len(todo), batch_size), desc="depth", unit="batch", disable=not progress):
        batch = todo[start:start + batch_size]
        images = []
        for traj_dir, i in batch:
            with Image.open(fmt.frame_path(traj_dir, i)) as image:
                images.append(image.convert("RGB"))
        inputs = processor(images=images, return_tensors="pt").to(device)
        with torch.no_grad():
            outputs = model(**inputs)
        sizes = [(image.height, image.width) for image in images]
        predictions = processor.post_process_depth_estimation(outputs, target_sizes=sizes)
        for (traj_dir, i), prediction in zip(batch, predictions):
            depth = prediction["predicted_depth"].float().cpu().numpy()
            values = fmt.metric_depth_to_png(depth) if kind == "metric" else relative_to_png(depth)
            fmt.write_depth_png(fmt.depth_path(traj_dir, i), values)
    return len(todo)

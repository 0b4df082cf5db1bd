"""Training output: TensorBoard event files, a progress bar, one-line summaries, and an event-file reader.

`EventWriter` writes scalars, images and text into `<logdir>/events.out.tfevents.*` with tensorboardX (no
TensorFlow). Images are numpy arrays, (H, W, 3) or (H, W) in HWC layout, either uint8 in [0, 255] or float in
[0, 1]; `figure_image` turns a matplotlib figure into such an array. Only one process of a multi-host run should
write: pass `enabled=jax.process_index() == 0`; a disabled writer creates no files and ignores every call.
Text appears in TensorBoard under the tag `<tag>/text_summary`.

`read_events` reads event files back (the TFRecord framing parsed here, the records with tensorboardX's
protobuf classes), for tests and quick checks without a TensorBoard server.
"""

from __future__ import annotations

import io
import math
import struct
from collections.abc import Mapping
from pathlib import Path

import numpy as np
import tqdm
from tensorboardX import SummaryWriter
from tensorboardX.proto import event_pb2

TEXT_SUFFIX = "/text_summary"


class EventWriter:
    """TensorBoard output of one run; `step` is always the optimiser step."""

    def __init__(self, logdir: str | Path, enabled: bool = True):
        self.logdir = Path(logdir)
        self._writer = SummaryWriter(str(self.logdir)) if enabled else None

    def scalars(self, step: int, values: Mapping[str, float], prefix: str = "") -> None:
        """One scalar per key, tagged `<prefix>/<key>` (or `<key>` without a prefix)."""
        if self._writer is None:
            return
        for key, value in values.items():
            tag = f"{prefix}/{key}" if prefix else key
            self._writer.add_scalar(tag, float(value), int(step))

    def image(self, tag: str, image: np.ndarray, step: int) -> None:
        """An (H, W, 3) or (H, W) image, uint8 in [0, 255] or float in [0, 1]."""
        if self._writer is None:
            return
        image = np.asarray(image)
        if image.ndim == 2:
            image = np.repeat(image[..., None], 3, axis=-1)
        if image.ndim != 3 or image.shape[-1] != 3:
            raise ValueError(f"image '{tag}': expected shape (H, W) or (H, W, 3), got {image.shape}")
        if image.dtype != np.uint8:
            image = np.clip(image.astype(np.float32), 0.0, 1.0)
        self._writer.add_image(tag, image, int(step), dataformats="HWC")

    def text(self, tag: str, text: str, step: int = 0) -> None:
        """Text (markdown) shown in TensorBoard's text tab under `<tag>/text_summary`."""
        if self._writer is None:
            return
        self._writer.add_text(tag, text, int(step))

    def flush(self) -> None:
        if self._writer is not None:
            self._writer.flush()

    def close(self) -> None:
        if self._writer is not None:
            self._writer.close()

    def __enter__(self) -> EventWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def figure_image(figure) -> np.ndarray:
    """A matplotlib figure rendered to a (H, W, 3) uint8 array (the figure is left open)."""
    import matplotlib.image

    buffer = io.BytesIO()
    figure.savefig(buffer, format="png")
    buffer.seek(0)
    rgba = matplotlib.image.imread(buffer, format="png")
    return (rgba[..., :3] * 255.0 + 0.5).astype(np.uint8)


def progress_bar(total: int, initial: int = 0, desc: str = "train", enabled: bool = True) -> tqdm.tqdm:
    """A bar over optimiser steps showing rate and ETA; `bar.set_postfix(loss=...)` adds live values."""
    return tqdm.tqdm(total=total, initial=initial, desc=desc, unit="step", dynamic_ncols=True, disable=not enabled)


def summary_line(step: int, values: Mapping[str, float], epoch: int | None = None) -> str:
    """`step 1200 | epoch 3 | key value | ...`, values to 4 significant digits."""
    parts = [f"step {int(step)}"]
    if epoch is not None:
        parts.append(f"epoch {int(epoch)}")
    parts.extend(f"{key} {_number(value)}" for key, value in values.items())
    return " | ".join(parts)


def print_summary(step: int, values: Mapping[str, float], epoch: int | None = None) -> str:
    """Print `summary_line` without breaking an active progress bar; returns the line."""
    line = summary_line(step, values, epoch)
    tqdm.tqdm.write(line)
    return line


def read_events(logdir: str | Path) -> dict[str, list[tuple[int, object]]]:
    """Every summary value in the event files under `logdir`: tag -> [(step, value), ...] in file order.

    A value is a float for scalars, an (H, W, C) uint8 array for images and a str for text. A truncated last
    record (a run killed while writing) is ignored.
    """
    import cv2

    events: dict[str, list[tuple[int, object]]] = {}
    for path in sorted(Path(logdir).rglob("events.out.tfevents.*")):
        for event in _records(path.read_bytes()):
            for value in event.summary.value:
                kind = value.WhichOneof("value")
                if kind == "simple_value":
                    item = float(value.simple_value)
                elif kind == "image":
                    encoded = np.frombuffer(value.image.encoded_image_string, np.uint8)
                    item = cv2.cvtColor(cv2.imdecode(encoded, cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
                elif kind == "tensor" and value.metadata.plugin_data.plugin_name == "text":
                    item = b"".join(value.tensor.string_val).decode()
                else:
                    continue
                events.setdefault(value.tag, []).append((int(event.step), item))
    return events


def _records(data: bytes):
    """TFRecord framing: uint64 length, uint32 length CRC, payload, uint32 payload CRC."""
    offset = 0
    while offset + 12 <= len(data):
        (length,) = struct.unpack("<Q", data[offset : offset + 8])
        end = offset + 12 + length
        if end + 4 > len(data):
            return
        yield event_pb2.Event.FromString(data[offset + 12 : end])
        offset = end + 4


def _number(value: float) -> str:
    value = float(value)
    return f"{value:.4g}" if math.isfinite(value) else str(value)

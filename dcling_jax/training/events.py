"""Training output: TensorBoard event files, a progress bar, one-line summaries, and an event-file reader.

`EventWriter` writes scalars, images and text into `<logdir>/events.out.tfevents.*`, the format TensorBoard
reads. Images are numpy arrays, (H, W, 3) or (H, W) in HWC layout, either uint8 in [0, 255] or float in [0, 1]
(stored as PNG); `figure_image` turns a matplotlib figure into such an array. Text (markdown) appears in
TensorBoard's text tab under the tag `<tag>/text_summary`. Only one process of a multi-host run should write:
pass `enabled=jax.process_index() == 0`; a disabled writer creates no files and ignores every call. Every call
reaches the file before it returns, so a running TensorBoard sees it and a killed run loses nothing written.

The file format is written here, with no TensorFlow and no tensorboardX (whose import pulls torch when it is
installed): a sequence of TFRecords (uint64 length, masked CRC-32C of the length, payload, masked CRC-32C of
the payload), each payload one `tensorflow.Event` protobuf message, encoded by hand. Only the fields this module
writes are encoded, with the field numbers of TensorFlow's `event.proto`, `summary.proto`, `tensor.proto` and
`tensor_shape.proto`:

    Event          wall_time 1 (double), step 2 (int64), file_version 3 (string), summary 5 (Summary)
    Summary        value 1 (repeated Value)
    Value          tag 1, simple_value 2 (float), image 4 (Image), tensor 8 (TensorProto), metadata 9
    Image          height 1, width 2, colorspace 3, encoded_image_string 4 (PNG)
    TensorProto    dtype 1 (DT_STRING = 7), tensor_shape 2 (dim 2 (size 1)), string_val 8 (repeated bytes)
    SummaryMetadata  plugin_data 1 (plugin_name 1, content 2)

`read_events` reads event files back (checking both CRCs; a decoder for the same fields), for tests and quick
checks without a TensorBoard server.
"""

from __future__ import annotations

import io
import itertools
import math
import os
import socket
import struct
import time
from collections.abc import Iterator, Mapping
from pathlib import Path

import numpy as np
import tqdm
from PIL import Image

TEXT_SUFFIX = "/text_summary"
TEXT_PLUGIN = "text"
FILE_VERSION = "brain.Event:2"
DT_STRING = 7
COLORSPACE_RGB = 3

_file_counter = itertools.count()


class EventWriter:
    """TensorBoard output of one run; `step` is always the optimiser step."""

    def __init__(self, logdir: str | Path, enabled: bool = True):
        self.logdir = Path(logdir)
        self._file = None
        if enabled:
            self.logdir.mkdir(parents=True, exist_ok=True)
            name = f"{int(time.time()):010d}.{socket.gethostname()}.{os.getpid()}.{next(_file_counter)}"
            self._file = open(self.logdir / f"events.out.tfevents.{name}", "xb")
            self._write(_double(1, time.time()) + _bytes(3, FILE_VERSION.encode()))

    def scalars(self, step: int, values: Mapping[str, float], prefix: str = "") -> None:
        """One scalar per key, tagged `<prefix>/<key>` (or `<key>` without a prefix)."""
        if self._file is None or not values:
            return
        prefix = f"{prefix}/" if prefix else ""
        self._summary(step, [_tag(prefix + key) + _float(2, float(value)) for key, value in values.items()])

    def image(self, tag: str, image: np.ndarray, step: int) -> None:
        """An (H, W, 3) or (H, W) image, uint8 in [0, 255] or float in [0, 1]."""
        if self._file is None:
            return
        image = np.asarray(image)
        if image.ndim == 2:
            image = np.repeat(image[..., None], 3, axis=-1)
        if image.ndim != 3 or image.shape[-1] != 3:
            raise ValueError(f"image '{tag}': expected shape (H, W) or (H, W, 3), got {image.shape}")
        if image.dtype != np.uint8:
            image = (np.clip(image.astype(np.float32), 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)
        png = io.BytesIO()
        Image.fromarray(image).save(png, format="PNG")
        height, width, _ = image.shape
        encoded = _varint_field(1, height) + _varint_field(2, width) + _varint_field(3, COLORSPACE_RGB)
        self._summary(step, [_tag(tag) + _bytes(4, encoded + _bytes(4, png.getvalue()))])

    def text(self, tag: str, text: str, step: int = 0) -> None:
        """Text (markdown) shown in TensorBoard's text tab under `<tag>/text_summary`."""
        if self._file is None:
            return
        metadata = _bytes(1, _bytes(1, TEXT_PLUGIN.encode()))
        tensor = _varint_field(1, DT_STRING) + _bytes(2, _bytes(2, _varint_field(1, 1))) + _bytes(8, text.encode())
        self._summary(step, [_tag(tag + TEXT_SUFFIX) + _bytes(8, tensor) + _bytes(9, metadata)])

    def close(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None

    def __enter__(self) -> EventWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _summary(self, step: int, values: list[bytes]) -> None:
        summary = b"".join(_bytes(1, value) for value in values)
        self._write(_double(1, time.time()) + _varint_field(2, int(step)) + _bytes(5, summary))

    def _write(self, event: bytes) -> None:
        length = struct.pack("<Q", len(event))
        self._file.write(length + _packed_crc(length) + event + _packed_crc(event))
        self._file.flush()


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

    A value is a float for scalars, an (H, W, 3) uint8 array for images and a str for text. A file is read up
    to its first damaged record (truncated, or failing its CRC, as when a run was killed while writing).
    """
    events: dict[str, list[tuple[int, object]]] = {}
    for path in sorted(Path(logdir).rglob("events.out.tfevents.*")):
        for record in _records(path.read_bytes()):
            event = _fields(record)
            step = _int64(event.get(2, [0])[-1])
            for summary in event.get(5, []):
                for value in _fields(summary).get(1, []):
                    value = _fields(value)
                    item = _summary_value(value)
                    if item is not None:
                        events.setdefault(value[1][-1].decode(), []).append((step, item))
    return events


def _summary_value(value: dict[int, list]) -> object | None:
    """A Summary.Value's scalar, image or text; None for any other kind."""
    if 2 in value:
        return struct.unpack("<f", value[2][-1])[0]
    if 4 in value:
        png = _fields(value[4][-1])[4][-1]
        return np.asarray(Image.open(io.BytesIO(png)).convert("RGB"))
    if 8 in value and 9 in value:
        plugin = _fields(_fields(value[9][-1]).get(1, [b""])[-1]).get(1, [b""])[-1]
        if plugin.decode() == TEXT_PLUGIN:
            return b"".join(_fields(value[8][-1]).get(8, [])).decode()
    return None


def _records(data: bytes) -> Iterator[bytes]:
    """The payloads of a TFRecord file, up to the first truncated or corrupt record."""
    offset = 0
    while offset + 12 <= len(data):
        length_bytes = data[offset : offset + 8]
        (length,) = struct.unpack("<Q", length_bytes)
        end = offset + 12 + length
        if data[offset + 8 : offset + 12] != _packed_crc(length_bytes) or end + 4 > len(data):
            return
        payload = data[offset + 12 : end]
        if data[end : end + 4] != _packed_crc(payload):
            return
        yield payload
        offset = end + 4


# Protobuf wire format: a key varint (field number << 3 | wire type) before each field; wire type 0 varint,
# 1 fixed 64-bit, 2 length-delimited (a length varint, then the bytes), 5 fixed 32-bit; little-endian.


def _varint(value: int) -> bytes:
    value &= (1 << 64) - 1  # a negative int64 is written as its 64-bit two's complement
    out = bytearray()
    while value > 0x7F:
        out.append(value & 0x7F | 0x80)
        value >>= 7
    out.append(value)
    return bytes(out)


def _varint_field(field: int, value: int) -> bytes:
    return _varint(field << 3) + _varint(value)


def _double(field: int, value: float) -> bytes:
    return _varint(field << 3 | 1) + struct.pack("<d", value)


def _float(field: int, value: float) -> bytes:
    return _varint(field << 3 | 5) + struct.pack("<f", value)


def _bytes(field: int, data: bytes) -> bytes:
    return _varint(field << 3 | 2) + _varint(len(data)) + data


def _tag(tag: str) -> bytes:
    return _bytes(1, tag.encode())


def _fields(data: bytes) -> dict[int, list]:
    """A message's fields: number -> values in order (int for varints, bytes for every other wire type)."""
    fields: dict[int, list] = {}
    offset = 0
    while offset < len(data):
        key, offset = _read_varint(data, offset)
        wire_type = key & 7
        if wire_type == 0:
            value, offset = _read_varint(data, offset)
        elif wire_type == 2:
            length, offset = _read_varint(data, offset)
            value, offset = data[offset : offset + length], offset + length
        elif wire_type in (1, 5):
            size = 8 if wire_type == 1 else 4
            value, offset = data[offset : offset + size], offset + size
        else:
            raise ValueError(f"event record: unsupported protobuf wire type {wire_type}")
        fields.setdefault(key >> 3, []).append(value)
    return fields


def _read_varint(data: bytes, offset: int) -> tuple[int, int]:
    value = shift = 0
    while True:
        byte = data[offset]
        offset += 1
        value |= (byte & 0x7F) << shift
        shift += 7
        if byte < 0x80:
            return value, offset


def _int64(value: int) -> int:
    return value - (1 << 64) if value >= 1 << 63 else value


# CRC-32C (Castagnoli, reflected polynomial 0x82F63B78), masked as TFRecord does.


def _crc_table() -> list[int]:
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = (crc >> 1) ^ 0x82F63B78 if crc & 1 else crc >> 1
        table.append(crc)
    return table


_CRC_TABLE = _crc_table()


def _crc32c(data: bytes) -> int:
    crc = 0xFFFFFFFF
    table = _CRC_TABLE
    for byte in data:
        crc = table[(crc ^ byte) & 0xFF] ^ (crc >> 8)
    return crc ^ 0xFFFFFFFF


def _packed_crc(data: bytes) -> bytes:
    """The masked CRC-32C that follows the length and the payload of a TFRecord, as 4 little-endian bytes."""
    crc = _crc32c(data)
    return struct.pack("<I", (((crc >> 15) | (crc << 17)) + 0xA282EAD8) & 0xFFFFFFFF)


def _number(value: float) -> str:
    value = float(value)
    return f"{value:.4g}" if math.isfinite(value) else str(value)

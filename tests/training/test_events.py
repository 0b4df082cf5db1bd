"""TensorBoard events written and read back (by `read_events`, by TensorBoard), the progress bar, the summary line."""

import io

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
from PIL import Image  # noqa: E402

from dcling_jax.training.events import (  # noqa: E402
    EventWriter,
    figure_image,
    print_summary,
    progress_bar,
    read_events,
    summary_line,
)


def test_events_contain_the_expected_tags_steps_and_values(tmp_path):
    image = np.zeros((6, 8, 3), np.uint8)
    image[:, :4, 0] = 255
    with EventWriter(tmp_path) as writer:
        writer.scalars(1, {"loss": 0.5, "lr": 1e-4}, prefix="train")
        writer.scalars(2, {"loss": 0.25}, prefix="train")
        writer.scalars(2, {"recon/ade": 1.5})
        writer.image("samples", image, 2)
        writer.image("depth", np.linspace(0, 1, 12, dtype=np.float32).reshape(3, 4), 2)
        writer.text("config", "method: dcling", 0)
    events = read_events(tmp_path)
    assert set(events) == {"train/loss", "train/lr", "recon/ade", "samples", "depth", "config/text_summary"}
    assert events["train/loss"] == [(1, 0.5), (2, 0.25)]
    assert events["train/lr"][0][1] == pytest.approx(1e-4)
    (step, stored), = events["samples"]
    assert step == 2
    np.testing.assert_array_equal(stored, image)
    assert events["depth"][0][1].shape == (3, 4, 3)
    assert events["config/text_summary"] == [(0, "method: dcling")]


def test_a_truncated_event_file_is_read_up_to_the_damage(tmp_path):
    with EventWriter(tmp_path) as writer:
        for step in range(5):
            writer.scalars(step, {"loss": float(step)})
    (path,) = tmp_path.glob("events.out.tfevents.*")
    path.write_bytes(path.read_bytes()[:-10])
    assert read_events(tmp_path)["loss"] == [(s, float(s)) for s in range(4)]


def test_a_record_failing_its_checksum_ends_the_read(tmp_path):
    with EventWriter(tmp_path) as writer:
        for step in range(3):
            writer.scalars(step, {"loss": float(step)})
    (path,) = tmp_path.glob("events.out.tfevents.*")
    data = bytearray(path.read_bytes())
    data[-6] ^= 0xFF  # inside the last record's payload
    path.write_bytes(bytes(data))
    assert read_events(tmp_path)["loss"] == [(0, 0.0), (1, 1.0)]


def test_tensorboard_reads_the_scalars_images_and_text(tmp_path):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator
    from tensorboard.util.tensor_util import make_ndarray

    image = np.arange(4 * 5 * 3, dtype=np.uint8).reshape(4, 5, 3)
    with EventWriter(tmp_path) as writer:
        writer.scalars(3, {"loss": 0.5, "lr": 1e-4}, prefix="train")
        writer.image("samples", image, 3)
        writer.text("config", "method: dcling", 0)
    accumulator = EventAccumulator(str(tmp_path))
    accumulator.Reload()
    assert [(event.step, event.value) for event in accumulator.Scalars("train/loss")] == [(3, 0.5)]
    assert accumulator.Scalars("train/lr")[0].value == pytest.approx(1e-4)
    (stored,) = accumulator.Images("samples")
    assert (stored.step, stored.width, stored.height) == (3, 5, 4)
    np.testing.assert_array_equal(np.asarray(Image.open(io.BytesIO(stored.encoded_image_string))), image)
    (text,) = accumulator.Tensors("config/text_summary")
    assert accumulator.SummaryMetadata("config/text_summary").plugin_data.plugin_name == "text"
    assert make_ndarray(text.tensor_proto).tolist() == [b"method: dcling"]


def test_a_disabled_writer_writes_nothing(tmp_path):
    writer = EventWriter(tmp_path / "off", enabled=False)
    writer.scalars(1, {"loss": 1.0})
    writer.image("x", np.zeros((2, 2, 3), np.uint8), 1)
    writer.close()
    assert not (tmp_path / "off").exists()


def test_images_of_the_wrong_shape_are_refused(tmp_path):
    with EventWriter(tmp_path) as writer, pytest.raises(ValueError, match="samples"):
        writer.image("samples", np.zeros((2, 2, 5)), 0)


def test_figure_image_renders_a_figure_to_rgb():
    figure, axes = plt.subplots(figsize=(2, 1), dpi=50)
    axes.plot([0, 1], [0, 1], color="red")
    image = figure_image(figure)
    plt.close(figure)
    assert image.shape == (50, 100, 3) and image.dtype == np.uint8
    assert (image[..., 0] > 200).any() and (image[..., 1] < 50).any()


def test_progress_bar_shows_rate_and_eta(capsys):
    bar = progress_bar(total=10, initial=4)
    bar.update(3)
    text = str(bar)
    bar.close()
    assert "7/10" in text and "step/s" in text and "<" in text


def test_summary_line_is_one_line_with_rounded_values(capsys):
    line = print_summary(1200, {"loss": 0.123456, "recon/ade": 2.0, "bad": float("nan")}, epoch=3)
    assert line == "step 1200 | epoch 3 | loss 0.1235 | recon/ade 2 | bad nan"
    assert capsys.readouterr().out.strip() == line
    assert summary_line(5, {}) == "step 5"

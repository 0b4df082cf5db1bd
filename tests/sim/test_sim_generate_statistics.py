"""A small generated office dataset teaches avoidance: obstacles close ahead in many frames, labels that bend there;
the statistics are printed and written into data_config.yaml.

A seeded sample of 16 trajectories: over 60 the office has about 27 % of its frames with an obstacle ahead and a
median lateral label offset of about 0.23 m on them; single 16-trajectory datasets range over about 23-29 %."""

import yaml

from dcling_jax.data.config import load_data_config
from dcling_jax.sim.generate import format_statistics, generate_dataset


def test_a_small_office_dataset_has_obstacles_close_ahead_and_bending_labels(tmp_path, capsys):
    folder = generate_dataset("office", 16, seed=1, out_dir=tmp_path, image_size=(32, 24), progress=True)
    stats = yaml.safe_load((tmp_path / "data_config.yaml").read_text())[folder.name]["statistics"]
    assert format_statistics(folder.name, stats) in capsys.readouterr().out
    assert stats["trajectories"] == 16 and stats["attempts"] >= 16 and stats["labelled_frames"] > 16 * 20
    assert stats["obstacle_ahead_fraction"] >= 0.25
    assert stats["label_lateral_offset_median_obstacle_ahead_m"] >= 0.2
    assert load_data_config(tmp_path / "data_config.yaml").metric_waypoint_spacing == {folder.name: 0.15}

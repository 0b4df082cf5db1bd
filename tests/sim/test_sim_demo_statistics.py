"""Demonstration statistics on hand-built cases: what counts as an obstacle ahead, and the label's lateral offset."""

import math

import numpy as np
import pytest

from dcling_jax.sim import domains, scenes
from dcling_jax.sim.generate import (
    AHEAD_MARGIN_M,
    AHEAD_RANGE_M,
    METRIC_WAYPOINT_SPACING_M,
    Drive,
    demonstration_statistics,
    format_statistics,
    label_lateral_offset,
    obstacle_ahead,
)

MATS = domains.office_materials(np.random.default_rng(0))
CAMERA = scenes.CameraSpec("pinhole", 110.0, 0.55, (32, 24))
FRONT = scenes.ROBOT_RADIUS_M + AHEAD_RANGE_M  # the far end of the corridor ahead, from the robot's centre
HALF_WIDTH = scenes.ROBOT_RADIUS_M + AHEAD_MARGIN_M


def scene_with(boxes=(), cylinders=(), people=()):
    walls = (scenes.Box((0.0, 3.0), (10.0, 0.1), 2.6, "office_wall"), scenes.Box((0.0, -3.0), (10.0, 0.1), 2.6, "office_wall"))
    return scenes.Scene("statistics", (-10.0, -3.0, 10.0, 3.0), CAMERA, MATS, "carpet", boxes=walls + tuple(boxes), cylinders=tuple(cylinders), people=tuple(people))


def box_at(x, y, half=(0.2, 0.2), yaw=0.0):
    return scenes.Box((x, y), half, 0.6, "cardboard", yaw, "box", in_map=False)


ROBOT = np.array([[0.0, 0.0, 0.0]])  # at the origin, facing +x


def ahead(scene, pose=ROBOT, times=None):
    return bool(obstacle_ahead(scene, pose, times)[0])


def test_an_obstacle_dead_ahead_is_counted_and_one_behind_or_beside_is_not():
    assert ahead(scene_with([box_at(1.0, 0.0)]))  # dead ahead, 0.8 m from the centre to its face
    assert ahead(scene_with([box_at(FRONT + 0.19, 0.0)]))  # its near face just inside 1.5 m of the robot's front
    assert not ahead(scene_with([box_at(FRONT + 0.21, 0.0)]))  # just beyond
    assert not ahead(scene_with([box_at(-1.0, 0.0)]))  # behind
    assert not ahead(scene_with([box_at(0.0, 1.0)]))  # beside
    assert not ahead(scene_with([box_at(1.0, HALF_WIDTH + 0.21)]))  # ahead but out of the corridor by 1 cm
    assert ahead(scene_with([box_at(1.0, HALF_WIDTH + 0.19)]))  # its edge 1 cm into the corridor
    assert not ahead(scene_with()), "walls are not obstacles: the corridor's own walls never count"


def test_a_turned_box_counts_exactly_where_its_corner_enters_the_corridor():
    """A box turned by 45 degrees beside the corridor: its corner reaches half_size * sqrt(2) towards it."""
    reach = 0.2 * math.sqrt(2.0)
    assert ahead(scene_with([box_at(1.0, HALF_WIDTH + reach - 0.01, yaw=math.pi / 4)]))
    assert not ahead(scene_with([box_at(1.0, HALF_WIDTH + reach + 0.01, yaw=math.pi / 4)]))
    # the bounding rectangle of the same box would overlap the corridor here, the box itself does not
    assert not ahead(scene_with([box_at(FRONT + 0.25, HALF_WIDTH + 0.2, yaw=math.pi / 4)]))


def test_cylinders_and_people_count_at_the_frame_times_and_the_robots_heading_matters():
    assert ahead(scene_with(cylinders=[scenes.Cylinder((1.2, 0.3), 0.1, 0.6, "metal", "bin", False)]))
    assert not ahead(scene_with(cylinders=[scenes.Cylinder((1.2, HALF_WIDTH + 0.11), 0.1, 0.6, "metal", "bin", False)]))
    crossing = scenes.Person(((1.0, -2.0), (1.0, 2.0)), 1.0, "clothes")  # crosses the corridor 1 m ahead, at y = 0 at t = 2 s
    times = np.array([0.0, 2.0])
    poses = np.repeat(ROBOT, 2, axis=0)
    assert obstacle_ahead(scene_with(people=[crossing]), poses, times).tolist() == [False, True]
    facing_away = np.array([[0.0, 0.0, math.pi]])
    assert not ahead(scene_with([box_at(1.0, 0.0)]), facing_away)
    facing_up = np.array([[1.0, -1.0, math.pi / 2]])  # the same box, now 0.8 m ahead along +y
    assert ahead(scene_with([box_at(1.0, 0.0)]), facing_up)


def test_label_lateral_offset_is_the_largest_sideways_waypoint_of_the_next_eight():
    n = 20
    straight = np.stack([np.arange(n) * METRIC_WAYPOINT_SPACING_M, np.zeros(n), np.zeros(n)], axis=1)
    assert label_lateral_offset(straight) == pytest.approx(np.zeros(n - 8))
    # a lane change of 0.5 m to the left over frames 10..14, heading kept along x: frame 6 sees 0.3 m of it
    y = np.clip((np.arange(n) - 10) * 0.1, 0.0, 0.5)
    shifted = np.stack([np.arange(n) * METRIC_WAYPOINT_SPACING_M, y, np.zeros(n)], axis=1)
    offset = label_lateral_offset(shifted)
    assert offset[0] == pytest.approx(0.0) and offset[6] == pytest.approx(0.4) and offset[9] == pytest.approx(0.5)
    # in the robot's own frame: the same path seen by a robot heading along +y has its offsets along x
    turned = np.stack([-shifted[:, 1], shifted[:, 0], np.full(n, math.pi / 2)], axis=1)
    assert label_lateral_offset(turned) == pytest.approx(offset)
    assert len(label_lateral_offset(straight[:8])) == 0


def test_statistics_of_drives_use_the_labelled_frames_and_count_the_failed_attempts():
    n = 20
    poses = np.stack([np.arange(n) * METRIC_WAYPOINT_SPACING_M, np.zeros(n), np.zeros(n)], axis=1)
    box = box_at(poses[10, 0] + 1.0, 0.0)  # ahead (its face within 1.75 m of the centre) from frame 4 on
    drive = Drive(poses, np.zeros((0, 1, 1, 3), np.uint8), np.zeros((0, 1, 1), np.float32), True, 0.5, scene_with([box]), 1, ("too close",))
    flags = obstacle_ahead(drive.scene, poses)
    expected = flags[: n - 8]
    blind = Drive(poses, drive.rgb, drive.depth_m, True, 0.5)  # without a scene: nothing ahead
    stats = demonstration_statistics([drive, blind], [flags, obstacle_ahead(blind.scene, poses)])
    assert stats["labelled_frames"] == 2 * (n - 8)
    assert stats["obstacle_ahead_fraction"] == pytest.approx(expected.sum() / (2 * (n - 8)))
    assert 0 < expected.sum() < n - 8
    assert stats["label_lateral_offset_median_m"] == pytest.approx(0.0)
    assert stats["label_lateral_offset_median_obstacle_ahead_m"] == pytest.approx(0.0)
    assert (stats["trajectories"], stats["attempts"], stats["failed_attempts"]) == (2, 3, {"too close": 1})
    line = format_statistics("sim_test", stats)
    assert line.startswith("sim_test: 24 labelled frames, obstacle within 1.5 m ahead in ") and "from 3 attempts (1 too close)" in line

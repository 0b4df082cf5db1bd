"""The demonstrating expert plans on the map only, discovers an unmapped box late and swerves round it safely."""

import numpy as np
import pytest

from dcling_jax.sim import geometry, scenarios
from dcling_jax.sim.expert import VIA_TOLERANCE_M, Expert, Planner
from dcling_jax.sim.generate import MIN_CLEARANCE_M, drive_expert, label_lateral_offset, obstacle_ahead
from dcling_jax.sim.robot import World


def drive(scene, expert):
    world = World(scene)
    try:
        return drive_expert(world, expert, scene.start, max_time_s=120.0, render=False)
    finally:
        world.close()


def swerve_distance(d, box, centre_line):
    """How far the robot's centre is from the box's footprint when it first leaves the centre line (by 5 cm)."""
    distance = np.array([geometry.object_distance(box, p[:2]) for p in d.poses])
    off_line = (np.abs(d.poses[:, 1] - centre_line) > 0.05) & (d.poses[:, 0] < box.center[0])
    return float(distance[np.argmax(off_line)]) if off_line.any() else 0.0


@pytest.mark.parametrize("seed", [0, 1])
def test_late_expert_swerves_round_an_unmapped_box_on_its_route_only_once_it_is_near(seed):
    scene = scenarios.make_scenario_scene("basic_obstacle", seed)  # a 12 m corridor, the box in its middle, not on the map
    box = next(b for b in scene.boxes if not b.in_map)
    centre_line = scene.start[1]
    late = drive(scene, Expert(Planner(scene.mapped(), scene.goal), (), unmapped=[box]))
    assert late.reached and late.swerves == 1
    assert late.min_clearance_m >= MIN_CLEARANCE_M  # no collision, and nothing the closed loop would intervene on
    assert 0.5 < swerve_distance(late, box, centre_line) < 1.3  # discovered at 2.5 m, it holds its course until about 1 m
    before = late.poses[:, 0] < box.center[0] - box.half_size[0]
    offset = label_lateral_offset(late.poses)
    assert offset[before[: len(offset)]].max() > 0.2  # the labels bend before the box
    ahead = obstacle_ahead(scene, late.poses)[: len(offset)]
    assert ahead.sum() >= 5 and (offset[ahead] > 0.2).sum() >= 3  # the box is seen close ahead while the labels bend
    # the expert that knows the box from the start (the old demonstrations, and the closed-loop reference) bends
    # away about twice as far from it, and hardly ever has it close ahead
    oracle = drive(scene, Expert(Planner(scene, scene.goal), ()))
    assert swerve_distance(oracle, box, centre_line) > swerve_distance(late, box, centre_line) + 0.5
    assert obstacle_ahead(scene, oracle.poses).sum() <= ahead.sum() / 2


def test_expert_drives_through_intermediate_goals_without_stopping():
    scene = scenarios.make_scenario_scene("single_obstacle", 0).mapped()  # an 8 m x 5 m room
    via, goal = (4.0, 1.2), (7.0, 3.8)
    legs = [Planner(scene, via), Planner(scene, goal)]
    explored = drive(scene, Expert(legs))
    assert explored.reached
    assert np.min(np.linalg.norm(explored.poses[:, :2] - np.asarray(via), axis=1)) < VIA_TOLERANCE_M
    speed = np.linalg.norm(np.diff(explored.poses[:, :2], axis=0), axis=1)
    near_via = np.linalg.norm(explored.poses[1:, :2] - np.asarray(via), axis=1) < VIA_TOLERANCE_M + 0.3
    assert speed[near_via].min() > 0.05  # it passes the intermediate goal, it does not stop there

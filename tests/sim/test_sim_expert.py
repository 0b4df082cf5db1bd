"""The expert planner: reaches the goal of every scenario without coming near anything, avoids people."""

import numpy as np
import pytest

from dcling_jax.sim import scenarios
from dcling_jax.sim.episodes import SAFETY_CLEARANCE_M
from dcling_jax.sim.expert import Expert, NoRouteError, Planner
from dcling_jax.sim.generate import drive_expert
from dcling_jax.sim.robot import World


@pytest.mark.parametrize("name", list(scenarios.SCENARIOS))
def test_expert_reaches_the_goal_of_every_scenario_safely(name):
    scene = scenarios.make_scenario_scene(name, 0).with_image_size((32, 24))
    world = World(scene)
    drive = drive_expert(world, Expert(Planner(scene, scene.goal), scene.people), scene.start, max_time_s=300.0, render=False)
    assert drive.reached
    assert drive.min_clearance_m > SAFETY_CLEARANCE_M
    steps = np.linalg.norm(np.diff(drive.poses[:, :2], axis=0), axis=1)
    assert steps.max() <= 0.45 / 3 + 1e-9


def test_expert_without_people_prediction_would_collide_in_the_dynamic_corridor():
    """The people matter: an expert that ignores them runs into one (so the avoidance is doing the work)."""
    scene = scenarios.make_scenario_scene("dynamic_corridor", 0).with_image_size((32, 24))
    world = World(scene)
    blind = drive_expert(world, Expert(Planner(scene, scene.goal), ()), scene.start, max_time_s=300.0, render=False)
    assert blind.min_clearance_m < SAFETY_CLEARANCE_M


def test_cost_to_go_is_a_path_length_and_routes_vary_with_the_seed():
    scene = scenarios.make_scenario_scene("single_obstacle", 0)
    planner = Planner(scene, scene.goal)
    start_cost = float(planner.cost_at(np.asarray(scene.start[:2])))
    straight = float(np.hypot(scene.goal[0] - scene.start[0], scene.goal[1] - scene.start[1]))
    assert straight < start_cost < 2.5 * straight  # the detour around the chair, weighted near obstacles
    a = Planner(scene, scene.goal, np.random.default_rng(1), diversity=1.5).cost
    b = Planner(scene, scene.goal, np.random.default_rng(2), diversity=1.5).cost
    finite = np.isfinite(a) & np.isfinite(b)
    assert not np.allclose(a[finite], b[finite])


def test_goal_inside_an_obstacle_is_refused():
    scene = scenarios.make_scenario_scene("basic_obstacle", 0)
    with pytest.raises(NoRouteError, match="too close to an obstacle"):
        Planner(scene, (scene.boxes[-1].center[0], scene.boxes[-1].center[1]))

"""Collision and clearance queries against exact 2-D geometry; the robot's motion limits and waypoint follower."""

import math

import numpy as np
import pytest

from dcling_jax.sim import domains, geometry, scenes
from dcling_jax.sim.robot import MAX_V, MAX_W, World, follow_waypoint, integrate, to_robot_frame

MATS = domains.office_materials(np.random.default_rng(0))
CAMERA = scenes.CameraSpec("pinhole", 110.0, 0.5, (32, 24))


def _scene(people=()):
    boxes = (
        scenes.Box((3.0, 0.0), (0.3, 0.6), 1.0, "wood", yaw=0.5, kind="desk"),
        scenes.Box((-2.0, 1.0), (1.0, 0.1), 2.0, "office_wall"),
    )
    cyls = (scenes.Cylinder((0.0, -2.5), 0.3, 1.0, "metal", "bin"),)
    return scenes.Scene("geometry", (-5.0, -5.0, 6.0, 5.0), CAMERA, MATS, "carpet", boxes=boxes, cylinders=cyls, people=people)


def _robot_clearance(scene, xy):
    return max(min(geometry.footprint_distance(scene, xy) - scenes.ROBOT_RADIUS_M, scenes.CLEARANCE_RANGE_M), -1.0)


def test_clearance_matches_exact_geometry_at_random_points():
    scene = _scene()
    world = World(scene)
    rng = np.random.default_rng(1)
    checked = 0
    for xy in rng.uniform([-4.0, -4.0], [5.0, 4.0], size=(300, 2)):
        expected = _robot_clearance(scene, xy)
        if expected < 0.0:
            continue
        world.set_state((xy[0], xy[1], rng.uniform(-np.pi, np.pi)))
        assert world.clearance() == pytest.approx(min(expected, scenes.CLEARANCE_RANGE_M), abs=0.01), xy
        checked += 1
    assert checked > 200


def test_collision_reported_exactly_when_footprints_overlap():
    scene = _scene()
    world = World(scene)
    # approach the rotated desk along x at y = 0: exact contact where the robot's disc touches its footprint
    xs = np.linspace(1.5, 2.6, 111)
    overlap = [geometry.footprint_distance(scene, (x, 0.0)) < scenes.ROBOT_RADIUS_M for x in xs]
    reported = []
    for x in xs:
        world.set_state((x, 0.0, 0.0))
        reported.append(any(name.startswith("box0") for name in world.colliding()))
    first_expected = int(np.argmax(overlap))
    first_reported = int(np.argmax(reported))
    assert any(overlap) and any(reported)
    assert abs(first_reported - first_expected) <= 1  # 1 cm steps
    world.set_state((0.0, -2.5 + 0.3 + 0.25 - 0.02, 0.0))  # 2 cm into the bin
    assert world.colliding() == ["cyl0_bin"]
    assert world.clearance() == pytest.approx(-0.02, abs=0.005)


def test_moving_person_collides_when_it_reaches_the_robot():
    person = scenes.Person(((0.0, 3.0), (0.0, -3.0)), speed=1.0, material="clothes")
    world = World(_scene(people=(person,)))
    world.set_state((0.0, 0.0, 0.0), time=0.0)  # the person is 3 m away
    assert world.colliding() == []
    world.set_state((0.0, 0.0, 0.0), time=2.48)  # 0.52 m between centres: 2 cm between the discs
    assert world.colliding() == [] and world.clearance() == pytest.approx(0.02, abs=0.005)
    world.set_state((0.0, 0.0, 0.0), time=2.52)  # 2 cm overlap
    assert world.colliding() == ["person0"] and world.clearance() == pytest.approx(-0.02, abs=0.005)


def test_person_walks_back_and_forth_along_its_path():
    person = scenes.Person(((0.0, 0.0), (4.0, 0.0), (4.0, 2.0)), speed=0.5, material="clothes", phase_m=1.0)
    assert np.allclose(person.position(0.0), [1.0, 0.0])
    assert np.allclose(person.position(10.0), [4.0, 2.0])  # 1 + 5 m = the end of the 6 m path
    assert np.allclose(person.position(14.0), [4.0, 0.0])  # and 2 m back


def test_follower_respects_the_limits_and_aims_at_the_waypoint():
    dt = 1 / 3
    v, w = follow_waypoint((5.0, 5.0), dt)
    assert v == MAX_V and w == MAX_W
    v, w = follow_waypoint((-1.0, -0.5), dt)  # behind: turn in place, no reversing
    assert v == 0.0 and w == -MAX_W
    v, w = follow_waypoint((0.1, 0.01), dt)
    assert v == pytest.approx(0.3) and w == pytest.approx(math.atan(0.1) * 3)
    assert follow_waypoint((0.0, 0.0), dt) == (0.0, 0.0)


def test_integrate_drives_an_exact_arc_and_clips_commands():
    pose = np.array([1.0, 2.0, 0.3])
    end = integrate(pose, 0.4, 0.8, 2.0)
    # an arc of radius 0.5 turning 1.6 rad: the chord in the start frame is r * (sin a, 1 - cos a)
    local = to_robot_frame(pose, end[:2])
    assert np.allclose(local, [0.5 * math.sin(1.6), 0.5 * (1 - math.cos(1.6))], atol=1e-9)
    assert end[2] == pytest.approx(0.3 + 1.6)
    fast = integrate(np.zeros(3), 10.0, 0.0, 1.0)
    assert np.allclose(fast, [MAX_V, 0.0, 0.0])

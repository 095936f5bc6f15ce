"""Moving obstacles: the motion models, the world placing them, and the scenario tables."""
from __future__ import annotations

import math
import tomllib

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from hostsim.motion import RandomWaypoint, Velocity, Waypoints, make_motion
from hostsim.world import Circle, Polygon, World, world_from_tables
from tools.scenario import ScenarioError, dump_toml, load_scenario, validate_scenario


# ---------------------------------------------------------------- motion models

def test_waypoints_interpolate_and_hold():
    w = Waypoints([[2.0, 0.0, 0.0], [6.0, 4.0, -2.0]])
    assert w.offset(0.0) == (0.0, 0.0) and w.offset(2.0) == (0.0, 0.0)   # waits for its start
    assert w.offset(4.0) == pytest.approx((2.0, -1.0))
    assert w.offset(6.0) == (4.0, -2.0) and w.offset(100.0) == (4.0, -2.0)


def test_waypoints_loop_and_bounce():
    loop = Waypoints([[0.0, 0.0, 0.0], [1.0, 1.0, 0.0], [2.0, 1.0, 1.0]], "loop")
    assert loop.offset(2.5) == pytest.approx((0.5, 0.0))      # back at the first keyframe at t = 2
    bounce = Waypoints([[0.0, 0.0, 0.0], [10.0, 0.0, 5.0]], "bounce")
    assert [bounce.offset(t)[1] for t in (5.0, 10.0, 15.0, 20.0, 25.0)] == pytest.approx([2.5, 5.0, 2.5, 0.0, 2.5])


@pytest.mark.parametrize("points, repeat, msg", [
    ([[0, 0, 0], [0, 1, 1]], "hold", "increase strictly"),
    ([[0, 0]], "hold", "[t_s, dx, dy]"),
    ([[0, 0, 0]], "loop", "at least two"),
    ([[0, 0, 0], [1, 1, 1]], "spin", "repeat must be"),
])
def test_waypoints_reject_bad_keyframes(points, repeat, msg):
    with pytest.raises(ValueError, match=msg.replace("[", r"\[").replace("]", r"\]")):
        Waypoints(points, repeat)


def test_velocity_drifts():
    assert Velocity((0.2, -0.1)).offset(10.0) == pytest.approx((2.0, -1.0))


@settings(max_examples=30, deadline=None)
@given(ax=st.floats(0.0, 3.0), ay=st.floats(0.1, 3.0), speed=st.floats(0.05, 2.0),
       pause=st.floats(0.0, 2.0), seed=st.integers(0, 2**32 - 1))
def test_random_waypoint_stays_in_its_box_at_its_speed(ax, ay, speed, pause, seed):
    rw = RandomWaypoint((ax, ay), speed, np.random.default_rng(seed), pause)
    t = np.arange(0.0, 60.0, 0.05)
    off = np.array([rw.offset(x) for x in t])
    assert off[0].tolist() == [0.0, 0.0]
    assert np.all(np.abs(off[:, 0]) <= ax + 1e-12) and np.all(np.abs(off[:, 1]) <= ay + 1e-12)
    step = np.hypot(*np.diff(off, axis=0).T)
    assert step.max() <= speed * 0.05 * (1 + 1e-9) + 1e-12


def test_random_waypoint_is_a_function_of_time_and_seed():
    """Queried out of order (a plot after the run), the path is the one the run saw."""
    a = make_motion({"type": "random-waypoint", "extent": (0.0, 1.5), "speed_mps": 0.3}, seed=7, index=2)
    b = make_motion({"type": "random-waypoint", "extent": (0.0, 1.5), "speed_mps": 0.3}, seed=7, index=2)
    c = make_motion({"type": "random-waypoint", "extent": (0.0, 1.5), "speed_mps": 0.3}, seed=7, index=3)
    late = a.offset(40.0)
    ts = np.arange(0.0, 40.01, 0.1)
    assert [a.offset(t) for t in ts] == [b.offset(t) for t in ts]
    assert b.offset(40.0) == late
    assert [c.offset(t) for t in ts] != [b.offset(t) for t in ts]      # each obstacle its own stream
    assert all(o[0] == 0.0 for o in (b.offset(t) for t in ts))          # vertical only


def test_make_motion_rejects_unknown_kind():
    assert make_motion(None) is None
    with pytest.raises(ValueError, match="unknown motion type 'teleport'"):
        make_motion({"type": "teleport"})


# ---------------------------------------------------------------- the world placing them

def test_world_moves_circles_and_polygons_for_every_query():
    square = Polygon(((0.0, 0.0), (1.0, 0.0), (1.0, 1.0), (0.0, 1.0)))
    world = World([Circle((5.0, 0.0), 0.5), square], arena=(-10, -10, 10, 10),
                  motions=[Waypoints([[0, 0, 0], [10, 0, 5]]), Velocity((0.0, -0.5))])
    ray = lambda: world.raycast(np.array([[5.0, -3.0], [0.5, -3.0]]), np.array([math.pi / 2] * 2), 20.0)
    assert ray() == pytest.approx([2.5, 3.0])
    world.set_time(4.0)                                    # circle up 2 m, square down 2 m
    assert ray() == pytest.approx([4.5, 1.0])
    blocked = world.segment_blocked(np.array([[4.0, 2.0], [-1, -1.5]]), np.array([[6.0, 2.0], [2, -1.5]]))
    assert blocked.tolist() == [True, True]
    # a robot standing where the square now is gets pushed out, and it counts as a contact
    poses, contacts = world.resolve_collisions(np.array([[0.5, -1.0, 0.0]]), 0.18)
    assert ("obstacle", 0, 1) in contacts and poses[0, 1] == pytest.approx(-1.0 + 0.18)   # square's top is at -1
    world.set_time(0.0)
    assert ray() == pytest.approx([2.5, 3.0])


def test_static_worlds_are_untouched():
    world = World([Circle((0.0, 0.0), 1.0)])
    assert not world.moving.any()
    world.set_time(100.0)
    assert world.raycast(np.array([[-3.0, 0.0]]), np.array([0.0]), 10.0) == pytest.approx([2.0])
    with pytest.raises(ValueError, match="motions has 2 entries for 1 obstacles"):
        World([Circle((0.0, 0.0), 1.0)], motions=[None, None])


def test_world_from_tables_seeds_each_obstacle():
    tables = [{"type": "circle", "center": [0, 0], "radius": 0.1,
               "motion": {"type": "random-waypoint", "extent": [0, 1], "speed_mps": 0.5}}] * 2
    w1, w2 = world_from_tables(tables, seed=3), world_from_tables(tables, seed=3)
    off1, off2 = w1.offsets(20.0), w2.offsets(20.0)
    assert off1.tolist() == off2.tolist() and off1[0].tolist() != off1[1].tolist()


# ---------------------------------------------------------------- scenario tables

def _scenario(tmp_path, motion: str):
    p = tmp_path / "moving.toml"
    p.write_text(f'[world]\nobstacles = [{{type = "circle", center = [3.0, 0.0], radius = 0.2, motion = {motion}}}]\n')
    return p


def test_scenario_motion_round_trips(tmp_path):
    for motion in ('{type = "waypoints", points = [[1, 0, 0], [5, 0, 3]], repeat = "bounce"}',
                   '{type = "velocity", velocity = [0.1, 0]}',
                   '{type = "random-waypoint", extent = [0, 1.5], speed_mps = 0.3, pause_s = 1}'):
        sc = load_scenario(str(_scenario(tmp_path, motion)))
        assert sc.world.obstacles[0].motion["type"] in ("waypoints", "velocity", "random-waypoint")
        assert validate_scenario(tomllib.loads(dump_toml(sc.to_dict()))) == sc


@pytest.mark.parametrize("motion, msg", [
    ('{type = "waypoints", pionts = [[0, 0, 0]]}', "unknown key 'world.obstacles[0].motion.pionts' — did you mean 'world.obstacles[0].motion.points'?"),
    ('{type = "waypoints"}', "world.obstacles[0].motion.points is required for a waypoints motion"),
    ('{type = "waypoints", points = [[0, 0, 0], [0, 1, 1]]}', "world.obstacles[0].motion: waypoint times must increase strictly"),
    ('{type = "waypoints", points = [[0, 0]]}', "world.obstacles[0].motion.points[0] must be [t_s, dx, dy]"),
    ('{type = "random-waypoint", extent = [0, 1], speed_mps = 0}', "world.obstacles[0].motion.speed_mps must be a finite number > 0"),
    ('{type = "warp"}', "world.obstacles[0].motion.type must be one of 'waypoints', 'velocity', 'random-waypoint'"),
    ('3', "world.obstacles[0].motion must be a table with a type"),
])
def test_scenario_motion_errors_name_the_key(tmp_path, motion, msg):
    with pytest.raises(ScenarioError) as e:
        load_scenario(str(_scenario(tmp_path, motion)))
    assert msg in str(e.value) and "moving.toml" in str(e.value)

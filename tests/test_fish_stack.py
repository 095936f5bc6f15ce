"""fish-school (seed 004) through the full stack: real robot processes in lockstep, hostsim's
motors, collisions and anonymous range-and-bearing frames. Small versions of the fish-*
scenarios; the figures behind the thresholds are in docs/fish-school.md ("Through the full
stack"). About 50 s wall on 2 cores."""
from __future__ import annotations

import pytest

import numpy as np


def _all_through_s(out, x=6.4):
    """First time every robot is past the wall (x > 6.4 m: wall face 6.2 m + body), else None."""
    through = (out.result.poses[:, :, 0] > x).all(axis=1)
    return float(out.result.t[np.argmax(through)]) if through.any() else None


def _ok(out):
    m = out.metrics
    assert m["completed"] and not out.failed and m["deadline_misses"] == 0
    assert m["radio_broadcasts"] == 0                     # seed 004: no communication at all
    return m


def test_small_school_reaches_the_goal_in_a_lattice(run):
    """12 robots, goal 6 m away. Measured (seeds 1-3): goal reached at 27.0-28.8 s, final
    lattice 0.857-0.905, one group, no collision."""
    out = run("fish-maintenance", "start.area=[-0.5, -1.0, 2.5, 2.0]",
              "world.goals=[{position = [7.0, 1.0]}]", robots=12, duration_s=45.0)
    m = _ok(out)
    assert m["goal_reached_time_s"] is not None and m["goal_reached_time_s"] < 40.0
    assert m["lattice_quality_final"] >= 0.8
    assert m["groups_final"] == 1
    assert m["collisions"] == 0


@pytest.mark.slow
def test_partition_gets_a_small_school_through_a_passage_the_goal_misses(run):
    """10 robots, the fish-passage wall (one 1 m gap 2 m off the goal line). Measured (seeds
    1-3): with partition the whole school is through at 54.6-57.7 s; without it no robot was
    through within 100 s (seeds 1, 2, an earlier state of the app). No collision."""
    on = run("fish-passage", robots=10, duration_s=80.0, seed=2)
    off = run("fish-passage", "app.params.partition=false", robots=10, duration_s=80.0, seed=2)
    _ok(on), _ok(off)
    t_on, t_off = _all_through_s(on), _all_through_s(off)
    assert on.metrics["finish_time_s"] == t_on and off.metrics["finish_time_s"] == t_off   # world.finish_x_m
    assert on.metrics["finish_count"] == 10
    assert t_on is not None and t_on < 70.0
    assert t_off is None or t_on < t_off
    assert on.metrics["collisions"] == 0 and off.metrics["collisions"] == 0


def test_school_divides_between_two_goals(run):
    """fish-two-goals (15 robots, goals at (10, +-3.5) m). Measured at 60 s (seeds 1-3): two
    groups, 6-9 robots within 2 m of each goal, a robot within 0.27 m of each, no collision."""
    out = run("fish-two-goals", duration_s=60.0, seed=2)
    m = _ok(out)
    assert m["groups_final"] >= 2
    assert m["collisions"] == 0
    end = out.result.poses[-1, :, :2]
    for goal in ((10.0, 3.5), (10.0, -3.5)):
        d = np.hypot(*(end - np.array(goal)).T)
        assert d.min() < 0.5 and (d < 2.0).sum() >= 3


@pytest.mark.slow
def test_school_splits_through_three_passageways_and_rejoins(run):
    """fish-partition (15 robots, three 1 m passageways): more than one group while passing,
    one group again at the end, everybody through, no collision."""
    out = run("fish-partition")
    m = _ok(out)
    assert m["finish_time_s"] is not None and m["collisions"] == 0
    ser = np.genfromtxt(out.out_dir / "series.csv", delimiter=",", names=True)
    passing = (ser["t_s"] > 15.0) & (ser["t_s"] <= m["finish_time_s"])
    assert ser["groups"][passing].max() > 1 and m["groups_final"] == 1


def test_two_small_schools_merge(run):
    """fish-unification with two 7-robot lattice patches 2.2 m apart (no goal): one group at
    the end."""
    d, rows = 0.6, []
    for k in range(14):
        row, col = divmod(k % 7, 3)
        y0 = 0.0 if k < 7 else 1.2 + 2.2                  # second patch 2.2 m past the first's top
        rows.append([row * d * 3 ** 0.5 / 2, y0 + (col + 0.5 * (row % 2)) * d, 0.0])
    poses = "[" + ", ".join(f"[{x!r}, {y!r}, 0.0]" for x, y, _ in rows) + "]"
    out = run("fish-unification", f"start.poses={poses}", robots=14, duration_s=30.0)
    m = _ok(out)
    ser = np.genfromtxt(out.out_dir / "series.csv", delimiter=",", names=True)
    assert ser["groups"][0] == 2 and m["groups_final"] == 1 and m["collisions"] == 0

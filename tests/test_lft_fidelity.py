"""Fidelity of lft against seed 001 beyond the three-robot triangle (issue 14): the default wedge
for 5 or more robots (the separation-keeping approach into the column, eq. 9), and the two-room
course lft-rooms on a seed that used to leave the followers behind the passage. In process
(tools.inprocess.run_swarm: hostsim's physics, sensors and radio; the real app)."""
from __future__ import annotations

import math
import random
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))    # repo root, for firmware_py
from firmware_py.app import Geometry  # noqa: E402
from firmware_py.apps.lft import Lft  # noqa: E402
from firmware_py.control.paths import wedge_slots  # noqa: E402
from firmware_py.control.transform import closest_slots, lft_lateral  # noqa: E402
from firmware_py.params import ParamError  # noqa: E402
from tools.inprocess import run_swarm  # noqa: E402

GEO = Geometry()


def wedge_overrides(n: int, rng_seed: int | None = None, spread_m: float = 0.3) -> list[str]:
    """--set overrides that put n robots on the default wedge (perturbed with rng_seed)."""
    rng = random.Random(rng_seed)
    slots = wedge_slots(n, 1.0)
    d = 0.0 if rng_seed is None else spread_m
    poses = [[x + rng.uniform(-d, d), y + rng.uniform(-d, d), rng.uniform(-d, d)] for x, y in slots]
    return [f"run.robots={n}", f"start.poses={poses}", f"formation.points={[list(s) for s in slots]}"]


def test_triangle_keeps_the_seeds_linear_transformation():
    app = Lft(1, 3, {}, GEO, random.Random(0))
    assert app.lon_eta == 1.0                      # eq. 11's psi^y exactly, as before
    assert app.slot_target(1, 0.5) == pytest.approx((-0.866 + (-0.8 + 0.866) * 0.5, 0.25), abs=2e-3)


@pytest.mark.parametrize("n", [5, 6, 7, 8])
def test_larger_wedges_keep_eq9_by_dropping_back_first(n):
    with pytest.raises(ParamError, match="slot_min_sep_m"):
        Lft(1, n, {"column_lon_eta": 1.0}, GEO, random.Random(0))   # the seed's psi^y: 0.22-0.34 m
    app = Lft(1, n, {}, GEO, random.Random(0))
    assert app.lon_eta < 1.0
    assert app.min_slot_separation >= 0.45
    # a finer grid than __init__'s (21 x 21 values of the two etas) keeps it too
    assert closest_slots(app.slots0, app.col_lon, 0, 10.0, 0.5, True, app.lon_eta, steps=20) >= 0.45
    # at lon_eta the slot is at its column place ahead-back; sideways it follows the seed's psi^x
    lon, lat = app.slot_target(n - 1, app.lon_eta)
    assert lon == pytest.approx(app.col_lon[n - 1])
    assert lat == lft_lateral(app.slots0[n - 1][1], app.lon_eta, 10.0, 0.5) and abs(lat) > 0.03


def test_six_robot_wedge_converges_without_collision():
    """Perturbed starts (+-0.3 m, +-0.3 rad), the leader drives 4 m and stops: measured E_D final
    0.007, converged at 14.7 s, closest pair 0.81 m."""
    run = run_swarm("lft-obstacles", overrides=wedge_overrides(6, rng_seed=3) + [
        "world.obstacles=[]", "run.duration_s=25", "app.params.waypoints=[[0.0, 0.0], [4.0, 0.0]]"])
    m, _ = run.metrics()
    assert run.apps[1].lon_eta < 1.0
    assert m["collisions"] == 0
    assert m["min_pair_distance_m"] > 0.5
    assert run.e_d()[-1] < 0.03
    assert m["convergence_time_s"] is not None and m["convergence_time_s"] < 22.0


@pytest.mark.slow
def test_six_robot_wedge_passes_the_passage_as_a_column():
    """lft-obstacles with 6 robots: they fall into a column through the 0.8 m passage and
    re-form the wedge beyond it. Measured: no collision, closest pair 0.568 m, E_D peak 0.92,
    converged at 45.5 s, E_D final 0.005 at 70 s."""
    run = run_swarm("lft-obstacles", overrides=wedge_overrides(6) + ["run.duration_s=70"])
    m, _ = run.metrics()
    poses = run.poses
    assert m["collisions"] == 0
    assert m["min_pair_distance_m"] > 0.45
    assert (poses[-1, :, 0] > 7.0).all()               # every robot is beyond the passage
    in_passage = (poses[:, :, 0] > 5.2) & (poses[:, :, 0] < 6.3)
    assert in_passage.any(axis=0).all()                # ... having gone through it
    assert (abs(poses[:, :, 1][in_passage]) < 0.25).all()  # single file
    assert run.e_d()[-1] < 0.03


def test_rooms_seed_5_gets_through():
    """Seed 5 used to end with both followers at the passage's wall corner (E_D final 4.34,
    flat for the last 40 s); measured now: E_D final 0.006, no collision."""
    run = run_swarm("lft-rooms", overrides=["run.seed=5"])
    m, _ = run.metrics()
    e_d = run.e_d()
    assert m["collisions"] == 0
    assert e_d[-1] < 0.05
    assert (run.poses[-1, :, 0] > 13.5).all()          # all three beyond the second door
    assert math.isfinite(m["min_pair_distance_m"]) and m["min_pair_distance_m"] > 0.4

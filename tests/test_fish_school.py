"""fish-school (seed 004): Algorithm-1 geometry and selection rules on fixed inputs, and swarm
behaviour in the fish-* scenarios in process (tools.inprocess.run_swarm: hostsim's motors,
bodies, anonymous range and bearing, proximity rings and goal beacons). Figures in comments
were measured so; docs/fish-school.md has the rest."""
from __future__ import annotations

import functools
import math
import random

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

import firmware_py.apps.fish_school as fs
from firmware_py.app import APPS, Command, Geometry, Neighbour, Observation
from firmware_py.apps.fish_school import FishSchool, local_interaction
from tools import metrics as mt
from tools.inprocess import Settled, Still, run_swarm
from tools.results import GROUPS_SERIES

D_U = 0.6
SQ3 = math.sqrt(3.0)


def make(params=None, seed=0) -> FishSchool:
    return FishSchool(0, 1, dict(params or {}), Geometry(), random.Random(seed))


def obs(neighbours=(), goals=(), prox=None, prox_max=2.0, t_s=0.0, dt_s=0.1):
    """An observation in the robot's frame: neighbours as (range, bearing) pairs."""
    beams = [prox_max] * 16 if prox is None else list(prox)
    return Observation(t_s=t_s, dt_s=dt_s,
                             neighbours=[Neighbour(-1, r, a) for r, a in neighbours],
                             proximity_m=beams, proximity_max_m=prox_max, goals=list(goals))


def polar(x, y):
    return math.hypot(x, y), math.atan2(y, x)


def pair_distances(xy: np.ndarray) -> np.ndarray:
    diff = xy[:, None, :] - xy[None, :, :]
    return np.hypot(diff[..., 0], diff[..., 1])


def school(name, *overrides, stop=None, observe=None):
    """A fish-* scenario in process: (run, metrics, groups series)."""
    r = run_swarm(name, overrides=list(overrides), stop=stop, observe=observe)
    m, series = r.metrics()
    return r, m, series[GROUPS_SERIES]


def holds(pred, hold_s: float) -> Settled:
    """A stop condition: ``pred(xy (N, 2))`` true for ``hold_s`` of sim time in a row."""
    return Settled(lambda sim: 0.0 if pred(sim.poses[:, :2]) else 1.0, 0.5, hold_s, 10.0)


def modes_into(seen: set):
    """An observer collecting every mode any robot was in."""
    return lambda tick, sim, apps: seen.update(a.mode for a in apps)


def test_one_group_at_s():
    """tools.metrics.lattice_metrics' one_group_at_s: from when the group count stays 1."""
    t = np.arange(4) * 0.1
    far = np.array([[0.0, 0.0, 0.0], [5.0, 0.0, 0.0]])
    near = np.array([[0.0, 0.0, 0.0], [0.6, 0.0, 0.0]])
    m, _ = mt.lattice_metrics(t, np.array([far, near, far, near]), 0.6)
    assert m["one_group_at_s"] == pytest.approx(0.3)
    assert mt.lattice_metrics(t, np.array([near, near, near, far]), 0.6)[0]["one_group_at_s"] is None
    assert mt.lattice_metrics(t, np.array([near] * 4), 0.6)[0]["one_group_at_s"] == 0.0


# ----------------------------------------------------------------------------- registration
def test_registered_and_validates_params():
    assert APPS["fish-school"] is FishSchool
    with pytest.raises(ValueError, match="unknown parameter"):
        make({"d_u": 0.6})
    with pytest.raises(ValueError, match="lost_behaviour"):
        make({"lost_behaviour": "dance"})
    with pytest.raises(ValueError, match="d_u_m"):
        make({"d_u_m": 0.0})


# ------------------------------------------------------------------------ Algorithm-1 geometry
def test_algorithm1_target_on_own_side_and_apex_is_fixed_point():
    s1, s2 = (0.0, 0.0), (D_U, 0.0)
    # Robot above the neighbour line: the target is above it too, and vice versa.
    up = local_interaction((0.2, 0.8), s1, s2, D_U)
    down = local_interaction((0.2, -0.8), s1, s2, D_U)
    assert up[1] > 0.0 and down[1] < 0.0
    # Target = centroid + d_u / sqrt 3 along the normal (the seed's formula, second line sin).
    ct = ((0.2 + 0.0 + D_U) / 3.0, 0.8 / 3.0)
    assert up == pytest.approx((ct[0], ct[1] + D_U / SQ3), abs=1e-12)
    # The apex at height sqrt(3)/2 d_u over the midpoint is the fixed point.
    apex = (D_U / 2.0, SQ3 / 2.0 * D_U)
    assert local_interaction(apex, s1, s2, D_U) == pytest.approx(apex, abs=1e-12)
    # With a base of any length the fixed point is still at height sqrt(3)/2 d_u (isosceles).
    wide = (1.0, SQ3 / 2.0 * D_U)
    assert local_interaction(wide, (0.0, 0.0), (2.0, 0.0), D_U) == pytest.approx(wide, abs=1e-12)
    # On the line: the left normal of s1 -> s2 (deterministic); coincident neighbours: d_u away.
    assert local_interaction((0.3, 0.0), s1, s2, D_U)[1] > 0.0
    assert local_interaction((0.3, 0.0), s2, s1, D_U)[1] < 0.0
    assert local_interaction((1.0, 0.0), (0.0, 0.0), (0.0, 0.0), D_U) == pytest.approx((D_U, 0.0))


finite = st.floats(-3.0, 3.0, allow_nan=False, allow_infinity=False)


@settings(max_examples=200, deadline=None)
@given(finite, finite, finite, finite, finite, finite)
def test_algorithm1_contracts_to_the_apex_by_three(xi, yi, x1, y1, x2, y2):
    """p_t - p* = (p_i - p*) / 3 with p* = m + sqrt(3)/2 d_u n on p_i's side (ALGORITHMS.md)."""
    ex, ey = x2 - x1, y2 - y1
    length = math.hypot(ex, ey)
    mx, my = 0.5 * (x1 + x2), 0.5 * (y1 + y2)
    nx, ny = -ey / max(length, 1e-300), ex / max(length, 1e-300)
    side = nx * (xi - mx) + ny * (yi - my)
    if length < 1e-3 or abs(side) < 1e-6:
        return
    if side < 0.0:
        nx, ny = -nx, -ny
    px, py = mx + SQ3 / 2.0 * D_U * nx, my + SQ3 / 2.0 * D_U * ny
    tx, ty = local_interaction((xi, yi), (x1, y1), (x2, y2), D_U)
    assert tx - px == pytest.approx((xi - px) / 3.0, abs=1e-9)
    assert ty - py == pytest.approx((yi - py) / 3.0, abs=1e-9)
    assert nx * (tx - mx) + ny * (ty - my) > 0.0          # the target stays on p_i's side


def test_three_point_robots_converge_to_equilateral_triangle():
    """The seed's model: every robot jumps to its Algorithm-1 target (synchronously)."""
    p = np.array([[0.0, 0.0], [1.3, 0.2], [0.4, 0.9]])
    for _ in range(200):
        p = np.array([local_interaction(tuple(p[i]), tuple(p[(i + 1) % 3]),
                                        tuple(p[(i + 2) % 3]), D_U) for i in range(3)])
    d = pair_distances(p)[np.triu_indices(3, 1)]
    assert d == pytest.approx([D_U] * 3, abs=1e-9)


def test_three_diff_drive_robots_converge_to_equilateral_triangle():
    """The app on differential-drive bodies, no goal: s1 = nearest, s2 = the other one."""
    # A robot stops once its target is within arrive_m (2 cm): sides end within a few of those
    # (measured in process 0.582-0.599 m, still after 1.5 s); with a 5 mm deadband 0.600-0.605 m.
    for arrive, rel in ((0.02, 0.05), (0.005, 0.02)):
        r = run_swarm("fish-maintenance", overrides=[
            "run.robots=3", "world.goals=[]", "start.mode=poses", "run.duration_s=30", f"app.params.arrive_m={arrive}",
            "start.poses=[[0.0, 0.0, 0.3], [1.2, 0.1, 2.0], [0.3, 1.0, -1.0]]"], stop=Still(2.0, 10.0, 1e-3))
        assert r.stopped                                    # at rest, well before 30 s
        d = pair_distances(r.poses[-1, :, :2])[np.triu_indices(3, 1)]
        assert d == pytest.approx([D_U] * 3, rel=rel)
        assert r.sim.collisions.total == 0
        assert all(a.mode == fs.MODE_MAINTENANCE for a in r.apps)


# ------------------------------------------------------------------------------- selection
SELF_G = {"goal_from_centroid": False}          # the seed's G: the goal bearing from the robot


def test_maintenance_selection_and_virtual_point():
    app = make(SELF_G)
    # A neighbour ahead in A(G) (G = 0): s1 is it; s2 minimises |s1 - j| + |j|.
    app.step(obs([(0.6, 0.1), (0.6, 1.2), (1.5, 0.0), (0.7, -2.5)], goals=[(5.0, 0.0)]))
    assert app.mode == fs.MODE_MAINTENANCE and not app.s1_virtual
    assert polar(*app.s1) == pytest.approx((0.6, 0.1))
    assert polar(*app.s2) == pytest.approx((0.6, 1.2))
    # Nothing in A(G): s1 is the virtual point d_v along G, driven to straight at v_lead.
    cmd = app.step(obs([(0.6, math.pi), (0.6, 2.0)], goals=[(5.0, 0.0)]))
    assert app.s1_virtual and polar(*app.s1) == pytest.approx((1.2, 0.0))
    assert app.s2 is None and cmd.v_mps == pytest.approx(app.cfg["v_lead_mps"])
    # Seed variant: the virtual point is paired with s2 through Algorithm-1.
    seed_app = make({"lead_straight": False, **SELF_G})
    seed_app.step(obs([(0.6, math.pi), (0.6, 2.0)], goals=[(5.0, 0.0)]))
    assert seed_app.s2 is not None and polar(*seed_app.s2) == pytest.approx((0.6, 2.0))


def test_goal_direction_from_the_local_centroid_and_arrival():
    """[OURS] G is the goal's bearing from the centroid of the robot and the robots it sees; the
    goal is reached (no G: maintenance on the nearest robot) within goal_arrival_m of it."""
    app = make()
    # Robot at the origin, neighbours at (0, +-0.6): the centroid is the robot itself.
    app.step(obs([(0.6, math.pi / 2), (0.6, -math.pi / 2)], goals=[(3.0, 0.0)]))
    assert app.s1_virtual and polar(*app.s1)[1] == pytest.approx(0.0)
    # Neighbours behind-left: centroid at (-0.5, 0.5); the goal at (2, 0) is seen from there.
    app.step(obs([(math.hypot(1.0, 1.0), 3 * math.pi / 4), (math.hypot(0.5, 0.5), math.pi / 4)],
                 goals=[(2.0, 0.0)]))
    cx, cy = (-1.0 + 0.5) / 3.0, (1.0 + 0.5) / 3.0
    assert app.mode == fs.MODE_MAINTENANCE
    # G = atan2(-cy, 2 - cx) = -13 deg: the (0.5, 0.5) robot, 58 deg off it, is outside A(G).
    assert app.s1_virtual
    assert polar(*app.s1)[1] == pytest.approx(math.atan2(-cy, 2.0 - cx))
    # The local centroid within goal_arrival_m of the goal: no G, nearest robot as s1.
    app.step(obs([(0.6, 0.0), (0.9, 0.5)], goals=[(0.5, 0.0)]))
    assert app.mode == fs.MODE_MAINTENANCE and not app.s1_virtual
    assert polar(*app.s1) == pytest.approx((0.6, 0.0))
    # The seed's reading (G from the robot, no arrival): the same goal gives a virtual s1.
    seed_app = make({"goal_from_centroid": False, "goal_arrival_m": 0.0})
    seed_app.step(obs([(0.6, math.pi)], goals=[(0.5, 0.0)]))
    assert seed_app.s1_virtual


def test_tracking_picks_the_goal_of_maximum_favourite_vector():
    app = make()
    app.step(obs([], goals=[(4.0, 1.0), (2.5, -1.0), (6.0, 0.0)]))
    assert app.goal_bearing == pytest.approx(-1.0)          # |f| = 1/d^2: the nearest
    app.step(obs([], goals=[]))
    assert app.goal_bearing is None


def test_lost_robot_stops_or_wanders_deterministically():
    assert make().step(obs()) == Command(0.0, 0.0)

    def wander(seed):
        app = make({"lost_behaviour": "wander"}, seed)
        return [app.step(obs(t_s=0.1 * k)) for k in range(60)]
    a, b, c = wander(1), wander(1), wander(2)
    assert a == b and a != c
    assert all(cmd.v_mps == pytest.approx(0.1) for cmd in a)
    assert len({cmd.omega_rad_s for cmd in a}) == 3         # a new arc every 2 s


def ring_with_wall(dist_m, gap=None, beams=16, max_m=2.0, body=0.18):
    """Proximity ring of a robot facing a wall at dist_m (centre to wall, perpendicular);
    gap = (y_lo, y_hi) is an opening in it. Readings from the rim."""
    out = []
    for k in range(beams):
        a = 2.0 * math.pi * k / beams
        c = math.cos(a)
        if c <= 1e-9:
            out.append(max_m)
            continue
        t = dist_m / c                                    # from the centre
        y = t * math.sin(a)
        if gap is not None and gap[0] < y < gap[1]:
            out.append(max_m)
            continue
        out.append(min(max(t - body, 0.0), max_m))
    return out


def test_partition_heads_for_the_passage_of_maximum_favourite_vector():
    app = make()
    # A wall 1.5 m ahead with an opening straight ahead: partition toward it.
    app.step(obs([], goals=[(8.0, 0.2)], prox=ring_with_wall(1.5, gap=(-0.5, 0.5))))
    assert app.mode == fs.MODE_PARTITION and app.passage == pytest.approx(0.0)
    # Opening to the left: the passage direction is the run's bisector (22.5 deg beams).
    app.step(obs([], goals=[(8.0, 0.0)], prox=ring_with_wall(1.2, gap=(0.3, 0.8))))
    assert app.mode == fs.MODE_PARTITION and app.passage == pytest.approx(math.radians(22.5))
    # A wall without any visible opening: no passage, the robot stays in maintenance.
    app.step(obs([], goals=[(8.0, 0.0)], prox=ring_with_wall(1.2)))
    assert app.mode == fs.MODE_MAINTENANCE
    # Partition off: maintenance even with an opening.
    off = make({"partition": False})
    off.step(obs([], goals=[(8.0, 0.0)], prox=ring_with_wall(1.5, gap=(-0.5, 0.5))))
    assert off.mode == fs.MODE_MAINTENANCE


def test_passage_favourite_vector_prefers_near_and_wide():
    app = make()
    k = 16
    step = 2.0 * math.pi / k

    def beam_hit(alpha, rho):
        return (alpha, rho, (0.18 + rho) * math.cos(alpha), (0.18 + rho) * math.sin(alpha))
    # Two openings: one at +45 deg between hits at 0.8 m, one at -45 deg between hits at 1.6 m.
    beams = [None] * k
    for b in range(k):
        beams[b] = beam_hit(b * step, 0.8 if b < 8 else 1.6)
    beams[2] = None                                    # +45 deg: near opening
    beams[14] = None                                   # -45 deg: far opening
    assert app._passage(beams, 0.0, 2.18) == pytest.approx(2 * step)
    # Same distance, but the far-side opening three beams wide: wider wins at equal d.
    beams = [beam_hit(b * step, 1.0) for b in range(k)]
    beams[2] = None
    for b in (13, 14, 15):
        beams[b] = None
    assert app._passage(beams, 0.0, 2.18) == pytest.approx(-2 * step)
    # Narrower than passage_min_width_m: not a passage.
    narrow = make({"passage_min_width_m": 1.0})
    beams = [beam_hit(b * step, 0.8) for b in range(k)]
    beams[0] = None
    assert narrow._passage(beams, 0.0, 2.18) is None
    # Behind the robot (outside passage_fov_rad of G): ignored.
    beams = [beam_hit(b * step, 0.8) for b in range(k)]
    beams[8] = None
    assert app._passage(beams, 0.0, 2.18) is None


def test_beam_hits_on_visible_robots_are_not_obstacles():
    app = make()
    prox = [2.0] * 16
    prox[0] = 0.6 - 2 * 0.18                              # the rim of the robot 0.6 m ahead
    app.step(obs([(0.6, 0.0)], goals=[(8.0, 0.0)], prox=prox))
    assert app.mode == fs.MODE_MAINTENANCE                   # not a geographic constraint


def lattice_points(rows, cols, d=D_U):
    return [((c + 0.5 * (r % 2)) * d, r * d * SQ3 / 2.0) for r in range(rows) for c in range(cols)]


def test_unification_only_at_the_edge_facing_another_group():
    # Group A: a 3 x 3 lattice patch; group B: the same, 1.7 m to its right (+x).
    a = lattice_points(3, 3)
    b = [(x + 2.0 + 2 * D_U, y) for x, y in a]

    def view(me, goal_bearing=None):
        nbs = [polar(x - me[0], y - me[1]) for x, y in a + b if (x, y) != me]
        goals = [] if goal_bearing is None else [(10.0, goal_bearing)]
        return obs([n for n in nbs if n[0] <= 3.0], goals=goals)
    edge = a[5]                                           # right edge, middle row, faces B
    app = make()
    app.step(view(edge))
    assert app.mode == fs.MODE_UNIFICATION
    nearest_b = min(b, key=lambda q: math.hypot(q[0] - edge[0], q[1] - edge[1]))
    assert app.s1 == pytest.approx((nearest_b[0] - edge[0], nearest_b[1] - edge[1]))
    # s2 is p_rn or p_ln: one of its own first-ring neighbours.
    assert polar(*app.s2)[0] == pytest.approx(D_U)
    # The robot on the far side, whose view of B is behind its own group: maintenance.
    app.step(view(a[3]))
    assert app.mode == fs.MODE_MAINTENANCE
    # Unification off: maintenance.
    off = make({"unification": False})
    off.step(view(edge))
    assert off.mode == fs.MODE_MAINTENANCE


# -------------------------------------------------------------------- anonymity and ordering
def test_commands_do_not_depend_on_neighbour_order():
    rng = random.Random(3)
    for _ in range(50):
        nbs = [(rng.uniform(0.4, 3.0), rng.uniform(-math.pi, math.pi))
               for _ in range(rng.randint(0, 12))]
        goals = ([(rng.uniform(0.5, 8.0), rng.uniform(-math.pi, math.pi))]
                 if rng.random() < 0.7 else [])
        prox = (ring_with_wall(rng.uniform(0.5, 2.0), gap=(-0.4, 0.4))
                if rng.random() < 0.5 else None)
        shuffled = nbs[:]
        rng.shuffle(shuffled)
        a, b = make(), make()
        for _ in range(3):
            assert a.step(obs(nbs, goals, prox)) == b.step(obs(shuffled, goals, prox))


def test_swarm_trajectory_identical_with_shuffled_neighbour_lists():
    """Every robot's neighbour list shuffled every tick (from tick 1; the apps' step wrapped):
    nothing may change. 10 robots before the fish-partition wall, 25 s."""
    def shuffle(tick, sim, apps):
        if tick == 0:
            rng = random.Random(11)
            for a in apps:
                def step(obs, step=a.step):
                    nbs = list(obs.neighbours)
                    rng.shuffle(nbs)
                    obs.neighbours = nbs
                    return step(obs)
                a.step = step
    overrides = ("run.robots=10", "start.area=[2.0, -1.5, 5.0, 1.5]", "run.duration_s=25")
    modes: set = set()
    plain, _, _ = school("fish-partition", *overrides, observe=modes_into(modes))
    shuffled, _, _ = school("fish-partition", *overrides, observe=shuffle)
    assert np.array_equal(plain.poses, shuffled.poses)
    assert {fs.MODE_MAINTENANCE, fs.MODE_PARTITION} <= modes      # the run exercised both


# --------------------------------------------------------------------------- swarm behaviour
def test_maintenance_flocks_to_the_goal_in_a_lattice():
    """S4-A (fish-maintenance, 15 robots from a random start in 3 x 3 m, 80 s). Measured in
    process, seeds 1 / 2: final lattice quality 0.889 / 0.897, one group (for good from 37.6 /
    57.3 s), the centroid within 1 m of the goal at 54.7 / 53.4 s, closest pair 0.403 / 0.405 m,
    no collision. The run stops once all of it has held for 2 s (seed 2: at 66.2 s)."""
    def done(xy):
        return (np.hypot(*(xy.mean(axis=0) - (12.0, 1.5))) < 1.0 and (mt.lattice_quality(xy, D_U) or 0.0) >= 0.8
                and mt.groups(xy, 1.5 * D_U) == 1)
    r, m, groups = school("fish-maintenance", "run.robots=15", "start.area=[0.0, 0.0, 3.0, 3.0]", "run.seed=2",
                          "run.duration_s=80", stop=holds(done, 2.0))
    assert m["lattice_quality_final"] >= 0.8
    assert m["groups_final"] == 1 and m["one_group_at_s"] is not None
    assert m["collisions"] == 0
    assert m["goal_reached_time_s"] is not None and m["goal_reached_time_s"] < 60.0
    assert m["min_pair_distance_m"] > 2 * 0.18


def test_partition_splits_through_passageways_and_rejoins():
    """S4-B (fish-partition): three 1 m passageways 1.5 m apart; the school splits while passing
    and is one group again after. Measured in process (seed 1): all through at 43.6 s, up to 6
    groups while passing, one group for good from 44.9 s, all three passageways used, no
    collision. The run stops once the school is through and one group for 2 s."""
    hold = [0]

    def through_and_one(tick, sim, apps):
        xy = sim.poses[:, :2]
        hold[0] = hold[0] + 1 if (xy[:, 0] > 6.4).all() and mt.groups(xy, 1.5 * D_U) == 1 else 0
        return hold[0] >= 20
    modes: set = set()
    r, m, groups = school("fish-partition", "run.duration_s=80", stop=through_and_one, observe=modes_into(modes))
    t_all = m["finish_time_s"]
    assert t_all is not None and r.stopped
    passing = (r.t > 15.0) & (r.t <= t_all)
    assert groups[passing].max() > 1
    assert groups[-1] == 1
    assert m["collisions"] == 0
    assert fs.MODE_PARTITION in modes
    # Robots crossed through more than one passageway.
    crossing = [r.poses[np.flatnonzero(r.poses[:, i, 0] > 6.1)[0], i, 1] for i in range(15)]
    used = {int(np.argmin([abs(y - c) for c in (-1.5, 0.0, 1.5)])) for y in crossing}
    assert len(used) >= 2


def lattice_patches() -> str:
    """start.poses: two 7-robot triangle-lattice patches (rows of 3 along y, d_u apart), the
    second 2.2 m beyond the first."""
    a = [[round(row * D_U * SQ3 / 2, 4), round((col + 0.5 * (row % 2)) * D_U, 4), 0.0]
         for row, col in (divmod(k, 3) for k in range(7))]
    top = max(p[1] for p in a)
    return f"start.poses={a + [[x, y + top + 2.2, th] for x, y, th in a]}"


def test_unification_merges_two_groups():
    """S4-C (fish-unification's law, 14 robots): two lattice patches 2.2 m apart, no goal in
    sight, 30 s. With unification they merge into one group (measured in process: one group
    for good from 4.7 s); without it each patch is a stable lattice and they stay apart."""
    common = ("run.robots=14", lattice_patches(), "world.arena=[-6.0, -6.0, 14.0, 10.0]")
    on, m_on, g_on = school("fish-unification", *common)
    off, m_off, g_off = school("fish-unification", *common, "app.params.unification=false")
    assert g_on[0] == 2 and g_off[0] == 2
    assert (g_on[-50:] == 1).all()                       # merged and held for the last 5 s
    assert m_on["one_group_at_s"] is not None and m_on["one_group_at_s"] < 25.0
    assert (g_off == 2).all() and m_off["one_group_at_s"] is None
    assert m_on["collisions"] == 0


def s4d_through(seed: int, partition: bool, t_max_s: float = 150.0) -> tuple[float | None, int]:
    """fish-passage (S4-D: one 1 m passageway 2 m off the goal line, a 64-beam ring reaching
    3 m): the whole-school-through time (None: not within t_max_s) and the collisions."""
    r, m, _ = school("fish-passage", f"run.seed={seed}", f"run.duration_s={t_max_s}",
                     f"app.params.partition={'true' if partition else 'false'}",
                     stop=lambda tick, sim, apps: bool((sim.poses[:, 0] > 6.4).all()))
    return m["finish_time_s"], m["collisions"]


@functools.cache
def s4d_times(seed: int) -> tuple[float | None, float | None, int]:
    """(through with partition, without (run only as long as the school took with it: None
    means not through by then), collisions of both runs)."""
    t_on, c_on = s4d_through(seed, True)
    t_off, c_off = s4d_through(seed, False, t_on if t_on is not None else 150.0)
    return t_on, t_off, c_on + c_off


@pytest.mark.slow
def test_passage_with_and_without_partition():
    """With partition the whole school is through (measured in process, seeds 1 / 3: at 86.7 /
    74.8 s, the first robot at 30.7 / 28.5 s); without it the school jams on the wall around the
    goal line (neither seed through within 150 s). No collision."""
    t_on, t_off, collisions = s4d_times(1)
    print(f"\nS4-D seed 1: all through with partition {t_on} s, without {t_off} s")
    assert t_on is not None and t_on < 100.0
    assert collisions == 0


@pytest.mark.slow
@pytest.mark.parametrize("seed", [1, 3])
def test_partition_is_faster_through_a_passage(seed):
    """The seed's S4-D: partition is faster through a passage the goal does not point at."""
    t_on, t_off, _ = s4d_times(seed)
    assert t_on is not None
    assert t_off is None or t_on < t_off


def test_tracking_a_moving_goal():
    """fish-tracking: a beacon moving at 0.1 m/s, 12 robots, 80 s: the school follows in one group
    with the goal inside it (G is taken from each robot's local centroid, so the school centres
    on the goal). Measured in process (seed 1), after 50 s: nearest robot to the goal at most
    0.369 m, centroid at most 0.526 m from it, one group all the time, no collision."""
    r, m, groups = school("fish-tracking")
    late = r.t > 50.0
    goal_now = np.column_stack([6.0 + 0.1 * r.t[late], np.zeros(late.sum())])
    xy = r.poses[late, :, :2]
    nearest = np.hypot(*(xy - goal_now[:, None, :]).transpose(2, 0, 1)).min(axis=1)
    centroid = np.hypot(*(xy.mean(axis=1) - goal_now).T)
    assert nearest.max() < 0.6
    assert centroid.max() < 1.0
    # One group: the moving school may shed a robot for a moment now and then (groups max 2
    # after 50 s in 3/8 seeds on the kinematic harness), so at least 90 % of the time.
    one = float((groups[late] == 1).mean())
    print(f"\ntracking seed 1: one group {one:.0%} of the time after 50 s")
    assert one >= 0.9 and groups[-1] == 1
    assert m["collisions"] == 0


def test_tracking_two_goals_divides_the_school():
    """fish-two-goals (15 robots, goals at (10, +-3.5) m, 70 s). Measured in process (seed 1): a
    robot 0.054 / 0.249 m from each goal, 9 / 6 robots within 2 m, two groups, no collision.
    The run stops once that has held for 3 s (at 53.6 s)."""
    goals = [(10.0, 3.5), (10.0, -3.5)]

    def divided(xy):
        d = [np.hypot(*(xy - np.array(g)).T) for g in goals]
        return all(x.min() < 0.3 and (x < 2.0).sum() >= 4 for x in d) and mt.groups(xy, 1.5 * D_U) >= 2
    r, m, groups = school("fish-two-goals", stop=holds(divided, 3.0))
    fin = r.poses[-1, :, :2]
    for g in goals:
        d = np.hypot(*(fin - np.array(g)).T)
        assert d.min() < 0.3                              # a robot at each goal
        assert (d < 2.0).sum() >= 4                       # and a group around it
    assert groups[-1] >= 2
    assert m["collisions"] == 0


def test_motor_constants_default_to_the_robots_geometry():
    """motor_lag_s and brake_mps2 describe the robot: unset, they come from its Geometry (the
    firmware's configuration), so a scenario's [robot] motor values reach the governor."""
    geo = Geometry(wheel_radius_m=0.05, motor_time_constant_s=0.1, max_wheel_accel_rad_s2=10.0)
    app = FishSchool(0, 1, {}, geo, random.Random(0))
    assert app.cfg["motor_lag_s"] == 0.1 and app.cfg["brake_mps2"] == pytest.approx(0.5)
    app = FishSchool(0, 1, {"motor_lag_s": 0.02}, geo, random.Random(0))
    assert app.cfg["motor_lag_s"] == 0.02 and app.cfg["brake_mps2"] == pytest.approx(0.5)
    assert FishSchool(0, 1, {}, Geometry(), random.Random(0)).cfg["brake_mps2"] == FishSchool.DEFAULTS["brake_mps2"]

"""observer-lf (seed 003): unit tests of the law on fixed inputs, and the observer-leader scenario
in process (tools.inprocess.run_swarm: hostsim's motors, bodies, sensing, localisation noise and
radio, the firmware runtime)."""
from __future__ import annotations

import math
import random
import struct

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from firmware_py.app import APPS, Geometry, Neighbour, Observation
from firmware_py.apps.observer_lf import ObserverLf, apf_coefficient, omega_factor

from tools.inprocess import run_swarm

from synthetic import still

GEO = Geometry()
CHAIN = {"graph_edges": [[1, 2], [1, 3], [2, 4]], "pinned": [1]}     # only 1 hears the leader


def wrap(a: float) -> float:
    return math.remainder(a, 2.0 * math.pi)


def make(n, params):
    return [ObserverLf(i, n, dict(params), GEO, random.Random(3000 + i)) for i in range(n)]


def start_poses(apps, jitter=True):
    offs = apps[0].offsets
    return [[o[0] - 0.3 * (i > 0 and jitter), o[1] + 0.2 * (i % 2 and jitter), 0.0]
            for i, o in enumerate(offs)]



def errors(tick, sim, apps, rows):
    """An observer: per tick, the largest |(x^, y^) - (x_L, y_L)| over the followers with a valid
    estimate (NaN if none) and the mean over followers of |p_i - (p_L + delta_i)| (world-frame
    offsets), on the poses the robots sensed."""
    p = sim.poses
    lx, ly = p[0, :2]
    est = [math.hypot(a.est[0] - lx, a.est[1] - ly) for a in apps[1:] if a.valid]
    offs = apps[0].offsets
    form = np.mean([math.hypot(p[i, 0] - lx - offs[i][0], p[i, 1] - ly - offs[i][1]) for i in range(1, len(p))])
    rows.append((max(est) if est else math.nan, float(form)))


# ---------------------------------------------------------------------------- units
def test_registered_and_validated():
    assert APPS["observer-lf"] is ObserverLf
    with pytest.raises(ValueError, match="did you mean 'ctrl_k1'"):
        ObserverLf(1, 3, {"ctrl_k11": 1.0}, GEO, random.Random(0))
    with pytest.raises(ValueError):
        ObserverLf(1, 3, {"omega_form": "cos"}, GEO, random.Random(0))


def test_apf_gradient_is_the_derivative_of_eq20():
    r, big_r, vs = 0.4, 0.9, 0.01

    def v_pot(px, py):
        d2 = px * px + py * py
        return vs * min(0.0, (d2 - big_r ** 2) / (d2 - r * r)) ** 2

    for px, py in [(0.5, 0.1), (0.3, -0.5), (-0.7, 0.2), (0.85, 0.0)]:
        d = math.hypot(px, py)
        g = apf_coefficient(d, r, big_r)
        h = 1e-6
        num = ((v_pot(px + h, py) - v_pot(px - h, py)) / (2 * h),
               (v_pot(px, py + h) - v_pot(px, py - h)) / (2 * h))
        assert vs * g * px == pytest.approx(num[0], rel=1e-4, abs=1e-9)
        assert vs * g * py == pytest.approx(num[1], rel=1e-4, abs=1e-9)
        assert g < 0.0                                   # the push points away from the object
    assert apf_coefficient(0.9, r, big_r) == 0.0 and apf_coefficient(1.5, r, big_r) == 0.0
    assert apf_coefficient(0.2, r, big_r) == apf_coefficient(0.4, r, big_r) < 0.0   # inside r: kept


def test_omega_factor():
    for form in ("tanh", "sin"):
        assert omega_factor(0.0, form) == 1.0
        assert omega_factor(1e-8, form) == 1.0
        assert 0.0 < omega_factor(2.0, form) < 1.0
    assert omega_factor(1.0, "tanh") == pytest.approx(math.tanh(1.0))
    assert omega_factor(1.0, "sin") == pytest.approx(math.sin(1.0))


def test_controller_eq29_30_on_fixed_errors():
    f = ObserverLf(1, 2, {"offsets": [[0, 0], [0, 0]], "track_error_max_m": 10.0}, GEO, random.Random(0))
    f.est = (0.4, 0.3, 0.2, 0.2, 0.1)                    # leader estimate
    f.valid = True
    v, w = f._control((0.0, 0.0, 0.0), [], [], 0.1)      # follower at the origin, heading +x
    x_e, y_e, th_e = f.error
    assert (x_e, y_e, th_e) == pytest.approx((0.4, 0.3, 0.2))
    assert v == pytest.approx(0.2 * math.cos(0.2) + 0.5 * 0.4)                    # eq. 29
    assert w == pytest.approx(0.1 + 0.5 * 0.2 + 0.2 * 0.3 * math.tanh(0.2) / 0.2)  # eq. 30
    v2, w2 = f._control((0.0, 0.0, 0.5), [], [], 0.1)    # same, heading 0.5: eq. 28 rotation
    x_e, y_e, th_e = f.error
    assert x_e == pytest.approx(math.cos(0.5) * 0.4 + math.sin(0.5) * 0.3)
    assert y_e == pytest.approx(-math.sin(0.5) * 0.4 + math.cos(0.5) * 0.3)
    assert th_e == pytest.approx(-0.3)


def test_dynamic_gain_grows_when_driven_toward_an_object():
    def gain_after(target_x):
        f = ObserverLf(1, 3, {"offsets": [[0, 0], [0, 0], [5, 5]], "track_error_max_m": 10.0},
                       GEO, random.Random(0))
        f.est = (target_x, 0.0, 0.0, 0.0, 0.0)
        f.valid = True
        robots = [(2, 0.6, 0.0, 0.6)]                     # robot 2 ahead, inside R = 0.9
        for _ in range(5):
            f._control((0.0, 0.0, 0.0), robots, [], 0.1)
        return f.gains[2]
    g0 = ObserverLf.DEFAULTS["apf_gain"]
    assert gain_after(2.0) > g0                          # target beyond the robot: more push-back
    assert gain_after(-2.0) < g0                         # target behind: less
    f = ObserverLf(1, 3, {"dynamic_gain": False}, GEO, random.Random(0))
    f.est, f.valid = (2.0, 0.0, 0.0, 0.0, 0.0), True
    f._control((0.0, 0.0, 0.0), [(2, 0.6, 0.0, 0.6)], [], 0.1)
    assert f.gains[2] == g0                              # static gain


def test_obstacle_clusters_one_object_per_wall():
    f = ObserverLf(1, 2, {}, GEO, random.Random(0))
    k = 36
    ring = [3.0] * k
    for b in range(-4, 5):                               # a wall 0.5 m ahead: 9 beams, one object
        a = 2 * math.pi * b / k
        ring[b % k] = 0.5 / math.cos(a) - 0.18 if abs(a) < 1.2 else 3.0
    ring[18] = 0.3                                       # and a post behind
    obs = Observation(proximity_m=ring, proximity_max_m=3.0)
    pts = f._obstacles(obs, (0.0, 0.0, 0.0), [])
    assert len(pts) == 2
    assert sorted(round(p[0], 2) for p in pts) == [-0.48, 0.5]


# ---------------------------------------------------------------------------- observers
@pytest.mark.parametrize("init", ["own", "first"])
def test_observer_converges_for_a_static_leader(init):
    """A leader standing still (heading 0.7 rad), 4 followers on a tree graph, one pinned,
    localisation noise 1 cm / 0.01 rad (observer-leader without waypoints or obstacles, 20 s);
    estimates start at the followers' own poses ("own") and must reach the leader's state.
    Measured: position error at most 0.0038 m, heading 0.0031 rad, velocities 0; the followers'
    along-track and heading errors at most 0.0124 m and 0.0086 rad."""
    last = {}

    def observe(tick, sim, apps):
        last["pose"] = sim.poses[0].copy()
    r = run_swarm("observer-leader", overrides=[
        "app.params.waypoints=[]", "world.obstacles=[]", "run.duration_s=20", f"app.params.observer_init={init}",
        "start.poses=[[0.0, 0.0, 0.7], [-1.166, 0.7, 0.0], [-1.166, -0.5, 0.0], [-2.0321, 1.2, 0.0], [-2.0321, -1.0, 0.0]]"],
        observe=observe)
    apps = r.apps
    lx, ly, lth = last["pose"]
    for a in apps[1:]:
        assert a.valid
        assert math.hypot(a.est[0] - lx, a.est[1] - ly) < 0.01
        assert abs(wrap(a.est[2] - lth)) < 0.01
        assert abs(a.est[3]) < 0.01 and abs(a.est[4]) < 0.01
    assert apps[1].pinned and not any(a.pinned for a in apps[2:])
    # Eqs. 29-30 correct a lateral error only through v^_L y_E: a standing leader leaves it,
    # the followers just align with the leader and close the error along their heading.
    for a in apps[1:]:
        assert abs(a.error[0]) < 0.02 and abs(a.error[2]) < 0.02
    assert max(abs(a.error[1]) for a in apps[1:]) > 0.05                # (the lateral error is left)
    assert r.sim.collisions.total == 0


def test_unpinned_follower_without_neighbours_waits():
    """3 robots, no radio at all (every message lost): nobody has an estimate, nobody moves."""
    r = run_swarm("observer-leader", overrides=[
        "run.robots=3", "app.params.graph_edges=[[1, 2]]", "app.params.pinned=[1]", "faults.radio.loss=1.0",
        "app.params.waypoints=[]", "world.obstacles=[]", "run.duration_s=2",
        "start.poses=[[0.0, 0.0, 0.0], [-1.166, 0.7, 0.0], [-1.166, -0.5, 0.0]]",
        "formation.points=[[0, 0], [-0.866, 0.5], [-0.866, -0.5]]"])
    assert not r.apps[1].valid and not r.apps[2].valid
    assert r.metrics()[0]["messages"]["delivered"] == 0
    assert np.allclose(r.poses[-1], r.poses[0])


# ---------------------------------------------------------------------------- radio
def test_payload_layout():
    apps = make(3, {})
    poses = start_poses(apps)
    _, cmds = still(apps, poses, 1)
    assert {len(c.radio) for c in cmds} == {20}
    tag, flags, x, y, th, v, w, t_ms = struct.unpack("<BBffhhhI", cmds[0].radio)
    assert tag == 0x4F and flags & 1 and x == pytest.approx(poses[0][0], abs=1e-6)


MALFORMED = [
    (0, b""), (0, b"\x4f" * 19), (0, b"\x4f" * 21), (0, struct.pack("<BBffhhhI", 0x50, 3, 0, 0, 0, 0, 0, 0)),
    (0, struct.pack("<BBffhhhI", 0x4F, 3, float("nan"), 0, 0, 0, 0, 0)),
    (0, struct.pack("<BBffhhhI", 0x4F, 3, float("inf"), 0, 0, 0, 0, 0)),
    (0, struct.pack("<BBffhhhI", 0x4F, 2, 1.0, 0, 0, 0, 0, 0)),          # "leader" without the flag
    (2, struct.pack("<BBffhhhI", 0x4F, 3, 1.0, 0, 0, 0, 0, 0)),          # a follower claiming it
    (2, struct.pack("<BBffhhhI", 0x4F, 0xFF, 1.0, 0, 0, 0, 0, 0)),
    (9, struct.pack("<BBffhhhI", 0x4F, 2, 1.0, 0, 0, 0, 0, 0)), ("x", b""), (None, None), 7, (0,),
    (0, "a string"), (0, [1, 2]),
]


def test_malformed_payloads_are_ignored():
    apps = make(3, {})
    obs, _ = still(apps, start_poses(apps), 1)
    f = apps[1]
    before = (list(f._rx_t), list(f._rx))
    obs = obs[1]
    obs.radio = list(MALFORMED)
    f.step(obs)
    assert (f._rx_t, f._rx) == before


@settings(max_examples=200, deadline=None)
@given(items=st.lists(st.tuples(st.integers(-2, 4), st.binary(max_size=24)), max_size=6))
def test_random_payloads_never_crash(items):
    f = ObserverLf(1, 3, {}, GEO, random.Random(0))
    obs = Observation(tick=1, t_s=0.1, dt_s=0.1, neighbours=[Neighbour(0, 1.0, 0.3)],
                      proximity_m=[3.0] * 36, proximity_max_m=3.0, radio=items)
    obs.pose = (0.0, 0.0, 0.0)
    cmd = f.step(obs)
    assert math.isfinite(cmd.v_mps) and math.isfinite(cmd.omega_rad_s)


# ---------------------------------------------------------------------------- scenario
def observer_run(*overrides):
    """observer-leader in process: the run, the estimation error and formation error series
    (see ``errors``), the rim-to-obstacle gap series."""
    rows = []
    r = run_swarm("observer-leader", overrides=list(overrides), observe=lambda *a: errors(*a, rows))
    return r, np.array([x[0] for x in rows]), np.array([x[1] for x in rows]), r.obstacle_gap()


@pytest.mark.slow
def test_observer_leader_static_vs_dynamic_gain():
    """Leader + 4 followers on a tree graph (only follower 1 pinned) around a 8 x 5 m loop at
    0.3 m/s, two obstacles across two followers' paths (80 s). Measured in process, dynamic /
    static gain: no collision, closest obstacle gap 0.144 / 0.168 m, closest pair 0.599 / 0.624 m,
    formation error mean 0.178 / 0.181 m, on the third leg 0.061 m, estimation error after 10 s
    mean 0.051 m, final 0.032 m (the kinematic harness: 0.016 m: here the leader's localisation
    is noisy and the wheels lag)."""
    for name, dyn in (("dynamic", "true"), ("static", "false")):
        r, est, form, gap = observer_run(f"app.params.dynamic_gain={dyn}")
        pair = r.min_pair_m().min()
        print(f"\nobserver-leader, {name} gain: collisions {r.sim.collisions.total}, min obstacle gap "
              f"{gap.min():.3f} m, min pair {pair:.3f} m, formation error mean {form.mean():.3f} max "
              f"{form.max():.3f} third leg {form[550:680].mean():.3f} m, estimation error mean "
              f"{np.nanmean(est[100:]):.3f} final {est[-1]:.4f} m")
        assert r.sim.collisions.total == 0 and gap.min() > 0.0 and pair > 0.4
        assert est[-1] < 0.05                            # on the last straight: converged
        assert np.nanmean(est[100:]) < 0.1               # corners cost a few cm
        assert form[550:680].mean() < 0.1                # in formation again on the third leg


def test_observer_leader_impaired_radio():
    """Radio payloads two ticks old (faults.radio.delay_ms = 200: the radio alone hands them
    over at the next tick) and 20 % lost. Measured: estimation error after 10 s mean 0.097 m
    (0.051 unimpaired; the former kinematic harness 0.094 m), final 0.095 m, no collision."""
    r, est, form, gap = observer_run("faults.radio.delay_ms=200", "faults.radio.loss=0.2", "run.seed=5")
    m, _ = r.metrics()
    print(f"\nobserver-leader, radio two ticks old and 20 % loss: estimation error mean "
          f"{np.nanmean(est[100:]):.3f} m, collisions {m['collisions']}, radio {m['messages']}")
    assert m["messages"]["dropped"] > 0.1 * m["messages"]["sent"]          # the impairment was there
    assert m["collisions"] == 0 and np.nanmean(est[100:]) < 0.15
    assert m["estimation_error_final"] < 0.15           # the launcher's figure agrees

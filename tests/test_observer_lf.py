"""observer-lf (seed 003): unit tests and the observer-leader scenario in tests/lf_harness.py."""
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

from lf_harness import Sim, World, rng_for, wrap

GEO = Geometry()
CHAIN = {"graph_edges": [[1, 2], [1, 3], [2, 4]], "pinned": [1]}     # only 1 hears the leader
LOOP = [[0, 0], [8, 0], [8, 5], [0, 5]]
OBSTACLES = [(4.0, 1.35, 0.3), (6.0, -0.85, 0.25)]                  # across followers' paths


def make(n, params):
    return [ObserverLf(i, n, dict(params), GEO, rng_for(3, i)) for i in range(n)]


def start_poses(apps, jitter=True):
    offs = apps[0].offsets
    return [[o[0] - 0.3 * (i > 0 and jitter), o[1] + 0.2 * (i % 2 and jitter), 0.0]
            for i, o in enumerate(offs)]


def est_error(sim) -> float:
    """Largest |(x^, y^) - (x_L, y_L)| over the followers with a valid estimate."""
    lx, ly = sim.pose[0, :2]
    errs = [math.hypot(a.est[0] - lx, a.est[1] - ly) for a in sim.apps[1:] if a.valid]
    return max(errs) if errs else math.nan


def formation_error(sim) -> float:
    """Mean over followers of |p_i - (p_L + delta_i)| (world-frame offsets)."""
    p = sim.pose
    offs = sim.apps[0].offsets
    return float(np.mean([math.hypot(p[i, 0] - p[0, 0] - offs[i][0], p[i, 1] - p[0, 1] - offs[i][1])
                          for i in range(1, len(p))]))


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
    """A leader standing still, 4 followers on a tree graph, one pinned; estimates start at
    the followers' own poses ("own") and must reach the leader's state."""
    prm = dict(CHAIN, observer_init=init)
    apps = make(5, prm)
    poses = start_poses(apps)
    poses[0][2] = 0.7
    sim = Sim(apps, poses, World())
    sim.run(20.0)
    lx, ly, lth = sim.pose[0]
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


def test_unpinned_follower_without_neighbours_waits():
    apps = make(3, {"graph_edges": [[1, 2]], "pinned": [1]})
    sim = Sim(apps, start_poses(apps), World(), radio_range_m=0.0)    # no radio at all
    sim.run(2.0)
    assert not apps[1].valid and not apps[2].valid
    assert np.allclose(sim.pose, np.array(start_poses(apps)))


# ---------------------------------------------------------------------------- radio
def test_payload_layout():
    apps = make(3, {})
    sim = Sim(apps, start_poses(apps), World())
    sim.step()
    assert set(sim.radio_sizes) == {20}
    tag, flags, x, y, th, v, w, t_ms = struct.unpack("<BBffhhhI", apps[0].step(sim._obs[0]).radio)
    assert tag == 0x4F and flags & 1 and x == pytest.approx(sim.pose[0, 0], abs=1e-6)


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
    sim = Sim(apps, start_poses(apps), World())
    sim.step()
    f = apps[1]
    before = (list(f._rx_t), list(f._rx))
    obs = sim._obs[1]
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
def observer_run(params, obstacles=OBSTACLES, t_s=80.0, **kw):
    prm = dict(CHAIN, waypoints=LOOP, loop=True)
    prm.update(params)
    apps = make(5, prm)
    sim = Sim(apps, start_poses(apps), World(circles=list(obstacles)), **kw)
    tr = sim.run(t_s, lambda s: {"est": est_error(s), "form": formation_error(s),
                                 "gap": s.min_obstacle_gap()})
    return sim, tr


@pytest.mark.slow
def test_observer_leader_static_vs_dynamic_gain():
    """Leader + 4 followers on a tree graph (only follower 1 pinned) around a 8 x 5 m loop
    at 0.3 m/s, two obstacles across two followers' paths."""
    out = {}
    for name, dyn in (("dynamic", True), ("static", False)):
        sim, tr = observer_run({"dynamic_gain": dyn}, motors=True)
        est, form, gap = tr.col("est"), tr.col("form"), tr.col("gap")
        out[name] = (sim.collisions, gap.min(), min(tr.min_pair_m), form.mean(), form.max(),
                     np.nanmean(est[100:]), est[-1])
        print(f"\nobserver-leader, {name} gain: collisions {sim.collisions}, min obstacle gap "
              f"{gap.min():.3f} m, min pair {min(tr.min_pair_m):.3f} m, formation error mean "
              f"{form.mean():.3f} max {form.max():.3f} third leg {form[550:680].mean():.3f} m, "
              f"estimation error mean {np.nanmean(est[100:]):.3f} final {est[-1]:.4f} m")
        assert sim.collisions == 0 and gap.min() > 0.0 and min(tr.min_pair_m) > 0.4
        assert est[-1] < 0.05                            # on the last straight: converged
        assert np.nanmean(est[100:]) < 0.1               # corners cost a few cm
        assert form[550:680].mean() < 0.1                # in formation again on the third leg
    assert out["dynamic"][0] == out["static"][0] == 0


def test_observer_leader_impaired_radio():
    sim, tr = observer_run({}, radio_delay_ticks=2, radio_loss=0.2, seed=5)
    est = tr.col("est")
    print(f"\nobserver-leader, radio delay 2 ticks and 20 % loss: estimation error mean "
          f"{np.nanmean(est[100:]):.3f} m, collisions {sim.collisions}")
    assert sim.collisions == 0 and np.nanmean(est[100:]) < 0.15

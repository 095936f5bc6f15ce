"""lft (seed 001): unit tests of the law on fixed inputs, and the S1 scenarios in process
(tools.inprocess.run_swarm: hostsim's motors, bodies, sensing and radio, the firmware runtime)."""
from __future__ import annotations

import math
import random
import struct

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from firmware_py.app import APPS, Command, Geometry, Neighbour, Observation
from firmware_py.apps.lft import Lft, arc_contact, lft_lateral, lft_longitudinal
from tools import metrics as mt
from tools.inprocess import run_swarm

from synthetic import still
from tools.results import SLOT_SERIES

GEO = Geometry()
TRIANGLE = [[0.0, 0.0, 0.0], [-0.866, 0.5, 0.0], [-0.866, -0.5, 0.0]]   # heading +x


def wrap(a: float) -> float:
    return math.remainder(a, 2.0 * math.pi)


def make(n=3, params=None):
    return [Lft(i, n, dict(params or {}), GEO, random.Random(7000 + i)) for i in range(n)]



# ---------------------------------------------------------------------------- contract
def test_registered_and_validated():
    assert APPS["lft"] is Lft
    with pytest.raises(ValueError, match="did you mean 'gain_u'"):
        Lft(1, 3, {"gain_uu": 1.0}, GEO, random.Random(0))
    with pytest.raises(ValueError):
        Lft(1, 3, {"gain_u": "fast"}, GEO, random.Random(0))
    with pytest.raises(ValueError):
        Lft(3, 3, {}, GEO, random.Random(0))


def test_bias_functions_at_eta_0_and_1():
    k1, k2 = 10.0, 0.5
    assert lft_lateral(0.5, 0.0, k1, k2) == pytest.approx(0.5, abs=1e-12)
    assert lft_lateral(0.5, 1.0, k1, k2) == pytest.approx(0.0, abs=1e-12)
    assert lft_lateral(-0.5, 0.0, k1, k2) == pytest.approx(-0.5, abs=1e-12)
    # The seed's raw sigmoid leaves 0.67 % of the offset at both ends.
    assert lft_lateral(0.5, 0.0, k1, k2, normalise=False) == pytest.approx(0.5 * (1 - 1 / (1 + math.exp(5))))
    assert lft_lateral(0.5, 1.0, k1, k2, normalise=False) == pytest.approx(0.5 / (1 + math.exp(5)))
    assert lft_longitudinal(-0.866, -1.6, 0.0) == pytest.approx(-0.866)
    assert lft_longitudinal(-0.866, -1.6, 1.0) == pytest.approx(-1.6)
    etas = np.linspace(0, 1, 51)
    lat = [lft_lateral(0.5, e, k1, k2) for e in etas]
    assert all(a >= b for a, b in zip(lat, lat[1:]))                 # monotone toward the column
    app = make()[2]
    assert app.slot_target(2, 0.0) == pytest.approx((-0.866, -0.5), abs=1e-3)
    assert app.slot_target(2, 1.0) == pytest.approx((-1.6, 0.0), abs=1e-9)


def test_remark1_checked():
    app = make()[1]
    assert app.min_slot_separation >= 0.45                            # eq. 9 for the triangle
    with pytest.raises(ValueError, match="eq. 9"):
        Lft(1, 3, {"column_spacing_m": 0.3}, GEO, random.Random(0))


# ---------------------------------------------------------------------------- 1. headings
def test_relative_heading_from_exchanged_bearings():
    """phi_L - phi_i from alpha_ij - alpha_ji + pi while moving: lft-figure-eight, the followers
    starting 0.33 and -0.37 rad off the leader, against the headings they sensed that tick.
    Measured on hostsim (15 s): after the first second at most 0.017 rad, median 0.004 rad; the
    first ticks (the leader starting to turn) 0.057 rad. (The kinematic harness, ideal wheels
    and sensing on the tick's snapshot, had 2e-3.)"""
    errs = []

    def observe(tick, sim, apps):
        for i in (1, 2):
            if tick >= 2 and apps[i].psi is not None:
                errs.append((tick, abs(wrap(sim.poses[0, 2] - sim.poses[i, 2] - apps[i].psi))))
    run_swarm("lft-figure-eight", overrides=["run.duration_s=15",
                                             "start.poses=[[0, 0, 1.5708], [-0.5, -0.866, 1.9], [0.5, -0.866, 1.2]]"],
              observe=observe)
    late = [e for k, e in errs if k >= 10]
    print(f"\nrelative heading error: max {max(e for _, e in errs):.4f} rad, after 1 s max {max(late):.4f}, "
          f"median {np.median(late):.4f} rad")
    assert len(errs) > 250                                             # both followers, every tick
    assert max(late) < 0.03 and np.median(late) < 0.01
    assert max(e for _, e in errs) < 0.1


def test_heading_alignment_sign():
    for psi in (0.4, -0.4):
        # Leader turned by psi relative to the follower; the follower sits exactly on its slot.
        c, s = math.cos(psi), math.sin(psi)
        p1, p2 = [(c * a - s * b, s * a + c * b) for a, b in ((-0.866, 0.5), (-0.866, -0.5))]
        poses = [[0, 0, psi], [p1[0], p1[1], 0.0], [p2[0], p2[1], 0.0]]
        apps = make()
        still(apps, poses, 2, pose_ids=(0,))     # tick 0: bearings out, tick 1: psi (nobody moved)
        f = apps[1]
        assert f.psi == pytest.approx(psi, abs=1e-3)
        # Only the kappa l (e(psi) - e_x) term is left: P's target is l ahead along the leader.
        assert math.hypot(*f.u) < 0.1
        assert math.copysign(1.0, f.ref[1]) == math.copysign(1.0, psi)
        assert abs(f.ref[1]) > 0.5 * 0.8 * abs(psi)                   # ~ K_phi * psi


def test_formation_pulls_toward_the_slot():
    """Eq. 3: a follower displaced from its slot gets a reference velocity toward it."""
    for dx, dy in [(-0.4, 0.0), (0.0, 0.3), (0.3, -0.2), (-0.2, -0.3)]:
        poses = [list(p) for p in TRIANGLE]
        poses[1][0] += dx
        poses[1][1] += dy
        apps = make()
        still(apps, poses, 2, pose_ids=(0,))
        ux, uy = apps[1].u                                             # body frame = world here
        assert ux * -dx + uy * -dy > 0.9 * math.hypot(ux, uy) * math.hypot(dx, dy)


def test_followers_never_read_the_pose():
    class NoPose(Observation):
        __slots__ = ()

        @property
        def pose(self):
            raise AssertionError("a follower read obs.pose")

        @pose.setter
        def pose(self, value):                                         # the dataclass __init__
            pass

    apps = make()
    still(apps, TRIANGLE, 3, pose_ids=(0,))
    f = apps[1]
    obs = NoPose(tick=5, t_s=0.5, dt_s=0.1,
                 neighbours=[Neighbour(0, 1.0, 0.5), Neighbour(2, 1.0, -1.0)],
                 proximity_m=[3.0] * 36, proximity_max_m=3.0)
    assert isinstance(f.step(obs), Command)


# ---------------------------------------------------------------------------- 4. LFT
def wall_ring(k=36, dist=1.2, half_rad=0.8, pmax=3.0):
    """Proximity ring with hits at ``dist`` m from the rim within +-half_rad of ahead."""
    return [dist if abs(wrap(2 * math.pi * b / k)) <= half_rad else pmax for b in range(k)]


def test_eta_and_slot_react_to_obstacles_not_robots():
    apps = make()
    still(apps, TRIANGLE, 1, pose_ids=(0,))
    f = apps[1]
    base = dict(dt_s=0.1, proximity_max_m=3.0,
                neighbours=[Neighbour(0, 1.0, math.atan2(-0.5, 0.866)), Neighbour(2, 1.0, -math.pi / 2)])
    for k in range(1, 30):                                             # clear ring: eta stays 0
        f.step(Observation(tick=k, t_s=0.1 * k, proximity_m=[3.0] * 36, **base))
    assert f.eta == 0.0 and f.slot == pytest.approx((-0.866, 0.5), abs=1e-3)
    # Beams that hit the other follower (1 m to the right) are not obstacles.
    ring = [3.0] * 36
    ring[27] = 1.0 - 0.36
    for k in range(30, 40):
        f.step(Observation(tick=k, t_s=0.1 * k, proximity_m=list(ring), **base))
    assert f.eta == 0.0
    for k in range(40, 90):                                            # a wall ahead
        f.step(Observation(tick=k, t_s=0.1 * k, proximity_m=wall_ring(), **base))
    assert f.eta > 0.9
    assert abs(f.slot[1]) < 0.02                                       # lateral offset gone
    assert f.slot[0] == pytest.approx(-0.8, abs=0.02)                 # column place 1
    pay = f.step(Observation(tick=90, t_s=9.0, proximity_m=wall_ring(), **base)).radio
    assert pay[1] > 230                                                # eta broadcast


# ---------------------------------------------------------------------------- 5. DWA
def brute_contact(v, w, qx, qy, rc, s_max=6.0, h=1e-4):
    """(arc length to contact or inf, closest distance the path came to q); None if inside."""
    x = y = th = 0.0
    if (qx * qx + qy * qy) < rc * rc:
        return None
    s = 0.0
    dmin = math.hypot(qx, qy)
    dt = h / max(abs(v), 1e-9)
    while s < s_max and abs(th) < 2 * math.pi - 1e-3:
        x += v * dt * math.cos(th + 0.5 * w * dt)
        y += v * dt * math.sin(th + 0.5 * w * dt)
        th += w * dt
        s += abs(v) * dt
        d = math.hypot(x - qx, y - qy)
        dmin = min(dmin, d)
        if d < rc:
            return s, dmin
    return math.inf, dmin


@settings(max_examples=60, deadline=None)
@given(v=st.floats(-0.75, 0.75).filter(lambda v: abs(v) > 0.05), w=st.floats(-3.0, 3.0),
       qx=st.floats(-2, 2), qy=st.floats(-2, 2), rc=st.floats(0.1, 0.5))
def test_arc_contact_matches_simulation(v, w, qx, qy, rc):
    out = brute_contact(v, w, qx, qy, rc)
    if out is None:
        return                                                         # already inside
    ref, dmin = out
    # A path that only grazes the circle (closest approach within 1 mm of rc) is a tangency:
    # whether the discretised reference dips inside is rounding, not geometry.
    assume(abs(dmin - rc) > 1e-3)
    got = arc_contact(v, w, qx, qy, rc)
    if ref == math.inf:
        assert got == math.inf or got > 5.9 or abs(w) * got / abs(v) > 2 * math.pi - 1e-2
    else:
        assert got == pytest.approx(ref, abs=2e-3)


def test_dwa_picks_a_collision_free_velocity():
    app = make()[0]                                                   # any robot's DWA
    app._wl = app._wr = GEO.max_wheel_speed_rad_s                    # driving at full speed
    pts = [(0.75, 0.0, GEO.body_radius_m + 0.03, True)]             # obstacle point ahead
    v, w = app._choose(0.75, 0.0, pts, 0.1)
    assert app.dwa_active and app.dwa_admissible > 0
    s_stop = abs(v) * app._lag + v * v / (2 * app._brake)
    assert s_stop <= arc_contact(v, w, 0.75, 0.0, GEO.body_radius_m + 0.03) + 1e-9
    assert v < 0.75 - 0.05                                            # it brakes
    # Nothing in reach: the reference itself (slewed into the window).
    app2 = make()[0]
    assert app2._choose(0.1, 0.2, [], 0.1) == pytest.approx((0.1, 0.2))


ALONE = ["run.robots=1", "start.poses=[[0.0, 0.0, 0.0]]", "formation.shape=none", "formation.leader=-1"]


def test_leader_keeps_clear_of_an_obstacle_on_its_path():
    """A leader alone, a post (r 0.3 m) across its straight path: its DWA keeps it clear.
    Measured: no contact, closest rim gap 0.048 m. It does not get round the post, though: it
    stops at x = 2.56 m (the kinematic harness: 2.52 m), a DWA local minimum (docs/lft.md)."""
    r = run_swarm("lft-obstacles", overrides=ALONE + [
        'world.obstacles=[{type = "circle", center = [3.0, 0.05], radius = 0.3}]', "run.duration_s=25"])
    gap = r.obstacle_gap()
    print(f"\nleader alone at a post: closest gap {gap.min():.3f} m, end at x = {r.poses[-1, 0, 0]:.2f} m")
    assert r.sim.collisions.total == 0 and gap.min() > 0.0
    assert r.poses[:, 0, 0].max() > 2.0                               # it drove up to the post


# ---------------------------------------------------------------------------- radio
def test_payload_layout_and_size():
    apps = make(9, {"slot_min_sep_m": 0.0})     # eq. 11 cannot keep a 9-wedge's eq. 9 (docs)
    _, cmds = still(apps, [[-k * 0.7, 0.6 * (k % 3), 0.0] for k in range(9)], 1, pose_ids=(0,))
    assert max(len(c.radio) for c in cmds) <= 40                      # the radio's frame
    pay = cmds[1].radio
    tag, eta, sf, sl, v, w, psi, hops, cnt = struct.unpack_from("<BBhhhhhBB", pay)
    assert tag == 0x4C and cnt == 8 and len(pay) == 14 + 3 * 8


MALFORMED = [
    (1, b""), (1, b"\x4c"), (1, b"\x00" * 14), (1, b"\x4c" + b"\x00" * 12 + b"\x05"),
    (1, b"\x4c" + b"\x00" * 12 + b"\x01" + b"\x09\x00\x00"),          # id 9 outside 0..2
    (1, b"\x4c" + b"\x00" * 12 + b"\x01" + b"\x01\x00\x00"),          # bearing of itself
    (1, b"\x4c" + b"\x00" * 12 + b"\xff"), (7, b"\x4c" + b"\x00" * 13), (-1, b"\x4c" + b"\x00" * 13),
    ("0", b"\x4c" + b"\x00" * 13), (None, None), (0, "text"), (0, 12345), (0,), (0, 1, 2), 42, None,
    (0, b"\x4c" + b"\x00" * 60),
]


def test_malformed_payloads_are_ignored_whole():
    apps = make()
    obs, _ = still(apps, TRIANGLE, 1, pose_ids=(0,))
    f = apps[2]
    before = (list(f._rx_t), list(f._rx_slot))
    obs = obs[2]
    obs.radio = list(MALFORMED)
    f.step(obs)
    assert (f._rx_t, f._rx_slot) == before


@settings(max_examples=200, deadline=None)
@given(items=st.lists(st.tuples(st.integers(-3, 5), st.binary(max_size=48)), max_size=6))
def test_random_payloads_never_crash(items):
    f = make()[1]
    obs = Observation(tick=1, t_s=0.1, dt_s=0.1, neighbours=[Neighbour(0, 1.0, 0.5)],
                      proximity_m=[3.0] * 36, proximity_max_m=3.0, radio=items)
    cmd = f.step(obs)
    assert math.isfinite(cmd.v_mps) and math.isfinite(cmd.omega_rad_s)


def test_malformed_traffic_does_not_change_a_run():
    """lft-figure-eight for 8 s, every robot's radio inbox padded with MALFORMED from tick 1 on
    (the apps' step wrapped): the trajectory is the same, bit for bit."""
    seen = [0]

    def junk(tick, sim, apps):
        if tick == 0:
            for a in apps:
                def step(obs, step=a.step):
                    obs.radio = [*obs.radio, *MALFORMED]
                    seen[0] += 1
                    return step(obs)
                a.step = step
    plain = run_swarm("lft-figure-eight", overrides=["run.duration_s=8"])
    padded = run_swarm("lft-figure-eight", overrides=["run.duration_s=8"], observe=junk)
    assert seen[0] == 3 * 79
    assert np.array_equal(plain.poses, padded.poses)


# ---------------------------------------------------------------------------- scenarios
def fig8(*overrides, observe=None):
    """lft-figure-eight (S1-I) in process: (run, metrics, series)."""
    r = run_swarm("lft-figure-eight", overrides=list(overrides), observe=observe)
    m, series = r.metrics()
    return r, m, series


def test_slot_error_is_the_seeds_e_d():
    """slot_error_mean (tools.metrics.slot_error_series) is eq. 13: followers only, against the
    slots they hold (lft's psi_i(eta), from the telemetry), normalised by |b_D|."""
    pts = np.array([[0.0, 0.0], [-0.866, 0.5], [-0.866, -0.5]])
    poses = np.zeros((2, 3, 3))
    poses[:, :, :2] = pts
    poses[1, 1, 0] -= 0.3                                # follower 1 0.3 m behind its slot
    e = mt.slot_error_series(poses, pts, leader=0)
    b = math.hypot(0.866, 0.5)                           # leader-follower slot distance (~1 m)
    d10, d12 = math.hypot(1.166, 0.5), math.hypot(0.3, 1.0)
    want = 0.5 * (0.5 * (abs(d10 - b) + abs(d12 - 1)) + 0.5 * (0.0 + abs(d12 - 1)))
    assert e[0] == pytest.approx(0.0, abs=1e-12) and e[1] == pytest.approx(want)
    assert mt.slot_error_series(poses, pts, leader=0, b_d_m=2.0)[1] == pytest.approx(want / 2)
    # Per-sample slots: follower 1's slot moved with it, nothing is wrong.
    slots = np.array([pts, poses[1, :, :2]])
    assert mt.slot_error_series(poses, slots, leader=0)[1] == pytest.approx(0.0, abs=1e-12)


def test_lft_figure_eight():
    """S1-I: 3 robots, 1 m triangle, leader 0.5 m/s on a figure eight (two 1.5 m circles), one
    lap. Measured in process: slot error (the seed's E_D) 0.288 (seed 0.27; the kinematic
    harness 0.289), our E_D 0.361, E_O 0.320, closest pair 0.909 m, no collision; feedforward 1:
    slot error 0.032, E_O 0.182, closest pair 0.889 m."""
    r, m, _ = fig8()
    print(f"\nlft-figure-eight: slot error {m['slot_error_mean']:.3f} (seed 0.27) E_D {m['formation_error_mean']:.3f} "
          f"E_O {m['orientation_error_mean']:.3f} E_A {m['obstacle_density_mean']:.3f} min pair "
          f"{m['min_pair_distance_m']:.3f} m, collisions {m['collisions']}")
    assert m["collisions"] == 0 and m["min_pair_distance_m"] > 0.8
    assert abs(m["slot_error_mean"] - 0.27) < 0.1 * 0.27      # within 10 % of the seed: the proportional law's lag
    assert m["orientation_error_mean"] < 0.4                  # a diff-drive heads where it goes
    assert m["obstacle_density_mean"] == 0.0
    r, m, _ = fig8("app.params.feedforward=1.0")
    print(f"lft-figure-eight, feedforward 1: slot error {m['slot_error_mean']:.3f} E_O {m['orientation_error_mean']:.3f} "
          f"min pair {m['min_pair_distance_m']:.3f} m, collisions {m['collisions']}")
    assert m["collisions"] == 0 and m["slot_error_mean"] < 0.06 and m["orientation_error_mean"] < 0.25


def test_lft_figure_eight_impaired_radio():
    """Radio payloads two ticks old (faults.radio.delay_ms = 200; the radio alone delivers them
    at the next tick, and up to 100 ms more still does), 30 % lost, RAB noise 1 cm / 0.01 rad.
    Measured: slot error 0.288 (as unimpaired: the followers' law reads range and bearing; the
    radio only carries headings, slots and rates), closest pair 0.907 m, no collision."""
    r, m, _ = fig8("faults.radio.delay_ms=200", "faults.radio.loss=0.3", "run.seed=3",
                   "sensors.rab.range_noise_m=0.01", "sensors.rab.bearing_noise_rad=0.01")
    print(f"\nlft-figure-eight, radio two ticks old, 30 % loss, RAB noise 1 cm / 0.01 rad: slot error "
          f"{m['slot_error_mean']:.3f} E_O {m['orientation_error_mean']:.3f} min pair "
          f"{m['min_pair_distance_m']:.3f} m, collisions {m['collisions']}; radio {m['messages']}")
    assert m["messages"]["dropped"] > 0.2 * m["messages"]["sent"]        # the impairment was there
    assert m["collisions"] == 0 and m["slot_error_mean"] < 0.35


def passage_walls(width):
    """The lft-obstacles passage (1.5 m long at x = 5 m) ``width`` m wide."""
    h = width / 2
    return (f'world.obstacles=[{{type = "polygon", points = [[5.0, {h}], [6.5, {h}], [6.5, 3.0], [5.0, 3.0]]}}, '
            f'{{type = "polygon", points = [[5.0, -3.0], [6.5, -3.0], [6.5, -{h}], [5.0, -{h}]]}}]')


@pytest.mark.parametrize("width", [0.8, 0.6])
def test_lft_obstacles_passage(width):
    """S1-II(C)-like (lft-obstacles): a 1.5 m long passage narrower than the 1.36 m wide
    formation. Measured in process (0.8 m / 0.6 m): slot error mean 0.249 / 0.251, peak 0.505 /
    0.508 at 20 s (median of the first 10 s 0.331), final 0.003; lateral slot offset down to
    0.026 m; closest rim gap 0.063 / 0.044 m; all past x = 10 m at 26 s; no collision."""
    lat = []
    r = run_swarm("lft-obstacles", overrides=[passage_walls(width)],
                  observe=lambda tick, sim, apps: lat.append(max(abs(a.slot[1]) for a in apps[1:])))
    m, series = r.metrics()
    ed = series[SLOT_SERIES]                                   # against the transformed slots
    ed0 = mt.slot_error_series(r.poses, r.apps[0].slots0, 0)    # against the triangle
    gap = r.obstacle_gap()
    print(f"\nlft-obstacles {width} m: slot error mean {ed.mean():.3f} peak {ed.max():.3f} at "
          f"{r.t[int(ed.argmax())]:.1f} s, final {ed[-1]:.3f}; against the triangle peak {ed0.max():.3f}; "
          f"E_A {m['obstacle_density_mean']:.3f}; min gap {gap.min():.3f} m; collisions {m['collisions']}")
    assert m["collisions"] == 0 and gap.min() > 0.0
    assert min(lat) < 0.05                                 # both followers fell into the column
    assert np.all(r.poses[-1, :, 0] > 10.0)                # everybody through
    assert ed.max() > 1.4 * np.median(ed[:100])            # E_D peaks at the passage...
    assert ed[-1] < 0.02 and ed0[-1] < 0.02                # ...and recovers: triangle again


def test_lft_passage_needs_the_transformation():
    """Without LFT the followers stop at the wall (the seed: 'they would first stop'). Measured:
    the followers end at x = 4.19 and 3.93 m (at most 4.87 m), no collision."""
    r = run_swarm("lft-obstacles", overrides=["app.params.lft=false"])
    assert r.sim.collisions.total == 0
    assert r.poses[-1, 0, 0] > 10.0                         # the leader went through
    assert np.all(r.poses[:, 1:, 0] < 5.0)

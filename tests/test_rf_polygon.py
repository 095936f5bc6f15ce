"""Tests of firmware_py.formation and the rf-polygon app (seed 000, Robot Frame algorithm).

Unit tests feed the law fixed observations; the closed-loop tests run the built-in ``polygon``
scenario in process (tools.inprocess.run_swarm: hostsim's motors, bodies, sensors and radio, the
firmware runtime; the same trajectory as ``shoal run``).
"""
from __future__ import annotations

import math
import random
import struct
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))    # repo root, for firmware_py
from firmware_py import formation as F  # noqa: E402
from firmware_py.app import APPS, Command, Geometry, Neighbour, Observation, get_app  # noqa: E402
from firmware_py.apps.rf_polygon import (MODE_COLLISION, MODE_FREE, MODE_OBSTACLE,  # noqa: E402
                                         RfPolygon)
from tools import metrics as mt  # noqa: E402
from tools.inprocess import Settled, Still, SwarmRun, run_swarm  # noqa: E402

GEO = Geometry()
D = 1.0
NO_SLEW = {"wheel_accel_rad_s2": 1e9}     # wheel slew limit out of the way: the law's own output


def make(robot_id: int = 0, n: int = 2, seed: int = 0, **params) -> RfPolygon:
    return RfPolygon(robot_id, n, params, GEO, random.Random(seed))


def obs(neighbours=(), t_s: float = 0.0, tick: int = 0, prox=None, radio=(),
        prox_max: float = 0.5) -> Observation:
    return Observation(tick=tick, t_s=t_s, dt_s=0.1,
                       neighbours=[Neighbour(int(j), float(r), float(b)) for j, r, b in neighbours],
                       proximity_m=list(prox) if prox is not None else [prox_max] * 8,
                       proximity_max_m=prox_max, radio=list(radio))


def polygon_view(n: int, me: int, heading: float = 0.0, d: float = D, scale=None):
    """(id, range, bearing) of every other robot, seen by robot ``me`` of the true n-gon with
    world heading ``heading``; ``scale`` maps id -> factor applied to that robot's range."""
    pts = F.polygon_positions(n, d)
    out = []
    for j in range(n):
        if j == me:
            continue
        dx = pts[j][0] - pts[me][0]
        dy = pts[j][1] - pts[me][1]
        r = math.hypot(dx, dy) * (scale.get(j, 1.0) if scale else 1.0)
        b = math.atan2(dy, dx) - heading
        out.append((j, r, math.atan2(math.sin(b), math.cos(b))))
    return out


# ----------------------------------------------------------------------------------------
# formation.py
# ----------------------------------------------------------------------------------------
@pytest.mark.parametrize("n", range(3, 9))
def test_polygon_edges(n):
    edges = F.polygon_edges(n)
    assert all(0 <= i < j < n for i, j in edges)
    assert len(set(edges)) == len(edges)
    expect = {(min(i, (i + s) % n), max(i, (i + s) % n)) for i in range(n) for s in (1, 2)}
    assert set(edges) == expect
    assert len(edges) == (n * (n - 1) // 2 if n <= 5 else 2 * n)   # complete for n <= 5
    pts = np.array(F.polygon_positions(n, 2.0))
    for i, j in edges:
        kind = F.edge_kind(n, i, j)
        assert kind in ("adjacent", "diagonal")
        want = 2.0 if kind == "adjacent" else 2.0 * 2.0 * math.cos(math.pi / n)
        assert F.polygon_desired_distance(n, 2.0, i, j) == pytest.approx(want)
        assert F.polygon_desired_distance(n, 2.0, j, i) == pytest.approx(want)
        assert np.hypot(*(pts[i] - pts[j])) == pytest.approx(want)   # the shape realises them
    for i in range(n):
        for j in range(n):
            if i != j and (min(i, j), max(i, j)) not in edges:
                assert F.edge_kind(n, i, j) is None


def test_small_n_lengths():
    # n = 3: every i±2 is an i∓1: one triangle of adjacent edges, diagonal formula gives d.
    assert F.polygon_edges(3) == [(0, 1), (0, 2), (1, 2)]
    assert {F.edge_kind(3, i, j) for i, j in F.polygon_edges(3)} == {"adjacent"}
    assert F.diagonal_length(3, 1.0) == pytest.approx(1.0)
    # n = 4: the square's diagonal; n = 5: the golden ratio.
    assert F.polygon_desired_distance(4, 1.0, 0, 2) == pytest.approx(math.sqrt(2.0))
    assert F.polygon_desired_distance(5, 1.0, 0, 2) == pytest.approx((1 + math.sqrt(5)) / 2)
    assert F.polygon_edges(2) == [(0, 1)] and F.polygon_edges(1) == []
    assert F.shortest_unconnected_length(5, 1.0) is None
    assert F.shortest_unconnected_length(8, 1.0) == pytest.approx(math.sin(3 * math.pi / 8) / math.sin(math.pi / 8))
    with pytest.raises(ValueError):
        F.polygon_desired_distance(8, 1.0, 3, 3)
    with pytest.raises(ValueError):
        F.edge_kind(8, 0, 8)


@pytest.mark.parametrize("n", [1, 2, 3, 4, 7, 12])
def test_polygon_positions(n):
    pts = np.array(F.polygon_positions(n, 1.5))
    assert pts.shape == (n, 2)
    assert np.allclose(pts.mean(axis=0), 0.0)
    if n >= 2:
        side = np.hypot(*(np.roll(pts, -1, axis=0) - pts).T)
        assert np.allclose(side, 1.5)
        for i in range(n):
            for j in range(i + 1, n):
                assert np.hypot(*(pts[i] - pts[j])) == pytest.approx(
                    F.polygon_desired_distance(n, 1.5, i, j))
    if n >= 3:   # counter-clockwise: positive signed area
        x, y = pts.T
        assert 0.5 * np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y) > 0


# ----------------------------------------------------------------------------------------
# the law on fixed inputs
# ----------------------------------------------------------------------------------------
def test_registered_and_defaults():
    assert get_app("rf-polygon") is RfPolygon and APPS["rf-polygon"] is RfPolygon
    assert RfPolygon.DEFAULTS["edge_m"] == 1.0 and RfPolygon.DEFAULTS["avoidance"] is True
    app = make(n=8, edge_m=2.0)
    assert app.params == {"edge_m": 2.0}            # only the overrides
    assert app.cfg["edge_m"] == 2.0 and app.cfg["tension_k"] == RfPolygon.DEFAULTS["tension_k"]
    with pytest.raises(ValueError, match="did you mean 'edge_m'"):
        make(n=8, edge_mm=1.0)
    with pytest.raises(ValueError):
        make(n=8, avoidance="no")
    with pytest.raises(ValueError):
        make(n=8, speed_law="fast")
    with pytest.raises(ValueError):
        make(n=8, speed_gain_per_s=float("nan"))


def test_far_neighbour_pulls_close_pushes_exact_rests():
    far = make().step(obs([(1, 2.0, 0.0)]))
    assert far.v_mps > 0 and far.omega_rad_s == pytest.approx(0.0)
    assert far.v_mps <= RfPolygon.DEFAULTS["v_max_frac"] * GEO.max_speed_mps + 1e-12
    app = make()
    close = app.step(obs([(1, 0.7, 0.0)]))           # inside d, outside the safety distance
    assert close.v_mps < 0 and close.omega_rad_s == pytest.approx(0.0)   # backs off
    assert app.u[0] == pytest.approx(2 * (0.7 - 1.0)) and app.u[1] == pytest.approx(0.0)
    fwd_only = make(allow_reverse=False).step(obs([(1, 0.7, 0.0)]))
    assert fwd_only.v_mps == 0.0 and abs(fwd_only.omega_rad_s) > 0   # turns away instead
    rest = make().step(obs([(1, 1.0, 0.3)]))
    assert rest.v_mps == 0.0 and rest.omega_rad_s == 0.0


def test_speed_law_gradient_and_energy():
    g = RfPolygon.DEFAULTS["speed_gain_per_s"]
    cmd = make(**NO_SLEW).step(obs([(1, 1.1, 0.0)]))  # u = 2 k (0.1) ahead
    assert cmd.v_mps == pytest.approx(g * 0.2)
    e = make(speed_law="energy").step(obs([(1, 1.1, 0.0)]))
    assert e.v_mps == pytest.approx(RfPolygon.DEFAULTS["energy_speed_gain"] * 0.01)   # g_E k 0.1^2


def test_wheel_slew_limit():
    acc = RfPolygon.DEFAULTS["wheel_accel_rad_s2"]
    app = make()
    vs, ws = [], []
    for t in range(12):                                # far ahead-left: speed up and turn
        cmd = app.step(obs([(1, 3.0, 0.5)], t_s=0.1 * t, tick=t))
        vs.append(cmd.v_mps)
        ws.append(cmd.omega_rad_s)
    half = 0.5 * GEO.axle_m
    wheels = [((v - half * w) / GEO.wheel_radius_m, (v + half * w) / GEO.wheel_radius_m)
              for v, w in zip(vs, ws)]
    prev = (0.0, 0.0)
    for wl, wr in wheels:                              # at most acc * dt per wheel and tick
        assert abs(wl - prev[0]) <= acc * 0.1 + 1e-9 and abs(wr - prev[1]) <= acc * 0.1 + 1e-9
        assert max(abs(wl), abs(wr)) <= GEO.max_wheel_speed_rad_s + 1e-9
        prev = (wl, wr)
    free = make(**NO_SLEW).step(obs([(1, 3.0, 0.5)]))
    assert vs[0] < free.v_mps and vs[-1] == pytest.approx(free.v_mps, rel=0.05)


def test_bearing_sign_conventions():
    left = make().step(obs([(1, 2.0, math.pi / 2)]))
    right = make().step(obs([(1, 2.0, -math.pi / 2)]))
    assert left.omega_rad_s > 0 > right.omega_rad_s                  # +omega turns left
    assert left.omega_rad_s == pytest.approx(-right.omega_rad_s)
    ahead_left = make().step(obs([(1, 2.0, 0.4)]))
    assert ahead_left.v_mps > 0 and ahead_left.omega_rad_s > 0
    behind = make().step(obs([(1, 2.0, math.pi)]))                   # goal behind: reverse
    assert behind.v_mps < 0 and behind.omega_rad_s == pytest.approx(0.0, abs=1e-9)
    behind_left = make().step(obs([(1, 2.0, 2.8)]))                  # behind, a bit left:
    assert behind_left.v_mps < 0 and behind_left.omega_rad_s < 0     # reversing, tail turns left


def test_true_polygon_is_at_rest():
    for n in (3, 4, 5, 8, 12):
        for me in range(n):
            app = make(me, n, avoidance=False)
            cmd = app.step(obs(polygon_view(n, me, heading=0.7 * me)))
            assert abs(cmd.v_mps) < 1e-9 and abs(cmd.omega_rad_s) < 1e-9
            assert app.e_local == pytest.approx(0.0, abs=1e-20)


def test_diagonal_and_adjacent_both_used():
    # Robot 0 of a pentagon: only its diagonal partner 2 is 10 % too far: it pulls.
    n = 5
    app = make(0, n)
    view = polygon_view(n, 0, scale={2: 1.1})
    app.step(obs(view))
    j, r, b = next(v for v in view if v[0] == 2)
    want = 2 * (r - F.polygon_desired_distance(n, D, 0, 2))
    assert app.u[0] == pytest.approx(want * math.cos(b)) and app.u[1] == pytest.approx(want * math.sin(b))
    assert app.mode == MODE_FREE


def test_obstacle_repels_and_switches_diagonals_off():
    n = 5
    view = polygon_view(n, 0, scale={2: 1.1})         # the diagonal pulls (see above)
    prox = [0.5] * 8
    prox[0] = 0.2                                     # beam 0 (ahead): obstacle 0.2 m from the rim
    app = make(0, n)
    cmd = app.step(obs(view, prox=prox))
    k_o, R = RfPolygon.DEFAULTS["obstacle_k"], RfPolygon.DEFAULTS["obstacle_range_m"]
    assert app.mode == MODE_OBSTACLE
    assert app.u[0] == pytest.approx(2 * k_o * (0.2 - R)) and app.u[1] == pytest.approx(0.0, abs=1e-12)
    assert cmd.v_mps < 0                              # backs away from it
    # Beyond R: ignored.
    prox[0] = 0.45
    app = make(0, n)
    app.step(obs(view, prox=prox))
    assert app.mode == MODE_FREE
    # Beam 2 of 8 points left (+pi/2): repelled to the right.
    prox = [0.5] * 8
    prox[2] = 0.2
    app = make(0, 2)
    app.step(obs([], prox=prox))
    assert app.u[0] == pytest.approx(0.0, abs=1e-12) and app.u[1] < 0


def test_collision_switches_adjacent_off_too():
    n = 5
    view = polygon_view(n, 0, scale={1: 1.2, 2: 1.1})   # adjacent and diagonal both pull
    prox = [0.5] * 8
    prox[4] = 0.05                                      # behind, closer than the collision range
    app = make(0, n)
    cmd = app.step(obs(view, prox=prox))
    k_o, R = RfPolygon.DEFAULTS["obstacle_k"], RfPolygon.DEFAULTS["obstacle_range_m"]
    assert app.mode == MODE_COLLISION
    assert app.u[0] == pytest.approx(-2 * k_o * (0.05 - R)) and app.u[1] == pytest.approx(0.0, abs=1e-9)
    assert cmd.v_mps > 0                                # forward, away from what is behind
    # Obstacle mode keeps the adjacent pull.
    prox[4] = 0.2
    app = make(0, n)
    app.step(obs(view, prox=prox))
    assert app.mode == MODE_OBSTACLE
    j, r, b = next(v for v in view if v[0] == 1)
    adj = 2 * (r - D)
    assert app.u[0] == pytest.approx(adj * math.cos(b) - 2 * k_o * (0.2 - R))
    assert app.u[1] == pytest.approx(adj * math.sin(b))


def test_proximity_hit_on_a_robot_is_not_an_obstacle():
    prox = [0.5] * 8
    prox[0] = 0.62 - 2 * GEO.body_radius_m             # the ring sees robot 1's body ahead
    app = make(0, 2)
    app.step(obs([(1, 0.62, 0.0)], prox=prox))
    assert app.mode == MODE_FREE
    app = make(0, 2, proximity_ignore_robots=False)
    app.step(obs([(1, 0.62, 0.0)], prox=prox))
    assert app.mode == MODE_OBSTACLE


def test_robots_closer_than_safety_repel_even_unconnected():
    # Robots 0 and 4 of an octagon are not connected; without avoidance only safety acts.
    app = make(0, 8, avoidance=False)
    cmd = app.step(obs([(4, 0.45, 0.0)]))
    ks, s = RfPolygon.DEFAULTS["safety_k"], RfPolygon.DEFAULTS["safety_m"]
    assert app.u[0] == pytest.approx(2 * ks * (0.45 - s))
    assert cmd.v_mps < 0
    far = make(0, 8, avoidance=False).step(obs([(4, 0.6, 0.0)]))
    assert far.v_mps == 0.0 and far.omega_rad_s == 0.0


def test_speed_governor_brakes_in_time():
    # Robot 1 (adjacent) far ahead pulls hard; robot 4 sits in the way, at bearing phi.
    p = RfPolygon.DEFAULTS
    acc = 200.0                                        # rad/s^2: the slew does not bind from rest
    a = acc * GEO.wheel_radius_m                       # the governor brakes at the slew limit
    lag = 0.1 + p["brake_lag_s"]
    contact = 2 * GEO.body_radius_m + p["clearance_m"]
    for r4, phi in ((0.39, 0.0), (0.45, 0.0), (0.60, 0.0), (0.50, 0.6)):
        cmd = make(0, 8, avoidance=False, safety_k=0.0, keep_right=0.0, wheel_accel_rad_s2=acc).step(
            obs([(1, 3.0, 0.0), (4, r4, phi)]))
        gap = r4 - contact
        w_ok = a * (math.sqrt(lag ** 2 + 2 * p["governor_share"] * gap / a) - lag) if gap > 0 else 0.0
        assert cmd.v_mps == pytest.approx(min(w_ok / math.cos(phi), p["v_max_frac"] * GEO.max_speed_mps))
    # Moving away is never limited.
    cmd = make(0, 8, avoidance=False, **NO_SLEW).step(obs([(1, 3.0, math.pi), (4, 0.39, 0.0)]))
    assert cmd.v_mps < -0.1


def test_braking_takes_priority_over_turning():
    app = make(0, 8, avoidance=False)
    for t in range(30):                                # cruise toward robot 1, far ahead
        cmd = app.step(obs([(1, 4.0, 0.0)], t_s=0.1 * t, tick=t))
    v0 = cmd.v_mps
    assert v0 > 0.4
    # Robot 4 suddenly close ahead-right while robot 1 now pulls hard to the left.
    cmd = app.step(obs([(1, 4.0, 1.5), (4, 0.5, -0.3)], t_s=3.0, tick=30))
    dv_max = RfPolygon.DEFAULTS["wheel_accel_rad_s2"] * 0.1 * GEO.wheel_radius_m
    assert cmd.v_mps == pytest.approx(v0 - dv_max)     # all the slew budget spent on braking
    assert cmd.omega_rad_s == pytest.approx(0.0, abs=1e-9)   # turn rate held (it was ~0)


def test_keep_right_turns_a_head_on_jam_sideways():
    # Robot 1 far behind robot 4 (both ahead): the pull through 4 becomes a sidestep right.
    app = make(0, 8, avoidance=False, safety_k=0.0)
    app.step(obs([(1, 3.0, 0.0), (4, 0.40, 0.0)]))
    assert app.u[1] < 0 and abs(app.u[0]) < 0.1 * abs(app.u[1])
    app = make(0, 8, avoidance=False, safety_k=0.0, keep_right=0.0)
    app.step(obs([(1, 3.0, 0.0), (4, 0.40, 0.0)]))
    assert app.u[1] == pytest.approx(0.0, abs=1e-12)


def test_malformed_observations_do_not_crash():
    app = make(0, 8)
    bad = [(-1, 0.8, 0.0), (99, 1.0, 0.0), (3, float("nan"), 0.0), (2, 0.0, 1.0),
           (5, float("inf"), 0.0), (1, 1.0, float("nan"))]
    cmd = app.step(Observation(neighbours=[Neighbour(*b) for b in bad], proximity_m=[float("nan"), -1.0],
                               proximity_max_m=0.5))
    assert math.isfinite(cmd.v_mps) and math.isfinite(cmd.omega_rad_s)
    cmd = make(0, 1).step(obs())                       # a swarm of one
    assert cmd.v_mps == 0.0 and cmd.omega_rad_s == 0.0


_nb = st.tuples(st.integers(-2, 9), st.floats(0.05, 12.0), st.floats(-math.pi, math.pi))


@settings(max_examples=150, deadline=None)
@given(st.lists(_nb, max_size=12), st.floats(-math.pi, math.pi), st.booleans())
def test_property_frame_equivariance_and_limits(nbs, alpha, avoidance):
    """Rotating every bearing by alpha rotates u by alpha; commands stay within the limits."""
    a = make(0, 8, avoidance=avoidance)
    b = make(0, 8, avoidance=avoidance)
    ca = a.step(obs(nbs))
    rot = [(j, r, math.atan2(math.sin(ph + alpha), math.cos(ph + alpha))) for j, r, ph in nbs]
    cb = b.step(obs(rot))
    c, s = math.cos(alpha), math.sin(alpha)
    assert b.u[0] == pytest.approx(c * a.u[0] - s * a.u[1], abs=1e-9)
    assert b.u[1] == pytest.approx(s * a.u[0] + c * a.u[1], abs=1e-9)
    for cmd in (ca, cb):
        assert abs(cmd.v_mps) <= RfPolygon.DEFAULTS["v_max_frac"] * GEO.max_speed_mps + 1e-12
        assert abs(cmd.omega_rad_s) <= RfPolygon.DEFAULTS["omega_max_rad_s"] + 1e-12
        assert len(cmd.radio) <= 6


@settings(max_examples=150, deadline=None)
@given(st.lists(st.tuples(st.integers(-3, 10), st.binary(max_size=8)), max_size=10))
def test_property_any_radio_bytes_are_safe(radio):
    app = make(0, 8)
    cmd = app.step(obs(polygon_view(8, 0), radio=radio))
    assert math.isfinite(cmd.v_mps) and math.isfinite(app.e_total) and app.e_total >= 0.0


# ----------------------------------------------------------------------------------------
# radio
# ----------------------------------------------------------------------------------------
def test_radio_payload_format():
    app = make(0, 8)
    cmd = app.step(obs(polygon_view(8, 0, scale={1: 1.2})))
    assert isinstance(cmd, Command) and len(cmd.radio) <= 6
    e, vote = struct.unpack("<fb", cmd.radio)
    assert e == pytest.approx(app.e_local, rel=1e-6) and vote in (-1, 0, 1)
    assert struct.unpack_from("<f", cmd.radio)[0] == pytest.approx(app.e_local, rel=1e-6)
    plain = make(0, 8, avoidance=False).step(obs(polygon_view(8, 0, scale={1: 1.2})))
    assert plain.radio == struct.pack("<f", 0.04)     # 4 bytes, k (1.2 - 1)^2
    huge = make(0, 2).step(obs([(1, 1e20, 0.0)]))      # energy beyond float32: clamped, no crash
    assert math.isfinite(struct.unpack_from("<f", huge.radio)[0])


def test_radio_energy_sum_and_malformed_payloads():
    app = make(0, 8, avoid_a0_nd=0.1)                  # d_a at its floor: no link is active
    good = [(1, struct.pack("<f", 2.0)), (2, struct.pack("<fb", 3.0, 1))]
    junk = [(3, b"\x00\x00\x80"), (4, b"\x00" * 6), (5, struct.pack("<f", float("nan"))),
            (6, struct.pack("<f", -1.0)), (7, struct.pack("<f", float("inf"))),
            (0, struct.pack("<f", 50.0)),              # from itself
            (8, struct.pack("<f", 50.0)), (-1, struct.pack("<f", 50.0)),   # ids out of range
            (3, "text"), ("3", struct.pack("<f", 50.0)), (5, None), (6, struct.pack("<fb", 1.0, 7)),
            "garbage", (1, 2, 3)]
    app.step(obs(polygon_view(8, 0), radio=good + junk))
    assert app.e_local == pytest.approx(0.0, abs=1e-12)
    assert app.e_total == pytest.approx(0.5 * (2.0 + 3.0))
    # The latest value wins; values older than radio_timeout_s are forgotten.
    app.step(obs(polygon_view(8, 0), t_s=0.5, radio=[(1, struct.pack("<f", 4.0))]))
    assert app.e_total == pytest.approx(0.5 * (4.0 + 3.0))
    app.step(obs(polygon_view(8, 0), t_s=1.2))
    assert app.e_total == pytest.approx(0.5 * 4.0)
    app.step(obs(polygon_view(8, 0), t_s=1.6))
    assert app.e_total == pytest.approx(0.0, abs=1e-12)


def test_deterministic():
    rng = np.random.default_rng(5)
    seq = [obs([(j, float(rng.uniform(0.3, 3)), float(rng.uniform(-3, 3))) for j in range(1, 8)],
               t_s=0.1 * t, tick=t) for t in range(60)]
    a, b = make(0, 8, seed=1), make(0, 8, seed=1)
    assert [a.step(o) for o in seq] == [b.step(o) for o in seq]


# ----------------------------------------------------------------------------------------
# false-formation avoidance on fixed inputs
# ----------------------------------------------------------------------------------------
def test_temporary_link_repels_and_d_a_adapts_down_to_the_floor():
    n = 8
    view = polygon_view(n, 0)                           # true octagon...
    view = [(j, 1.5 if j == 4 else r, b) for j, r, b in view]   # ...but robot 4 only 1.5 m away
    app = make(0, n)
    a0 = RfPolygon.DEFAULTS["avoid_a0_nd"] * n * D
    assert app.avoid.d_a == pytest.approx(a0)
    app.step(obs(view))
    b4 = next(b for j, r, b in view if j == 4)
    assert app.u[0] * math.cos(b4) + app.u[1] * math.sin(b4) < 0          # pushed away from 4
    dd, d3 = F.diagonal_length(n, D), F.shortest_unconnected_length(n, D)
    floor = dd + RfPolygon.DEFAULTS["avoid_floor_frac"] * (d3 - dd)
    assert dd < floor < d3
    seen = []
    for t in range(1, 200):                             # stagnant energy: b grows, d_a shrinks
        app.step(obs(view, t_s=0.1 * t, tick=t))
        seen.append(app.avoid.d_a)
    assert all(x >= y - 1e-12 for x, y in zip(seen, seen[1:100]))        # monotone at first
    assert min(seen) == pytest.approx(floor)                             # never below the floor
    assert app.avoid.resets >= 1 and app.avoid.a > a0                    # c_max: reset, a grows
    free = make(0, n, avoid_floor=False)
    for t in range(60):
        free.step(obs(view, t_s=0.1 * t, tick=t))
    assert free.avoid.d_a < floor


def test_no_adaptation_when_energy_decreases():
    n = 8
    app = make(0, n)
    for t in range(30):   # robot 4 inside d_a, but the (received) total energy keeps falling
        view = [(j, 1.5 if j == 4 else r, b) for j, r, b in polygon_view(n, 0)]
        app.step(obs(view, t_s=0.1 * t, tick=t, radio=[(1, struct.pack("<f", 100.0 * 0.8 ** t))]))
    assert app.avoid.b == 1.0 and app.avoid.c == 0.0


def test_true_octagon_has_no_unconnected_pair_inside_the_floor():
    n = 8
    app = make(0, n)
    app.avoid.d_a = app.avoid.floor                    # d_a as low as it may go
    app.step(obs(polygon_view(n, 0)))
    assert app.u == (0.0, 0.0) or max(abs(x) for x in app.u) < 1e-12


def test_chirality_vote_pulls_a_flipped_robot_to_its_mirror_image():
    n = 8
    pts = F.polygon_positions(n, D)
    # Robot 0 reflected across the line through robots 7 and 1: it turns the wrong way.
    a, b = np.array(pts[7]), np.array(pts[1])
    p = np.array(pts[0])
    foot = a + np.dot(p - a, b - a) / np.dot(b - a, b - a) * (b - a)
    q = 2 * foot - p
    view = []
    for j in range(1, n):
        dx, dy = np.array(pts[j]) - q
        view.append((j, math.hypot(dx, dy), math.atan2(dy, dx)))
    votes = [(j, struct.pack("<fb", 0.0, 1)) for j in range(1, n)]   # everybody else: CCW
    on = make(0, n)
    on.step(obs(view, radio=votes))
    off = make(0, n, chirality=False)
    off.step(obs(view, radio=votes))
    assert on.sigma == -1 and on.majority == 1
    du = np.subtract(on.u, off.u)
    want = 4 * RfPolygon.DEFAULTS["chirality_k"] * (foot - q)        # 2 k_c (mirror - me)
    assert du == pytest.approx(want)
    # Agreeing with the majority: no pull; a clockwise majority leaves a clockwise robot alone.
    cw = [(j, struct.pack("<fb", 0.0, -1)) for j in range(1, n)]
    agree = make(0, n)
    agree.step(obs(view, radio=cw))
    assert agree.majority == -1 and np.allclose(agree.u, off.u)


def test_stall_kick_is_random_through_rng_and_reproducible():
    n = 4
    view = [(1, 0.789, 0.6), (2, 1.115, -1.0), (3, 1.366, -0.4)]      # stuck, positive energy
    def run(seed):
        app = make(0, n, seed=seed)
        cmds = [app.step(obs(view, t_s=0.1 * t, tick=t)) for t in range(60)]
        return app, cmds
    a1, c1 = run(3)
    a2, c2 = run(3)
    assert c1 == c2 and a1.kicks == 1
    kick_t = RfPolygon.DEFAULTS["kick_stall_s"]
    assert c1[int(kick_t / 0.1) + 2].v_mps != c1[int(kick_t / 0.1) - 2].v_mps
    assert make(0, n, avoidance=False).kicks == 0
    a3 = make(0, n, stall_kick=False)
    for t in range(60):
        a3.step(obs(view, t_s=0.1 * t, tick=t))
    assert a3.kicks == 0


# ----------------------------------------------------------------------------------------
# the formation metrics the closed-loop tests use (tools.metrics, as metrics.json has them)
# ----------------------------------------------------------------------------------------
class _Metrics:
    def __init__(self, n: int, d: float = D) -> None:
        self.edges = F.polygon_edges(n)
        self.desired = np.array([F.polygon_desired_distance(n, d, i, j) for i, j in self.edges])
        self.shape = np.array(F.polygon_positions(n, d))
        self.d = d

    def e_d(self, pos: np.ndarray) -> float:
        return float(mt.formation_error_series(np.asarray(pos)[None, :, :2], self.edges, self.desired)[0])

    def shape_error(self, pos: np.ndarray) -> float:
        return mt.shape_error(np.asarray(pos)[:, :2], self.shape, self.d)


def test_metrics_invariances_and_fold_detection():
    n = 8
    m = _Metrics(n)
    pts = np.array(F.polygon_positions(n, D))
    c, s = math.cos(1.1), math.sin(1.1)
    moved = pts @ np.array([[c, s], [-s, c]]) + [3.0, -2.0]
    mirrored = moved * [1.0, -1.0]
    for p in (pts, moved, mirrored):
        assert m.e_d(p) == pytest.approx(0.0, abs=1e-12)
        assert m.shape_error(p) == pytest.approx(0.0, abs=1e-9)
    assert m.shape_error(np.roll(pts, 1, axis=0)) == pytest.approx(0.0, abs=1e-9)  # a rotation
    swapped = pts[[1, 0, 2, 3, 4, 5, 6, 7]]
    assert m.shape_error(swapped) > 0.1 and m.e_d(swapped) > 0.05     # labels matter
    # A "fold" for the metrics: the octagon bent along its softest mode (nearly free for the
    # edge lengths) has E_D < 0.05 but a shape error > 0.05.
    hess = np.zeros((2 * n, 2 * n))
    for i, j in F.polygon_edges(n):
        e = (pts[j] - pts[i]) / np.hypot(*(pts[j] - pts[i]))
        blk = 2 * np.outer(e, e)
        for a_, b_, sg in ((i, i, 1), (j, j, 1), (i, j, -1), (j, i, -1)):
            hess[2 * a_:2 * a_ + 2, 2 * b_:2 * b_ + 2] += sg * blk
    w, vec = np.linalg.eigh(hess)
    soft = vec[:, 3].reshape(n, 2)                              # first non-rigid mode
    bent = pts + 0.12 * soft / np.sqrt(np.mean(np.sum(soft ** 2, axis=1)))
    assert m.e_d(bent) < 0.05 < m.shape_error(bent)


# ----------------------------------------------------------------------------------------
# closed loop (the polygon scenario in process: tools.inprocess.run_swarm)
# ----------------------------------------------------------------------------------------
def closed_loop(n: int, seed: int, params: dict | None = None, t_max_s: float = 60.0, poses=None,
                stop_e_d: float | None = 0.01, stop_shape: float = 0.01, still_s: float | None = None,
                cli: dict | None = None) -> SwarmRun:
    """The built-in ``polygon`` scenario with n robots, run seed ``seed`` (its random start in the
    4 m x 4 m square), app params ``params``, for t_max_s; it stops early once E_D < stop_e_d and
    shape error < stop_shape held 2 s (None: never), or (``still_s``) once no robot moved 1 cm in
    that long (a run that cannot leave a standstill, e.g. without avoidance)."""
    keys = {"run.robots": n, "run.seed": seed, "run.duration_s": t_max_s, **(cli or {})}
    keys.update({f"app.params.{k}": v for k, v in (params or {}).items()})
    if poses is not None:
        keys.update({"start.mode": "poses", "start.poses": [list(map(float, p)) for p in poses]})
    m = _Metrics(n)
    stops = []
    if stop_e_d is not None:
        stops.append(Settled(lambda sim: max(m.e_d(sim.poses) / stop_e_d, m.shape_error(sim.poses) / stop_shape),
                             1.0, 2.0, 10.0))
    if still_s is not None:
        stops.append(Still(still_s, 10.0))
    return run_swarm("polygon", keys, stop=(lambda *a: any([f(*a) for f in stops])) if stops else None)


def final(r: SwarmRun) -> tuple[float, float]:
    """(E_D, shape error) at the end."""
    return float(r.e_d()[-1]), float(r.shape_error()[-1])


def true_polygon(r: SwarmRun) -> bool:
    return max(final(r)) < 0.05


def converged_at(r: SwarmRun, thr: float = 0.05) -> float | None:
    """First time from which E_D < thr and shape error < thr hold to the end, or None."""
    return mt.convergence_time(r.t, np.maximum(r.e_d(), r.shape_error()), thr)


# Measured in process (the polygon scenario: hostsim's motors, bodies, sensors), 8 robots, the
# scenario's random 4 m x 4 m starts, seeds 0..9 (tests/rf_harness.py's kinematic figures, which
# docs/rf-polygon.md quotes for 300 starts, were: 81/100 false without avoidance, all true with):
#   avoidance=False, 30 s: 10 of 10 false formations (harness: 9 of 10), E_D 0.115..0.211, shape
#     error >= 1.007 (none folded: E_D > 0.05 in each);
#   avoidance on: 10/10 true octagons, converged at 7.0..17.5 s (median 10.9 s; harness seeds
#     0..299: median 9.3 s, max 21.8 s), closest approach 0.400 m (harness 0.400 m), no collision.
FALSE_SEEDS = range(10)


@pytest.mark.slow
def test_false_formations_without_avoidance_and_none_with_it():
    without = [closed_loop(8, s, {"avoidance": False}, t_max_s=30.0, still_s=3.0) for s in FALSE_SEEDS]
    false = [r for r in without if final(r)[1] > 0.05]
    assert len(false) >= 6, [final(r) for r in without]
    for r in false:   # the metrics catch each one; the edges alone do not look converged
        assert not true_polygon(r) and final(r)[0] > 0.05
    with_av = [closed_loop(8, s, {}, t_max_s=60.0) for s in FALSE_SEEDS]
    for s, r in zip(FALSE_SEEDS, with_av):
        assert true_polygon(r), (s, final(r))
        assert converged_at(r) is not None and converged_at(r) < 40.0
        assert r.min_pair_m().min() > 2 * GEO.body_radius_m
        assert r.metrics()[0]["collisions"] == 0
        assert not (final(r)[0] < 0.05 < final(r)[1])                    # not folded


@pytest.mark.parametrize("n,seeds,t_max", [(3, (0, 1), 30), (4, (0, 1, 2), 30), (5, (0, 1, 2), 30),
                                           (6, (0, 1), 40), (7, (0, 1), 40), (9, (0, 1), 60),
                                           (10, (0, 1), 60), (11, (0,), 90), (12, (0, 1), 120)])
def test_converges_for_n(n, seeds, t_max):
    for s in seeds:
        r = closed_loop(n, s, {}, t_max_s=t_max, stop_e_d=0.04, stop_shape=0.04)
        assert true_polygon(r), (n, s, final(r))
        assert r.min_pair_m().min() > 2 * GEO.body_radius_m and r.metrics()[0]["collisions"] == 0


def test_true_polygon_start_stays():
    n = 8
    poses = np.zeros((n, 3))
    poses[:, :2] = np.array(F.polygon_positions(n, D)) - np.array(F.polygon_positions(n, D)).mean(axis=0)
    poses[:, 2] = np.linspace(0, 6, n)
    r = closed_loop(n, 0, {}, poses=poses, t_max_s=20.0, stop_e_d=None)
    shape = r.shape_error()
    # The seed's large initial d_a (0.35 n d = 2.8 m > d_3 = 2.41 m) repels the i±3 pairs
    # until the adaptation has shrunk it: a short transient (measured peak 0.088 at 0.2 s).
    assert shape.max() < 0.15 and shape[30:].max() < 0.05 and shape[-1] < 0.01
    assert all(a.avoid.d_a < F.shortest_unconnected_length(n, D) for a in r.apps)


@pytest.mark.parametrize("params", [{"speed_law": "energy"}, {"heading_mode": "angle_sum"}])
def test_seed_options_also_converge(params):
    r = closed_loop(5, 0, params, t_max_s=40.0, stop_e_d=0.02, stop_shape=0.02)
    assert true_polygon(r), final(r)


# ----------------------------------------------------------------------------------------
# target input (goal beacon 0, seed eqs. 59-61, Table 2)
# ----------------------------------------------------------------------------------------
def gobs(neighbours=(), goals=(), **kw) -> Observation:
    o = obs(neighbours, **kw)
    o.goals = [tuple(map(float, g)) for g in goals]
    return o


def test_target_off_by_default_ignores_beacons():
    assert RfPolygon.DEFAULTS["target"] is False
    view = polygon_view(8, 0, scale={1: 1.2})
    plain = make(0, 8).step(obs(view))
    app = make(0, 8)
    seen = app.step(gobs(view, goals=[(3.0, 0.7)]))
    assert seen == plain and not app.target_active and app.u_target == (0.0, 0.0)


def test_target_turns_toward_the_beacon_when_free_and_is_off_near_obstacles():
    p = RfPolygon.DEFAULTS
    pull = p["target_k"] * p["target_ramp_m"]          # 0.5 move 2 k_t rho, rho saturated
    for heading in ("own", "centroid"):
        # Robot 0 of a pair at rest (neighbour at exactly d): only the target term acts.
        app = make(0, 2, target=True, target_heading=heading, **NO_SLEW)
        cmd = app.step(gobs([(1, 1.0, math.pi)], goals=[(6.0, 1.0)]))
        assert app.mode == MODE_FREE and app.target_active
        if heading == "own":                           # the seed's Delta theta_tgt = phi_it
            assert app.u == pytest.approx((pull * math.cos(1.0), pull * math.sin(1.0)))
        else:                                          # from the centroid (0.5 m behind)
            want = math.atan2(6.0 * math.sin(1.0), 6.0 * math.cos(1.0) + 0.5)
            assert math.atan2(app.u[1], app.u[0]) == pytest.approx(want)
            assert math.hypot(*app.u) == pytest.approx(pull)
        assert cmd.omega_rad_s > 0 and cmd.v_mps > 0   # turns left, toward the beacon
        right = make(0, 2, target=True, target_heading=heading).step(gobs([(1, 1.0, math.pi)],
                                                                         goals=[(6.0, -1.0)]))
        assert right.omega_rad_s < 0
    # Table 2: an obstacle beam inside R switches the target off (only the obstacle acts).
    prox = [0.5] * 8
    prox[4] = 0.2                                      # behind, inside R, outside collision
    app = make(0, 2, target=True)
    app.step(gobs([(1, 1.0, math.pi)], goals=[(6.0, 1.0)], prox=prox))
    ref = make(0, 2)
    ref.step(obs([(1, 1.0, math.pi)], prox=prox))
    assert app.mode == MODE_OBSTACLE and not app.target_active and app.u == ref.u
    prox[4] = 0.05                                     # collision: off as well
    app = make(0, 2, target=True)
    app.step(gobs([(1, 1.0, math.pi)], goals=[(6.0, 1.0)], prox=prox))
    assert app.mode == MODE_COLLISION and not app.target_active
    prox[4] = 0.45                                     # beyond R: on again
    app = make(0, 2, target=True)
    app.step(gobs([(1, 1.0, math.pi)], goals=[(6.0, 1.0)], prox=prox))
    assert app.mode == MODE_FREE and app.target_active


def test_target_ramp_front_stop_goal_zero_and_seed_options():
    p = RfPolygon.DEFAULTS
    k_t, r0 = p["target_k"], p["target_stop_m"]
    # "front": the pull follows the NEAREST robot's range to the target (here the neighbour,
    # 0.5 m closer than this robot), ramping from 0 at r_0.
    app = make(0, 2, target=True, target_heading="own")
    app.step(gobs([(1, 1.0, 0.0)], goals=[(1.8, 0.0)]))   # neighbour 0.8 m from the target
    assert app.u_target == pytest.approx((k_t * (0.8 - r0), 0.0))
    app = make(0, 2, target=True, target_heading="own")
    app.step(gobs([(1, 1.0, 0.0)], goals=[(1.5, 0.0)]))   # neighbour 0.5 m < r_0: stop
    assert not app.target_active and app.u == pytest.approx((0.0, 0.0))
    # "own": this robot's range, r_0 = circumradius + margin (n = 2: d / 2 + margin).
    own = make(0, 2, target=True, target_ref="own", target_heading="own")
    own.step(gobs([(1, 1.0, 0.0)], goals=[(1.5, 0.0)]))
    r0_own = 0.5 * D + p["target_standoff_margin_m"]
    assert own.u_target == pytest.approx((k_t * (1.5 - r0_own), 0.0))
    # Goal 0 only: the first beacon is used; a malformed first beacon means no target.
    app = make(0, 2, target=True, target_heading="own")
    app.step(gobs([(1, 1.0, math.pi)], goals=[(6.0, -0.5), (3.0, 0.5)]))
    assert math.atan2(app.u[1], app.u[0]) == pytest.approx(-0.5)
    for bad in ([(float("nan"), 0.5), (3.0, 0.5)], [(-1.0, 0.0)], [(3.0, float("inf"))]):
        app = make(0, 2, target=True)
        app.step(gobs([(1, 1.0, math.pi)], goals=bad))
        assert not app.target_active
    app = make(0, 2, target=True)
    app.step(gobs([(1, 1.0, math.pi)], goals=[]))
    assert not app.target_active
    # Seed eq. 61 (angle_sum): the heading error is 0.5 phi_it; eq. 60 (energy law): the speed
    # gets 0.5 move E_t, E_t = k_t rho^2.
    cmd = make(0, 2, target=True, target_heading="own", heading_mode="angle_sum", **NO_SLEW).step(
        gobs([(1, 1.0, math.pi)], goals=[(6.0, 1.0)]))
    assert cmd.omega_rad_s == pytest.approx(p["turn_gain_per_s"] * 0.5)
    cmd = make(0, 2, target=True, target_heading="own", speed_law="energy", **NO_SLEW).step(
        gobs([(1, 1.0, math.pi)], goals=[(6.0, 0.0)]))
    rho = p["target_ramp_m"]
    assert cmd.v_mps == pytest.approx(p["energy_speed_gain"] * 0.5 * k_t * rho * rho)
    with pytest.raises(ValueError):
        make(0, 2, target_ref="middle")
    with pytest.raises(ValueError):
        make(0, 2, target=1)


# Measured in process (the polygon scenario, no arena walls), 8 robots, the random 4 m x 4 m
# starts (centroid ~ (0, 0)), beacon at (8, 0) sensed from 50 m, target on from t = 0, defaults:
# (tests/rf_harness.py, seeds 0..19, had: formed by 17.2 s, shape error moving <= 0.041, centroid
# >= 4.71 m closer at 30 s, stops with the nearest robot 0.60 m from the beacon, centroid
# 1.67..1.91 m from it, closest pair 0.395 m). The same bounds hold on the product for seeds 0..3.
@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_octagon_forms_and_translates_to_the_beacon(seed):
    goal = np.array([8.0, 0.0])
    r = closed_loop(8, seed, {"target": True}, t_max_s=50.0, stop_e_d=None,
                    cli={"world.arena": "none", "world.goals": [{"position": list(goal)}],
                         "sensors.goal.range_m": 50.0})
    shape, e_d = r.shape_error(), r.e_d()
    cent = r.poses[:, :, :2].mean(axis=1)
    goal_dist = np.linalg.norm(cent - goal, axis=1)
    nearest = np.linalg.norm(r.poses[:, :, :2] - goal, axis=2).min(axis=1)
    ok = np.flatnonzero((shape < 0.05) & (e_d < 0.05))
    assert len(ok) and r.t[ok[0]] < 25.0                         # it forms first...
    moving = shape[ok[0] + 20:]                                  # ...and keeps its shape moving
    assert moving.max() < 0.08, moving.max()
    k30 = int(np.searchsorted(r.t, 30.0))
    assert goal_dist[0] - goal_dist[k30] > 4.0                   # translated toward the beacon
    assert nearest.min() > 0.5                                   # nobody runs over the beacon
    assert 1.3 < goal_dist[-1] < 2.3 and nearest[-1] < 0.8       # settled in front of it
    assert true_polygon(r) and r.min_pair_m().min() > 2 * GEO.body_radius_m
    assert r.metrics()[0]["collisions"] == 0

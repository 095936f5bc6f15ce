"""Tests of the ap-polygon app (seed 000, Absolute Position algorithm): unit tests of the law on
fixed observations, and formation runs of the built-in ``ap-polygon`` scenario in process
(tools.inprocess.run_swarm: hostsim's motors, bodies, localisation, sensors and radio, with the
radio's delay and loss as ``--delay``/``--loss`` set them)."""
from __future__ import annotations

import math
import random
import struct
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))    # repo root, for firmware_py
from firmware_py import formation as F  # noqa: E402
from firmware_py.app import APPS, Geometry, Neighbour, Observation  # noqa: E402
from firmware_py.apps.ap_polygon import ApPolygon, decode_state, encode_state  # noqa: E402
from tools import metrics as mt  # noqa: E402
from tools.inprocess import Settled, SwarmRun, run_swarm  # noqa: E402

GEO = Geometry()
BARE = {"governor": False, "wheel_accel_rad_s2": 0.0}     # the law's own output
V_MAX = 0.6 * 12.5 * 0.06
RAW = {**BARE, "v_max_frac": 1e3}                          # ... without the speed cap


def make(robot_id=0, n=3, **params) -> ApPolygon:
    return ApPolygon(robot_id, n, params, GEO, random.Random(0))


def obs(pose=(0.0, 0.0, 0.0), others=(), neighbours=(), prox=None, t_s=0.0, radio=None):
    """others: (id, x, y, E_local) broadcasts received this tick."""
    rx = [(j, encode_state(x, y, e)) for j, x, y, e in others] if radio is None else radio
    return Observation(t_s=t_s, dt_s=0.1, pose=pose, radio=rx,
                       neighbours=[Neighbour(j, r, b) for j, r, b in neighbours],
                       proximity_m=list(prox or [0.5] * 8), proximity_max_m=0.5)


def run_polygon(n, seed, delay_ms=0.0, loss=0.0, t_max=60.0, cli=None) -> SwarmRun:
    """The ap-polygon scenario (its localisation noise 0.01 m / 0.01 rad, hostsim's motors) with n
    robots and run seed ``seed``; radio ``delay_ms`` and ``loss`` as --delay/--loss set them. Stops
    once E_D and shape error have stayed below 0.01 for 2 s."""
    edges = F.polygon_edges(n)
    desired = np.array([F.polygon_desired_distance(n, 1.0, i, j) for i, j in edges])
    shape = np.array(F.polygon_positions(n, 1.0))

    def worst(sim):
        e = mt.formation_error_series(sim.poses[None], edges, desired)[0]
        return max(e, mt.shape_error(sim.poses[:, :2], shape, 1.0))
    keys = {"run.robots": n, "run.seed": seed, "run.duration_s": t_max,
            "faults.radio.delay_ms": float(delay_ms), "faults.radio.loss": float(loss), **(cli or {})}
    return run_swarm("ap-polygon", keys, stop=Settled(worst, 0.01, 2.0, 10.0))


def converged_at(r: SwarmRun, thr: float = 0.05):
    return mt.convergence_time(r.t, np.maximum(r.e_d(), r.shape_error()), thr)


def ends(r: SwarmRun):
    return float(r.e_d()[-1]), float(r.shape_error()[-1])


# --------------------------------------------------------------------------- parameters, radio
def test_registered_and_validated():
    assert APPS["ap-polygon"] is ApPolygon
    with pytest.raises(ValueError, match="did you mean 'edge_m'"):
        make(edge=1.0)
    with pytest.raises(ValueError):
        make(target_ref="furthest")
    with pytest.raises(ValueError, match="target_xy"):
        make(target_xy=[1.0])
    with pytest.raises(ValueError):
        make(robot_id=3, n=3)


def test_payload_round_trip_and_size():
    p = encode_state(1.5, -2.25, 0.75)
    assert len(p) == 13 <= 40
    assert decode_state(p) == pytest.approx((1.5, -2.25, 0.75))
    assert decode_state(struct.pack("<Bfff", 0x41, 0, 0, -1.0)) is None        # negative energy
    assert decode_state(struct.pack("<Bfff", 0x46, 0, 0, 1.0)) is None         # flores' tag
    assert decode_state(struct.pack("<Bfff", 0x41, math.inf, 0, 1.0)) is None
    assert encode_state(0.0, 0.0, 1e60) is not None                             # clamped


@given(st.lists(st.tuples(st.integers(-3, 6), st.binary(max_size=45)), max_size=6))
def test_malformed_payloads_are_ignored(items):
    app = make(**BARE)
    items = list(items) + [(1, b""), (1, "str"), (None, b"x"), 5, (1, 2, 3), (1, None),
                           (1, struct.pack("<Bfff", 0x41, math.nan, 0, 0)),
                           (1, struct.pack("<fff", 1, 2, 3)), (0, encode_state(1, 1, 1))]
    cmd = app.step(obs(radio=items))
    assert math.isfinite(cmd.v_mps) and math.isfinite(cmd.omega_rad_s)
    for j in range(3):
        if app._rx_t[j] > -math.inf:
            assert math.isfinite(app._rx_x[j]) and math.isfinite(app._rx_y[j])
            assert app._rx_e[j] >= 0.0
    assert app._rx_t[0] == -math.inf


def test_total_energy_and_timeout():
    app = make(**BARE)
    app.step(obs(others=[(1, 2.0, 0.0, 2.0), (2, 1.0, 1.0, 4.0)]))
    assert app.e_local == pytest.approx(1.0 + (math.sqrt(2) - 1.0) ** 2)   # k (r - d)^2
    assert app.e_total == pytest.approx((app.e_local + 6.0) / 2.0)
    app.step(obs(t_s=2.0))
    assert app.n_known == 1 and app.e_total == 0.0


def test_no_pose_stops_and_stays_silent():
    app = make(**BARE)
    cmd = app.step(obs(pose=None, others=[(1, 2.0, 0.0, 1.0)]))
    assert (cmd.v_mps, cmd.omega_rad_s, cmd.radio) == (0.0, 0.0, None)


# --------------------------------------------------------------------------- the law
def test_consensus_weight():
    app = make()
    fx, fy, e = app.consensus(0.0, 0.0, 3.0, 4.0, 1)        # r = 5, d = 1
    assert (fx, fy) == pytest.approx((2 * 4 / 5 * 3, 2 * 4 / 5 * 4))
    assert e == pytest.approx(16.0)
    assert app.consensus(0.0, 0.0, 0.5, 0.0, 1)[0] == pytest.approx(-1.0)
    assert app.consensus(0.0, 0.0, 0.0, 0.0, 1) == (0.0, 0.0, 0.0)


@pytest.mark.parametrize("th", [0.0, 0.7, -2.0])
def test_pulls_toward_a_far_neighbour_and_repels_a_close_one(th):
    for xj, sign in ((3.0, 1.0), (0.5, -1.0)):
        app = make(**BARE)
        cmd = app.step(obs(pose=(0.0, 0.0, th), others=[(1, xj, 0.0, 0.0)]))
        ux, uy = app.u
        assert sign * ux > 0.0 and abs(uy) < 1e-9
        assert math.hypot(ux, uy) == pytest.approx(min(abs(2 * (xj - 1.0)), V_MAX))
        # Off-axis tracking: the point 0.15 m ahead moves at u.
        vx = cmd.v_mps * math.cos(th) - 0.15 * cmd.omega_rad_s * math.sin(th)
        vy = cmd.v_mps * math.sin(th) + 0.15 * cmd.omega_rad_s * math.cos(th)
        np.testing.assert_allclose((vx, vy), (ux, uy), atol=1e-9)


def test_obstacle_repels_and_robot_hits_are_not_obstacles():
    prox = [0.1] + [0.5] * 7                                 # a hit straight ahead
    app = make(**BARE)
    app.step(obs(prox=prox))
    assert app.u[0] == pytest.approx(-min(2 * 5.0 * 0.26, V_MAX)) and abs(app.u[1]) < 1e-9
    # The same hit on a robot seen 0.46 m ahead: only the safety repulsion remains.
    app = make(**BARE)
    app.step(obs(prox=prox, neighbours=[(1, 0.46, 0.0)]))
    assert app.u[0] == pytest.approx(2 * 1.0 * (0.46 - 0.55))
    app = make(proximity_ignore_robots=False, **BARE)
    app.step(obs(prox=prox, neighbours=[(1, 0.46, 0.0)]))
    assert app.u[0] < -0.4


def test_keep_right_sidesteps_a_blocking_robot():
    """The formation pulls robot 0 through robot 1 (0.45 m ahead) to robot 2: the approach
    part of u is turned to the right instead."""
    app = make(**BARE)
    app.step(obs(others=[(2, 4.0, 0.0, 0.0)], neighbours=[(1, 0.45, 0.0)]))
    assert app.u[1] < 0.0 and abs(app.u[1]) > abs(app.u[0])


def test_temporary_link_repels_an_unconnected_robot():
    n = 8
    pts = F.polygon_positions(n, 1.0)
    others = [(j, *pts[j], 0.0) for j in range(1, n) if j != 4]
    base = make(0, n, avoidance=False, **RAW)
    base.step(obs(pose=(*pts[0], 0.0), others=others + [(4, pts[0][0] - 1.0, pts[0][1], 0.0)]))
    app = make(0, n, chirality=False, **RAW)
    app.step(obs(pose=(*pts[0], 0.0), others=others + [(4, pts[0][0] - 1.0, pts[0][1], 0.0)]))
    assert app.avoid.d_a == pytest.approx(0.35 * n)          # a_0 = 0.35 n d
    # Links to every unconnected robot (3, 4, 5) closer than d_a: sum 2 k_a (r - d_a) e_0j.
    x0 = np.array(pts[0])
    want = np.zeros(2)
    for q in (np.array(pts[3]), np.array(pts[5]), x0 - [1.0, 0.0]):
        r = np.hypot(*(q - x0))
        want += 2 * (r - app.avoid.d_a) * (q - x0) / r
    pull = np.array(app.u) - np.array(base.u)
    np.testing.assert_allclose(pull, want, atol=1e-5)
    assert pull[0] > 0.0                                      # away from robot 4 (at -x)


def test_chirality_pulls_a_mirrored_robot_back():
    n = 8
    pts = np.array(F.polygon_positions(n, 1.0))
    a, b = pts[n - 1], pts[1]
    e = (b - a) / np.hypot(*(b - a))
    foot = a + np.dot(pts[0] - a, e) * e
    mirrored = 2 * foot - pts[0]                               # robot 0 folded inward
    others = [(j, *pts[j], 0.0) for j in range(1, n)]
    off = make(0, n, chirality=False, **RAW)
    off.step(obs(pose=(*mirrored, 0.0), others=others))
    on = make(0, n, **RAW)
    on.step(obs(pose=(*mirrored, 0.0), others=others))
    assert on.sigma == -on.majority != 0
    pull = np.array(on.u) - np.array(off.u)
    np.testing.assert_allclose(pull, 2 * 1.0 * (pts[0] - mirrored), atol=1e-5)   # 2 k_c (q - x)


def test_target_term_translates():
    app = make(target_xy=[10.0, 0.0], **BARE)
    pts = F.polygon_positions(3, 1.0)
    app.step(obs(pose=(*pts[0], 0.0), others=[(1, *pts[1], 0.0), (2, *pts[2], 0.0)]))
    assert app.u == pytest.approx((0.15, 0.0), abs=1e-6)      # capped at target_speed_mps


def test_target_from_goal_beacon_is_placed_with_the_own_pose_and_remembered():
    app = make(target=True, **BARE)
    pts = F.polygon_positions(3, 1.0)
    o = obs(pose=(*pts[0], math.pi / 2), others=[(1, *pts[1], 0.0), (2, *pts[2], 0.0)])
    o.goals = [(10.0, -math.pi / 2)]               # 10 m to the robot's right: world +x
    app.step(o)
    assert app._target == pytest.approx((pts[0][0] + 10.0, pts[0][1]), abs=1e-9)
    assert app.u == pytest.approx((0.15, 0.0), abs=1e-6)
    o.goals = []                                   # out of sight: the world target is kept
    app.step(o)
    assert app.u == pytest.approx((0.15, 0.0), abs=1e-6)
    with pytest.raises(ValueError, match="not both"):
        make(target=True, target_xy=[1.0, 2.0])


# --------------------------------------------------------------------------- dynamics
@pytest.mark.parametrize("seed", range(8))
def test_octagon_from_random_starts(seed):
    res = run_polygon(8, seed, t_max=40.0)
    t = converged_at(res)
    assert t is not None and t < 30.0, (t, ends(res))
    assert res.metrics()[0]["collisions"] == 0


@pytest.mark.parametrize("delay_ms,loss", [(500.0, 0.0), (0.0, 0.2)])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_octagon_with_radio_delay_and_loss(seed, delay_ms, loss):
    """0.5 s extra radio delay, or 20 % loss per copy."""
    res = run_polygon(8, seed, delay_ms=delay_ms, loss=loss, t_max=60.0)
    assert converged_at(res) is not None, ends(res)
    m = res.metrics()[0]
    assert m["collisions"] == 0
    if loss:
        radio = m["links"]["radio"]
        assert 0.15 < radio["dropped"] / (radio["dropped"] + radio["delivered"]) < 0.25, radio


def test_triangle_with_half_second_delay():
    """Seed 000 Table 3b: 3 robots, 0.5 s communication delay, about 9 s (ours in docs)."""
    times = [converged_at(run_polygon(3, seed, delay_ms=500.0, t_max=30.0)) for seed in range(5)]
    assert all(t is not None and t < 15.0 for t in times), times


def test_octagon_with_exact_localisation():
    """The scenario's localisation noise (0.01 m, 0.01 rad) off: it converges as well."""
    res = run_polygon(8, 0, t_max=60.0, cli={"sensors.pose.position_noise_m": 0.0,
                                             "sensors.pose.heading_noise_rad": 0.0})
    assert converged_at(res) is not None, ends(res)
    assert res.metrics()[0]["collisions"] == 0

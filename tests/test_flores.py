"""Tests of the flores app (seed 002, Flores-Resendiz et al.): unit tests of the law on fixed
observations, and the seed's four-robot experiment as the flores-four scenario in process
(tools.inprocess.run_swarm: hostsim's motors, bodies, localisation and radio)."""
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
from firmware_py.app import APPS, Geometry, Neighbour, Observation  # noqa: E402
from tools import metrics as mt  # noqa: E402
from tools.inprocess import SwarmRun, run_swarm  # noqa: E402
from firmware_py.apps.flores import (SEED_NEIGHBOURS, SEED_OFFSETS, Flores,  # noqa: E402
                                     decode_pose, encode_pose)

GEO = Geometry()
S3 = math.sqrt(3.0)
L = 1.5
# The decoded seed formation (ALGORITHMS.md), 0-based: R3 (our 2) apex at the origin.
SHAPE = np.array([[0.75, -L * S3 / 2], [0.0, -L / S3], [0.0, 0.0], [-0.75, -L * S3 / 2]])
ALL_PAIRS = [(i, j) for i in range(4) for j in range(i + 1, 4)]
SEED_STARTS = np.array([[-1.0, 1.0], [1.0, -1.0], [-1.0, -1.0], [1.0, 1.0]])
BARE = {"governor": False, "wheel_accel_rad_s2": 0.0,    # the law alone (plus the wheel cap)
        "wheel_speed_frac": 1.0}                           # (the scenario sets 0.5)
SEEDLIKE = {**BARE, "guard_m": 0.0}                        # ... and the seed's delta_ij
APP_DEFAULTS = {"wheel_speed_frac": 1.0, "guard_m": 0.1}  # the app's, not the scenario's
# Closed-loop bounds on hostsim's motors, measured 18.0 s and 0.414 m (the kinematic harness,
# wheels without lag: 16.1 s, 0.54 m, bound 0.52): the lagging, acceleration-limited wheels let
# the points close further before the repulsion turns them, as in docs/flores.md.
SEEDLIKE_CONV_S, SEEDLIKE_MIN_ALPHA_M = 20.0, 0.40
NOISE_MIN_ALPHA_M = 0.36                  # measured 0.386 m (harness without motor lag: bound 0.40)


def make(robot_id=0, n=4, **params) -> Flores:
    return Flores(robot_id, n, params, GEO, random.Random(0))


def obs(pose=(0.0, 0.0, 0.0), neighbours=(), radio=(), t_s=0.0):
    return Observation(t_s=t_s, dt_s=0.1, pose=pose, radio=list(radio),
                       neighbours=[Neighbour(j, r, b) for j, r, b in neighbours])


def pose_msg(x, y, th=0.0):
    return encode_pose(x, y, th)


def body_to_world(v, w, th, ell=0.15):
    """A(theta) (v, w): the off-axis point's velocity."""
    return (v * math.cos(th) - ell * w * math.sin(th), v * math.sin(th) + ell * w * math.cos(th))


# --------------------------------------------------------------------------- parameters
def test_registered_and_defaults_are_the_seeds():
    assert APPS["flores"] is Flores
    d = Flores.DEFAULTS
    assert (d["mu_mps"], d["d_m"], d["epsilon_per_s"], d["ell_m"], d["formation_scale_m"]) == \
        (0.5, 0.65, 2.5, 0.15, 1.5)
    assert d["neighbours"] == [[2], [0, 2], [0, 3], [1]]       # seed N1={3}, N2={1,3}, ...


def test_epsilon_condition():
    app = make()
    assert app.epsilon_min == pytest.approx(2 * 0.5 / 0.65)
    assert 2.5 > app.epsilon_min                                # the seed's values satisfy it
    with pytest.raises(ValueError, match="2 mu / d"):
        make(epsilon_per_s=1.5)
    make(epsilon_per_s=1.5, enforce_epsilon_condition=False)    # allowed when asked


def test_bad_params_rejected():
    with pytest.raises(ValueError, match="did you mean 'mu_mps'"):
        make(mu_mp=0.5)
    with pytest.raises(ValueError):
        make(saturation="cubic")
    with pytest.raises(ValueError, match="one entry per robot"):
        make(n=3)
    with pytest.raises(ValueError, match="bad neighbour id"):
        make(neighbours=[[0], [0], [0], [0]])
    with pytest.raises(ValueError, match="offsets"):
        make(offsets=[[[0, 0], [1, 1]], [], [], []])


def test_seed_offsets_close_into_the_triangle():
    """Every c_ji (R_i relative to R_j) matches the decoded positions: side 1.5, centroid."""
    for i, (nbrs, offs) in enumerate(zip(SEED_NEIGHBOURS, SEED_OFFSETS)):
        for j, c in zip(nbrs, offs):
            np.testing.assert_allclose(SHAPE[i] - SHAPE[j], L * np.array(c), atol=1e-12)
    dist = {p: np.hypot(*(SHAPE[p[0]] - SHAPE[p[1]])) for p in ALL_PAIRS}
    for p, dd in dist.items():
        assert dd == pytest.approx(L / S3 if 1 in p else L)


# --------------------------------------------------------------------------- the law
@given(st.floats(-50, 50))
def test_phi_is_a_unit_saturation(x):
    for sat in ("tanh", "sat"):
        f = make(saturation=sat).phi(x)
        assert -1.0 <= f <= 1.0
        assert f * x >= 0.0 and (f != 0.0 or x == 0.0)


@given(st.floats(-0.74, 0.74), st.floats(-0.74, 0.74))
def test_focus_repels_and_turns_counter_clockwise(rx, ry):
    app = make()
    r2 = rx * rx + ry * ry
    fx, fy = app.focus(rx, ry)
    if r2 > 0.75 ** 2 or r2 < 1e-6:
        assert (fx, fy) == (0.0, 0.0) or r2 < 1e-6
        return
    # Seed eq. 8 literally: beta = -eps [p - q; p + q] with (p, q) = z_j - z_i = -r.
    p, q = -rx, -ry
    assert (fx, fy) == pytest.approx((-2.5 * (p - q), -2.5 * (p + q)))
    assert fx * rx + fy * ry == pytest.approx(2.5 * r2)          # away from j ...
    assert rx * fy - ry * fx == pytest.approx(2.5 * r2)          # ... and counter-clockwise
    assert math.hypot(fx, fy) == pytest.approx(2.5 * math.sqrt(2.0 * r2))


def test_focus_switches_at_d_plus_guard():
    assert make().focus(0.74, 0.0) != (0.0, 0.0)
    assert make().focus(0.76, 0.0) == (0.0, 0.0)
    assert make(guard_m=0.0).focus(0.66, 0.0) == (0.0, 0.0)
    assert make(guard_m=0.0).focus(0.64, 0.0) != (0.0, 0.0)


@settings(max_examples=60)
@given(st.floats(-math.pi, math.pi), st.floats(-0.3, 0.3), st.floats(-0.3, 0.3))
def test_off_axis_inverse_tracks_gamma(th, ex, ey):
    """Robot 0 (R1) listens to robot 2 (R3): z_0* = z_2 + c_31. With the drive off, the
    commanded twist moves the off-axis point at gamma = -mu tanh(z_0 - z_0*) (seed eqs. 5, 24)."""
    app = make(**BARE)
    c31 = L * np.array([0.5, -S3 / 2])
    z_target = np.array([2.0, 1.0]) + 0.15 * np.array([1.0, 0.0]) + c31   # robot 2 heading 0
    z0 = z_target + [ex, ey]
    pose = (z0[0] - 0.15 * math.cos(th), z0[1] - 0.15 * math.sin(th), th)
    cmd = app.step(obs(pose, radio=[(2, pose_msg(2.0, 1.0, 0.0))]))
    gamma = -0.5 * np.tanh([ex, ey])
    np.testing.assert_allclose(app.gamma, gamma, atol=1e-9)
    np.testing.assert_allclose(body_to_world(cmd.v_mps, cmd.omega_rad_s, th), gamma, atol=1e-6)
    assert decode_pose(cmd.radio) == pytest.approx(pose, abs=1e-5)


def test_gamma_saturates_at_mu_per_component():
    app = make(**BARE)
    cmd = app.step(obs((50.0, -40.0, 0.3), radio=[(2, pose_msg(0.0, 0.0))]))
    assert app.gamma == pytest.approx((-0.5, 0.5), abs=1e-9)
    v, w = cmd.v_mps, cmd.omega_rad_s
    top = max(abs(v - 0.14 * w), abs(v + 0.14 * w)) / 0.06
    assert top <= 12.5 + 1e-9


def test_beta_from_range_and_bearing_is_frame_invariant():
    """A robot straight ahead at 0.5 m (heading unknown): beta in the world frame is the
    same whatever our heading, and pushes back and to the right of the line to it (the focus
    turns the pair counter-clockwise)."""
    out = []
    for th in (0.0, 1.0, -2.5):
        app = make(n=2, neighbours=[[], []], offsets=[[], []], **BARE)
        app.step(obs((0.0, 0.0, th), neighbours=[(1, 0.5, 0.0)]))
        c, s = math.cos(-th), math.sin(-th)
        bx, by = app.beta
        out.append((c * bx - s * by, s * bx + c * by))           # back into the body frame
        assert app.n_close == 1
    np.testing.assert_allclose(out, [out[0]] * 3, atol=1e-12)
    bx, by = out[0]
    r = (0.15 - 0.5, 0.0)                                        # z_i - z_j, j seen as a centre
    assert (bx, by) == pytest.approx((2.5 * r[0], 2.5 * r[0]))
    assert bx < 0.0 and by < 0.0


def test_neighbour_heading_enters_its_point():
    """With a fresh broadcast heading, z_j = p_j + ell h_j (relative to our heading)."""
    app = make(n=2, neighbours=[[], []], offsets=[[], []], **BARE)
    app.step(obs((0.0, 0.0, 0.0), neighbours=[(1, 0.8, 0.0)],
                 radio=[(1, pose_msg(0.8, 0.0, math.pi))]))      # facing us: z_j at 0.65
    assert app.n_close == 1
    assert app.beta == pytest.approx((2.5 * (0.15 - 0.65), 2.5 * (0.15 - 0.65)))
    app2 = make(n=2, neighbours=[[], []], offsets=[[], []], **BARE)
    app2.step(obs((0.0, 0.0, 0.0), neighbours=[(1, 0.8, 0.0)],
                  radio=[(1, pose_msg(0.8, 0.0, 0.0))]))         # facing away: z_j at 0.95
    assert app2.n_close == 0


def test_radio_fallback_and_no_pose():
    app = make(n=2, neighbours=[[1], [0]], offsets=[[[1, 0]], [[-1, 0]]], **BARE)
    app.step(obs((0.0, 0.0, 0.0), radio=[(1, pose_msg(0.3, 0.0, 0.0))]))   # not seen by R&B
    assert app.n_close == 1
    app = make(n=2, neighbours=[[1], [0]], offsets=[[[1, 0]], [[-1, 0]]], **BARE)
    cmd = app.step(obs(None, neighbours=[(1, 0.4, 0.0)], radio=[(1, pose_msg(5.0, 5.0))]))
    assert cmd.radio is None and app.gamma == (0.0, 0.0) and app.z_star is None
    assert cmd.v_mps < 0.0                                        # still backs off the robot


def test_stale_neighbours_are_dropped():
    app = make(**BARE)
    app.step(obs((0.0, 0.0, 0.0), radio=[(2, pose_msg(3.0, 0.0))], t_s=0.0))
    assert app.z_star is not None
    app.step(obs((0.0, 0.0, 0.0), t_s=1.5))
    assert app.z_star is None and app.gamma == (0.0, 0.0)


def test_governor_and_slew():
    app = make(n=2, neighbours=[[1], [0]], offsets=[[[3, 0]], [[-3, 0]]])
    # Robot 1 is 0.42 m ahead and robot 0 wants to be 4.5 m beyond it: the governor holds
    # the closing speed down, the slew limit the first step.
    cmd = app.step(obs((0.0, 0.0, 0.0), neighbours=[(1, 0.42, 0.0)],
                       radio=[(1, pose_msg(0.42, 0.0, math.pi))]))
    assert app.drive.governed and 0.0 < app.drive.v_fwd < 0.1
    assert cmd.v_mps <= app.drive.v_fwd + 1e-12
    assert cmd.v_mps <= 25.0 * 0.1 * 0.06 + 1e-9                 # one tick of wheel slew


@given(st.lists(st.tuples(st.integers(-3, 6), st.binary(max_size=45)), max_size=6))
def test_malformed_payloads_are_ignored(items):
    app = make(**BARE)
    items = list(items) + [(1, b""), (1, b"\x46" + b"\xff" * 12), (1, struct.pack("<fff", 1, 2, 3)),
                           (1, struct.pack("<Bfff", 0x41, 1, 2, 3)), (1, "text"), (None, b"x"),
                           ("a", pose_msg(1, 1)), (1, None), 7, (1, 2, 3),
                           (0, pose_msg(9.0, 9.0)), (9, pose_msg(9.0, 9.0))]
    cmd = app.step(obs((0.0, 0.0, 0.0), radio=items))
    assert math.isfinite(cmd.v_mps) and math.isfinite(cmd.omega_rad_s)
    for j in range(4):
        if app._rx_t[j] > -math.inf:                              # only a well-formed pose
            assert all(math.isfinite(v) for v in (app._rx_x[j], app._rx_y[j], app._rx_th[j]))
    assert app._rx_t[0] == -math.inf                              # never its own id


def test_payload_is_small_and_round_trips():
    p = encode_pose(1.25, -2.5, 3.0)
    assert len(p) == 13 <= 40
    assert decode_pose(p) == pytest.approx((1.25, -2.5, 3.0))
    assert decode_pose(struct.pack("<Bfff", 0x46, math.nan, 0, 0)) is None
    assert encode_pose(1e39, 0.0, 0.0) is None


# --------------------------------------------------------------------------- dynamics
# The flores-four scenario in process (tools.inprocess.run_swarm): hostsim's motors (lag and
# acceleration limit, always on), bodies, walls of the seed's 3.6 m x 4.8 m workspace and its
# motion-capture localisation (0.001 m, 0.002 rad unless set).
def offaxis(poses: np.ndarray, ell: float = 0.15) -> np.ndarray:
    return poses[..., :2] + ell * np.stack([np.cos(poses[..., 2]), np.sin(poses[..., 2])], axis=-1)


def alpha_distances(res: SwarmRun) -> np.ndarray:
    """(T, 6) distances between the off-axis points, pairs in ALL_PAIRS order."""
    a = offaxis(res.poses)
    return np.stack([np.hypot(*(a[:, i] - a[:, j]).T) for i, j in ALL_PAIRS], axis=1)


def converged_at(res: SwarmRun, thr: float = 0.02):
    """E_D (all pairs, off-axis points) and the translation-only shape error (the formation's
    orientation is fixed in the world) both below thr to the end."""
    a = offaxis(res.poses)
    resid = (a - a.mean(axis=1, keepdims=True)) - (SHAPE - SHAPE.mean(axis=0))
    shape = np.sqrt(np.mean(np.sum(resid * resid, axis=-1), axis=1)) / L
    return mt.convergence_time(res.t, np.maximum(res.e_d(), shape), thr)


def run_four(params=None, heading=0.0, t_max=60.0, noise=None, poses=None, n=4, cli=None) -> SwarmRun:
    keys = {"run.duration_s": t_max, "run.robots": n, **(cli or {})}
    if poses is None:
        poses = np.column_stack([SEED_STARTS, np.full(4, heading)])
    keys.update({"start.mode": "poses", "start.poses": [list(map(float, p)) for p in poses]} if len(poses)
                else {"start.poses": []})
    if noise is not None:
        keys.update({"sensors.pose.position_noise_m": noise[0], "sensors.pose.heading_noise_rad": noise[1]})
    keys.update({f"app.params.{k}": v for k, v in (params or {}).items()})
    return run_swarm("flores-four", keys)


def check_four(res, conv_max_s, min_alpha, tol=0.01):
    t = converged_at(res)
    assert t is not None and t <= conv_max_s, t
    fin = alpha_distances(res)[-1]
    want = [L / S3 if 1 in p else L for p in ALL_PAIRS]
    np.testing.assert_allclose(fin, want, atol=tol)
    assert alpha_distances(res).min() >= min_alpha, alpha_distances(res).min()
    assert res.metrics()[0]["collisions"] == 0


def test_flores_four_reproduction():
    """Seed 002 section 4.2: starts (-1, 1), (1, -1), (-1, -1), (1, 1), headings 0 (missing in
    the seed), the scenario as ``shoal run flores-four`` runs it (half wheel speed, guard 0.2 m):
    the seed's bound d = 0.65 m on the off-axis points, nearly (docs/fidelity.md: converged
    33.8 s, closest off-axis points 0.694 m, closest centres 0.657 m)."""
    res = run_four()
    check_four(res, 36.0, 0.6)
    assert res.min_pair_m().min() > 0.6


@pytest.mark.parametrize("seed", [2, 8])
def test_flores_four_keeps_the_bound_on_other_seeds(seed):
    """Other run seeds (localisation noise): measured on seeds 1-8 0.681-0.707 m between points,
    0.619-0.668 m between centres, converged in 32.7-34.0 s."""
    res = run_four(cli={"run.seed": seed})
    check_four(res, 36.0, 0.6)
    assert res.min_pair_m().min() > 0.58


def test_flores_four_app_defaults_close_in():
    """The app's own defaults (full wheel speed, guard 0.1 m) on the same starts converge sooner
    but let the points close well inside d (measured 26.2 s, 0.376 m points, 0.458 m centres)."""
    res = run_four(APP_DEFAULTS)
    check_four(res, 30.0, 0.35)
    assert alpha_distances(res).min() < 0.5
    assert res.min_pair_m().min() > 0.40


def test_flores_four_seedlike_law():
    """The seed's law alone (guard 0, no governor, no slew) on hostsim's motors (the harness,
    without motor lag: converged 16.1 s, min point distance 0.54 m; ALGORITHMS.md [SIM], first
    order: 0.647 m)."""
    res = run_four(SEEDLIKE)
    check_four(res, SEEDLIKE_CONV_S, SEEDLIKE_MIN_ALPHA_M)


def test_flores_four_with_localisation_noise():
    """1 cm / 0.01 rad localisation noise instead of motion capture's."""
    res = run_four(noise=(0.01, 0.01))
    check_four(res, 35.0, NOISE_MIN_ALPHA_M, tol=0.03)


def test_head_on_swap_without_collision():
    """Two robots that must swap places pass each other (the focus breaks the symmetry)."""
    params = {"neighbours": [[1], [0]], "offsets": [[[1.0, 0.0]], [[-1.0, 0.0]]]}
    poses = np.array([[-0.6, 0.0, 0.0], [0.6, 0.0, math.pi]])
    res = run_four(params, poses=poses, n=2, t_max=30.0, cli={"formation.shape": "none"})
    a = offaxis(res.poses[-1])
    np.testing.assert_allclose(a[0] - a[1], [1.5, 0.0], atol=0.02)
    assert res.metrics()[0]["collisions"] == 0 and res.min_pair_m().min() > 0.36


@pytest.mark.parametrize("seed", range(5))
def test_random_starts_converge_without_contact(seed):
    """4 robots uniform in a 3 m square (>= 0.7 m apart, uniform headings): the scenario's random
    start with run seed ``seed``."""
    res = run_four(poses=[], t_max=60.0, cli={"run.seed": seed, "start.mode": "random",
                                              "start.area": [-1.5, -1.5, 1.5, 1.5],
                                              "start.min_separation_m": 0.7})
    assert converged_at(res) is not None
    assert res.metrics()[0]["collisions"] == 0 and res.min_pair_m().min() > 0.38

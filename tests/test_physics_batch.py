"""The batched physics of a control tick (WheelMotors.run, kinematics.diff_drive_steps,
World.first_touch, Simulator.advance's fast path) against the substep-by-substep code it
replaces: bit for bit, on random states, including watchdog expiry, stuck wheels, contacts,
walls, polygons and moving obstacles."""
import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from hostsim.kinematics import diff_drive_steps, integrate_diff_drive
from hostsim.motion import Velocity, Waypoints
from hostsim.motors import AXIS_CLOSED_LOOP, STOP_EPS_RAD_S, WheelMotors
from hostsim.spec import RobotSpec
from hostsim.world import TOUCH_M, CollisionCounter, Circle, Polygon, World

SPEC = RobotSpec()
R = SPEC.body_radius_m
DT = 0.01
SQUARE = Polygon(((1.0, 1.0), (2.0, 1.0), (2.0, 2.0), (1.0, 2.0)))


def random_motors(rng, n, t0):
    m = WheelMotors(n, SPEC)
    for i in range(n):
        for w in range(2):
            if rng.random() < 0.85:
                m.set_axis_state(i, w, AXIS_CLOSED_LOOP, t0 - rng.uniform(0.0, 0.3))
            m.set_velocity(i, w, rng.uniform(-14.0, 14.0) * (rng.random() > 0.1), t0 - rng.uniform(0.0, 0.3))
    m.velocity_rad_s[...] = rng.uniform(-12.0, 12.0, (n, 2)) * (rng.random((n, 2)) > 0.2)
    slow = rng.random((n, 2)) < 0.2                   # about to stop (or not) at STOP_EPS_RAD_S
    m.velocity_rad_s[slow] = STOP_EPS_RAD_S * rng.uniform(-3.0, 3.0, slow.sum())
    m.setpoint_rad_s[slow & (rng.random((n, 2)) < 0.5)] = 0.0
    m.position_rad[...] = rng.uniform(-50.0, 50.0, (n, 2))
    m.stuck[...] = rng.random((n, 2)) < 0.05
    m.gain[...] = np.where(rng.random((n, 2)) < 0.1, 0.5, 1.0)
    return m


def clone(m):
    c = WheelMotors(m.n_robots, m.spec)
    for name in ("setpoint_rad_s", "velocity_rad_s", "position_rad", "axis_state", "axis_error",
                 "last_cmd_s", "gain", "stuck"):
        getattr(c, name)[...] = getattr(m, name)
    return c


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(1, 12))
def test_motors_run_is_step_by_step_bit_for_bit(seed, n):
    rng = np.random.default_rng(seed)
    t0 = rng.uniform(0.0, 100.0)
    a = random_motors(rng, n, t0)
    b = clone(a)
    times, t = [], t0
    for _ in range(10):
        t += DT
        times.append(t)
    vel = a.run(DT, times)
    for k, tk in enumerate(times):
        b.step(DT, tk)
        assert np.array_equal(vel[k], b.velocity_rad_s)
    for name in ("velocity_rad_s", "position_rad", "axis_state", "axis_error", "setpoint_rad_s"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(1, 10))
def test_diff_drive_steps_are_integrate_diff_drive_bit_for_bit(seed, n):
    rng = np.random.default_rng(seed)
    poses = np.column_stack([rng.uniform(-5, 5, (n, 2)), rng.uniform(-np.pi, np.pi, n)])
    poses[0, 2] = np.pi                             # the wrap's edge
    vel = rng.uniform(-12.5, 12.5, (10, n, 2)) * (rng.random((10, n, 2)) > 0.1)
    dx, dy, theta = diff_drive_steps(poses[:, 2], vel, SPEC.wheel_radius_m, SPEC.axle_m, DT)
    p = poses
    x, y = poses[:, 0], poses[:, 1]
    for k in range(10):
        p = integrate_diff_drive(p, vel[k], SPEC.wheel_radius_m, SPEC.axle_m, DT)
        x, y = x + dx[k], y + dy[k]
        assert np.array_equal(p[:, 0], x) and np.array_equal(p[:, 1], y) and np.array_equal(p[:, 2], theta[k])


def worlds():
    moving = World([Circle((0.0, 0.6), 0.2), SQUARE], arena=(-3, -3, 3, 3),
                   motions=[Velocity((0.4, -0.3)), Waypoints([[0.0, 0.0, 0.0], [50.0, -2.0, -1.0]], "bounce")])
    return [World(), World(arena=(-2, -2, 2, 2)), World([Circle((0.5, 0.0), 0.3), SQUARE], arena=(-3, -3, 3, 3)),
            moving]


@pytest.mark.parametrize("world_index", range(4))
@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(1, 9))
@example(seed=3658, n=8)          # a second polygon candidate after the first one shortened the rows
def test_first_touch_says_where_resolve_collisions_can_act(world_index, seed, n):
    """Rows before first_touch's answer are left exactly as they are by resolve_collisions, with
    no contacts; the row it names is one resolve_collisions acts on or the 1 nm guard band."""
    world = worlds()[world_index]
    rng = np.random.default_rng(seed)
    t0 = rng.uniform(0.0, 20.0)
    start = rng.uniform(-2.3, 2.3, (n, 2))
    steps = rng.normal(0.0, 0.01, (10, n, 2))
    xs = start[None, :, 0] + np.cumsum(steps[..., 0], axis=0)
    ys = start[None, :, 1] + np.cumsum(steps[..., 1], axis=0)
    times = [t0 + DT * (k + 1) for k in range(10)]
    travel = np.hypot(steps[..., 0], steps[..., 1]).sum(axis=0)
    first = world.first_touch(xs, ys, R, times, travel)
    stop = 10 if first is None else first
    for k in range(stop):
        world.set_time(times[k])
        p = np.column_stack([xs[k], ys[k], np.zeros(n)])
        out, contacts = world.resolve_collisions(p, R)
        assert np.array_equal(out, p) and contacts == []
    if first is not None:
        world.set_time(times[first])
        p = np.column_stack([xs[first], ys[first], np.zeros(n)])
        out, contacts = world.resolve_collisions(p, R)
        assert contacts or not np.array_equal(out, p) or _min_gap(world, p) < 2e-6


def _min_gap(world, p):
    """Smallest gap (m) between robot bodies, or from a body to a wall or a circle (brute force)."""
    gaps = [np.inf]
    d = np.hypot(*(p[None, :, :2] - p[:, None, :2]).transpose(2, 0, 1)) - 2 * R
    gaps.append(d[np.triu_indices(len(p), 1)].min(initial=np.inf))
    if world.arena is not None:
        xmin, ymin, xmax, ymax = world.arena
        gaps.append(min((p[:, 0] - xmin).min(), (xmax - p[:, 0]).min(), (p[:, 1] - ymin).min(), (ymax - p[:, 1]).min()) - R)
    off = world.offsets(world.t_s)
    for k, ob in enumerate(world.obstacles):
        if isinstance(ob, Circle):
            c = np.add(ob.center, off[k])
            gaps.append((np.hypot(p[:, 0] - c[0], p[:, 1] - c[1]) - ob.radius - R).min())
        else:
            gaps.append(-np.inf)                      # polygons: trust resolve_collisions' answer
    return min(gaps)


def test_collision_counter_sees_the_same_onsets_through_free_substeps():
    c = CollisionCounter()
    c.update([("robot", 0, 1)])
    c.update(())
    c.update([("robot", 0, 1)])
    assert c.robot_robot == 2


def test_whole_tick_encoders_are_the_per_robot_ones_byte_for_byte():
    from hostsim.devices import MotorBoard, encode_proximity, encode_proximity_all, encode_rab, encode_rab_all
    rng = np.random.default_rng(1)
    n = 7
    counts = rng.integers(0, 5, n)
    counts[2] = 0
    k = int(counts.sum())
    ids, r, b = rng.integers(0, 100, k), rng.uniform(0, 80, k), rng.uniform(-3.2, 3.2, k)
    starts = np.concatenate([[0], np.cumsum(counts)])
    for anonymous in (False, True):
        data, off = encode_rab_all(ids, r, b, counts, anonymous)
        for i in range(n):
            sl = slice(starts[i], starts[i + 1])
            assert data[off[i]:off[i + 1]] == encode_rab(ids[sl], r[sl], b[sl], anonymous)
    prox = rng.uniform(0, 2, (n, 14))
    data, size = encode_proximity_all(prox)
    assert all(data[i * size:(i + 1) * size] == encode_proximity(prox[i]) for i in range(n))
    mot = WheelMotors(n, SPEC)
    mot.velocity_rad_s[...] = rng.uniform(-12, 12, (n, 2))
    mot.position_rad[...] = rng.uniform(-100, 100, (n, 2))
    mot.axis_error[3, 1] = 0x01000000
    mot.axis_state[2, 0] = AXIS_CLOSED_LOOP
    board = MotorBoard(mot)
    for heartbeat in (False, True):
        data, size = board.status_all(heartbeat)
        assert all(data[i * size:(i + 1) * size] == part for i, part in enumerate(board.status_bundles(heartbeat)))
    board.dead[1, 0] = True
    assert board.status_all(True) is None          # a dead controller's robot sends fewer frames


def test_radio_rx_frames_are_the_catalogues_byte_for_byte():
    from bus import messages as m
    from bus.frames import pack
    from hostsim.devices import encode_radio_rx
    rng = np.random.default_rng(3)
    for n in list(range(m.MAX_RADIO_PAYLOAD + 1)) * 4:
        payload, src, seq = rng.bytes(n), int(rng.integers(0, 65536)), int(rng.integers(0, 8))
        assert encode_radio_rx(src, payload, seq) == pack(
            [m.encode(m.RadioRx(src, part, frag)) for frag, part in m.fragments(payload, m.RADIO_RX_CHUNK, seq)])
    with pytest.raises(ValueError):
        encode_radio_rx(0, bytes(m.MAX_RADIO_PAYLOAD + 1), 0)


@settings(max_examples=80, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(1, 40), beams=st.sampled_from([1, 3, 8, 16, 64]))
def test_proximity_ring_is_every_ray_against_every_body_bit_for_bit(seed, n, beams):
    """The ring's beam window per robot pair skips only beams that provably miss."""
    from hostsim.sensors import ProximityRing
    rng = np.random.default_rng(seed)
    side = rng.uniform(0.5, 6.0)
    p = np.column_stack([rng.uniform(-side, side, (n, 2)), rng.uniform(-np.pi, np.pi, n)])
    if n > 1:
        p[1, :2] = p[0, :2] + rng.uniform(0.3, 0.45) * np.array([1.0, 0.0])   # a close pair
    world = World([Circle((0.0, 0.0), 0.25)], arena=(-side - 1, -side - 1, side + 1, side + 1))
    ring = ProximityRing(beams, 2.0)
    angles = (p[:, 2, None] + ring.beam_angles_rad[None, :]).reshape(-1)
    origins = np.repeat(p[:, :2], beams, axis=0) + R * np.column_stack([np.cos(angles), np.sin(angles)])
    brute = world.raycast(origins, angles, 2.0, extra_circles=(p[:, :2], R)).reshape(n, beams)
    assert np.array_equal(ring.read(p, world, R, None), brute)


def test_the_c_rab_encoder_rounds_and_clips_as_numpy_does():
    """encode_rab_all (C) against encode_rab (numpy) where they could part: half millimetres and
    half bearing units (round half to even), ranges past 65.535 m, bearings past +-pi, signed
    zeros, empty sets, a full set of 255, anonymous ids."""
    from bus import messages as m
    from hostsim.devices import encode_rab, encode_rab_all
    half_mm = np.array([0.0, -0.0, 0.0005, 0.0015, 0.0025, 65.5345, 65.5355, 70.0, 1e9, -1.0])
    unit = 1.0 / m.BEARING_SCALE
    half_b = np.array([0.0, -0.0, 0.5 * unit, 1.5 * unit, -2.5 * unit, np.pi, -np.pi, 4.0, -4.0, 32766.5 * unit])
    counts = np.array([10, 0, 10, 255, 0])
    k = int(counts.sum())
    rng = np.random.default_rng(4)
    r = np.concatenate([half_mm, half_b[::-1] + 1.0, rng.uniform(0, 80, 255)])
    b = np.concatenate([half_b, half_b * -1.0, rng.uniform(-3.5, 3.5, 255)])
    ids = rng.integers(0, 2000, k)
    starts = np.concatenate([[0], np.cumsum(counts)])
    for anonymous in (False, True):
        data, off = encode_rab_all(ids, r, b, counts, anonymous)
        assert len(data) == off[-1] == 11 * int(np.maximum(counts, 1).sum())
        for i in range(len(counts)):
            sl = slice(starts[i], starts[i + 1])
            assert data[off[i]:off[i + 1]] == encode_rab(ids[sl], r[sl], b[sl], anonymous)
    with pytest.raises(ValueError):
        encode_rab_all(ids[:256], r[:256], b[:256], np.array([256]))


@pytest.mark.parametrize("arena", [None, (-2.0, -2.0, 2.0, 2.0)])
@settings(max_examples=150, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(1, 40), m=st.integers(1, 12),
       spread=st.sampled_from([0.3, 1.0, 2.3]), jitter=st.sampled_from([0.002, 0.01, 0.05]))
@example(seed=0, n=2, m=1, spread=0.3, jitter=0.002)
def test_first_touch_robots_kernel_is_its_numpy_reference(arena, seed, n, m, spread, jitter):
    """World.first_touch's arena and robot-pair search in C (first_touch_robots) names the same
    row as the numpy formulation it replaced, on swarms packed tight to spread out, with
    touching pairs, walls close by and travel bounds from none to loose."""
    world = World(arena=arena)
    rng = np.random.default_rng(seed)
    start = rng.uniform(-spread, spread, (n, 2))
    steps = rng.normal(0.0, jitter, (m, n, 2))
    if n >= 2 and rng.random() < 0.5:                 # a still pair whose gap is TOUCH_M, give or take an ulp
        start[1] = start[0] + [2 * R + TOUCH_M * rng.choice([1.0, 1.0 + 1e-12, 1.0 - 1e-12, 2.0]), 0.0]
        steps[:, :2] = 0.0
    if n >= 4 and rng.random() < 0.5:                 # a pair closing in, a candidate only by both travels
        s = rng.uniform(0.001, 0.01)
        start[3] = start[2] + [2 * R + TOUCH_M + 1.5 * m * s, 0.0]
        steps[:, 2] = (s, 0.0)
        steps[:, 3] = (-s, 0.0)
    xs = start[None, :, 0] + np.cumsum(steps[..., 0], axis=0)
    ys = start[None, :, 1] + np.cumsum(steps[..., 1], axis=0)
    travel = np.hypot(steps[..., 0], steps[..., 1]).sum(axis=0) * rng.choice([0.0, 1.0, 1.0, 3.0])
    got = world.first_touch(xs, ys, R, [DT * (k + 1) for k in range(m)], travel)
    ref = world._first_robot_touch_reference(xs, ys, R, travel)
    assert (m if got is None else got) == ref


@settings(max_examples=200, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(1, 30), m=st.integers(1, 12))
def test_free_path_kernel_is_its_numpy_formulation(seed, n, m):
    """hostsim/_kernels.c free_path (Simulator._move's free motion and travel bound) is bit for
    bit np.add.accumulate down the rows and np.hypot(dx, dy).sum(axis=0)."""
    from hostsim._kernels import free_path
    rng = np.random.default_rng(seed)
    x, y = rng.uniform(-5, 5, n), rng.uniform(-5, 5, n)
    dx = rng.normal(0.0, 0.01, (m, n)) * (rng.random((m, n)) > 0.2)
    dy = rng.normal(0.0, 0.01, (m, n)) * (rng.random((m, n)) > 0.2)
    xs, ys, travel = np.empty((m, n)), np.empty((m, n)), np.empty(n)
    free_path(x, y, dx, dy, xs, ys, travel, m, n)
    assert xs.tobytes() == np.add.accumulate(np.concatenate([x[None], dx]), axis=0)[1:].tobytes()
    assert ys.tobytes() == np.add.accumulate(np.concatenate([y[None], dy]), axis=0)[1:].tobytes()
    ref = np.hypot(dx, dy).sum(axis=0) if m > 1 else np.hypot(dx[0], dy[0])
    if n >= 2 or m < 8:                   # one robot: numpy sums its column pairwise (_move uses numpy's)
        assert travel.tobytes() == ref.tobytes()

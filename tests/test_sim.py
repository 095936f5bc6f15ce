"""The simulator's device emulation, checked through the firmware's own decoding."""
import math
import random

import numpy as np
import pytest

from bus import messages as m
from bus.frames import pack
from bus.local import LocalBus, LocalHub
from bus.robot_link import BundleLink
from firmware_py.app import App, Command, Geometry
from firmware_py.runtime import Runtime
from hostsim.sensors import ProximityRing, RangeBearingSensor
from hostsim.sim import Simulator
from hostsim.spec import RobotSpec
from hostsim.world import Circle, World


def make_sim(poses, **kw):
    return Simulator(len(poses), RobotSpec(), kw.pop("world", World()), RangeBearingSensor(kw.pop("rab_range", 5.0)),
                     ProximityRing(8, 0.5), kw.pop("radio_range", 5.0), np.array(poses, float), 0.01, seed=1, **kw)


class Idle(App):
    name = "test-idle"

    def step(self, obs):
        return Command()


def firmware_view(bundle):
    rt = Runtime(0, BundleLink(LocalBus("t", LocalHub()), 0), Idle(0, 1, {}, Geometry(), random.Random(0)), Geometry())
    rt.ingest(bundle)
    return rt


def test_rab_as_the_firmware_decodes_it():
    sim = make_sim([[0, 0, 0], [1, 0, 0], [0, 2, math.pi / 2], [10, 10, 0]])
    bundles = sim.sense(0)
    rt = firmware_view(bundles[0])
    seen = {n.id: (n.range_m, n.bearing_rad) for n in rt.rab.neighbours}
    assert set(seen) == {1, 2}                                # robot 3 is out of range
    assert seen[1] == pytest.approx((1.0, 0.0), abs=1e-3)
    assert seen[2] == pytest.approx((2.0, math.pi / 2), abs=1e-3)
    rt2 = firmware_view(bundles[2])                           # robot 2 faces +y: robot 0 is behind it
    back = {n.id: n.bearing_rad for n in rt2.rab.neighbours}[0]
    assert abs(abs(back) - math.pi) < 1e-3
    assert rt.clock.tick == 0 and rt.malformed == 0


def test_motor_watchdog_stops_a_robot_that_stops_commanding():
    sim = make_sim([[0, 0, 0]])
    arm = pack([m.encode(m.SetAxisState(m.AXIS_STATE_CLOSED_LOOP), n) for n in m.WHEEL_NODES] +
               [m.encode(m.SetInputVel(0.5, 0.0), n) for n in m.WHEEL_NODES])
    assert sim.apply(0, arm)
    sim.advance(0.24)
    v = sim.motors.velocity_rad_s[0].copy()
    assert np.all(v > 0.9 * math.pi)                          # 0.5 rev/s reached within 0.24 s
    sim.advance(0.26)                                         # no set-point for 0.5 s > 250 ms watchdog
    assert np.all(sim.motors.velocity_rad_s[0] < v)
    sim.advance(1.0)
    assert np.allclose(sim.motors.velocity_rad_s[0], 0.0)
    rt = firmware_view(sim.sense(1)[0])                       # the firmware sees the ODrive's report
    for w in rt.wheels:
        assert w.axis_state == m.AXIS_STATE_IDLE and w.axis_error == m.ERROR_WATCHDOG_TIMER_EXPIRED
    x_stopped = sim.poses[0, 0]
    sim.advance(1.0)
    assert sim.poses[0, 0] == x_stopped


def test_radio_reaches_robots_in_range_with_ids():
    sim = make_sim([[0, 0, 0], [1, 0, 0], [9, 0, 0]], radio_range=3.0)
    assert sim.apply(1, pack([m.encode(m.RadioTx(b"\x07\x08"))]))
    bundles = sim.sense(0)
    assert firmware_view(bundles[0]).radio.inbox == [(1, b"\x07\x08")]
    assert firmware_view(bundles[2]).radio.inbox == []
    assert firmware_view(bundles[1]).radio.inbox == []       # a robot does not hear itself
    assert sim.counters.radio_broadcasts == 1
    stats = sim.radio.counters()
    assert stats["sent"] == 1 and stats["delivered"] == 1 and stats["dropped"] == 0  # robot 2: out of range


def test_long_radio_payloads_travel_in_fragments():
    sim = make_sim([[0, 0, 0], [1, 0, 0]])
    payload = bytes(range(40))
    frames = [m.encode(m.RadioTx(part, frag)) for frag, part in m.fragments(payload, m.RADIO_TX_CHUNK, 2)]
    assert len(frames) == 6
    assert sim.apply(0, pack(frames))
    rt = firmware_view(sim.sense(0)[1])
    assert rt.radio.inbox == [(0, payload)]
    assert sim.counters.radio_broadcasts == 1 and sim.radio.counters()["sent"] == 1   # one packet


def test_garbage_frames_are_counted_not_fatal():
    sim = make_sim([[0, 0, 0]])
    sim.apply(0, b"\xff\xff\xff")
    sim.apply(0, pack([(0x7F0, b"")]))
    assert sim.counters.malformed == 2
    assert not sim.apply(0, pack([m.encode(m.TickDone(3, 0, 0))]), expect_tick=4)
    assert sim.counters.stale == 1


def test_collisions_are_resolved_and_counted():
    sim = make_sim([[0, 0, 0], [0.5, 0, math.pi]], world=World([Circle((3.0, 0.0), 0.2)]))
    drive = pack([m.encode(m.SetAxisState(m.AXIS_STATE_CLOSED_LOOP), n) for n in m.WHEEL_NODES] +
                 [m.encode(m.SetInputVel(1.5, 0.0), n) for n in m.WHEEL_NODES])
    for k in range(30):
        sim.apply(0, drive)
        sim.apply(1, drive)
        sim.advance(0.1)
    d = np.hypot(*(sim.poses[0, :2] - sim.poses[1, :2]))
    assert d >= 2 * 0.18 - 1e-6
    assert sim.collisions.robot_robot == 1                    # one sustained contact counts once


def test_localisation_sensor_reports_the_world_pose():
    sim = Simulator(1, RobotSpec(), World(), RangeBearingSensor(5.0), ProximityRing(8, 0.5), 5.0,
                    np.array([[1.5, -2.0, 0.7]]), 0.01, seed=1, pose_noise=(0.0, 0.0))
    assert firmware_view(sim.sense(0)[0]).pose.pose == pytest.approx((1.5, -2.0, 0.7), abs=1e-6)
    noisy = Simulator(1, RobotSpec(), World(), RangeBearingSensor(5.0), ProximityRing(8, 0.5), 5.0,
                      np.array([[1.5, -2.0, 0.7]]), 0.01, seed=1, pose_noise=(0.02, 0.01))
    xs = np.array([firmware_view(noisy.sense(k)[0]).pose.pose for k in range(400)])
    assert xs[:, 0].std() == pytest.approx(0.02, rel=0.2) and xs[:, 2].std() == pytest.approx(0.01, rel=0.2)
    assert firmware_view(make_sim([[0, 0, 0]]).sense(0)[0]).pose.pose is None   # no sensor fitted


def test_goal_beacons_and_anonymous_readings():
    sim = Simulator(2, RobotSpec(), World(), RangeBearingSensor(5.0), ProximityRing(8, 0.5), 5.0,
                    np.array([[0.0, 0.0, math.pi / 2], [1.0, 0.0, 0.0]]), 0.01, seed=1, anonymous_rab=True,
                    goals=[{"position": [0.0, 3.0]}, {"position": [20.0, 0.0], "velocity": [-1.0, 0.0]}],
                    goal_range_m=5.0)
    rt = firmware_view(sim.sense(0)[0])
    assert rt.goal.goals == [pytest.approx((3.0, 0.0), abs=1e-3)]          # dead ahead of a robot facing +y
    assert [n.id for n in rt.rab.neighbours] == [-1]                          # anonymous: no ids
    sim.t_s = 16.0                                                            # the moving goal came within range
    assert len(firmware_view(sim.sense(1)[0]).goal.goals) == 2


def _goal_frames_one_by_one(sim, i):
    """The beacon receiver of one robot, as the simulator computed it robot by robot before
    ``_goal_frames_all`` did them all at once (the reference the batch must equal byte for byte)."""
    x, y, th = sim.poses[i]
    d = sim.goal_positions() - (x, y)
    r = np.hypot(d[:, 0], d[:, 1])
    seen = np.flatnonzero(r <= sim.goal_range_m)
    if not len(seen):
        return pack([m.encode(m.GoalReading(0, 0, 0, 0))])
    b = np.arctan2(d[seen, 1], d[seen, 0]) - th
    b = np.arctan2(np.sin(b), np.cos(b))
    return pack([m.encode(m.GoalReading.from_si(float(r[g]), float(b[k]), k, len(seen), int(g)))
                 for k, g in enumerate(seen)])


def test_goal_frames_of_all_robots_at_once_equal_one_by_one():
    """Robots on a goal and exactly at the range, moving goals; the C kernel and the numpy path."""
    rng = np.random.default_rng(7)
    for trial in range(300):
        n, g = int(rng.integers(1, 12)), int(rng.integers(1, 5))
        poses = np.column_stack([rng.uniform(-6, 6, (n, 2)), rng.uniform(-10, 10, n)])
        goals = [{"position": list(rng.uniform(-6, 6, 2))} for _ in range(g)]
        if trial % 3 == 0:                     # edge cases: a robot on a goal, one exactly at the range
            goals[0]["position"] = [float(poses[0, 0]), float(poses[0, 1])]
            if n > 1:
                goals[-1]["position"] = [float(poses[1, 0]) + 5.0, float(poses[1, 1])]
        if trial % 5 == 0:
            goals[-1]["velocity"] = list(rng.uniform(-1, 1, 2))
        if trial % 7 == 1:                     # a range of exactly 62.5 mm: rounding's tie, to even
            poses[0, :2] = (0.5, 0.25)
            goals[0] = {"position": [0.5625, 0.25]}
        sim = Simulator(n, RobotSpec(), World(), RangeBearingSensor(5.0), ProximityRing(8, 0.5), 5.0,
                        poses, 0.01, seed=1, goals=goals, goal_range_m=5.0)
        sim.poses[:] = poses                  # as drawn (the constructor separates touching robots)
        sim.t_s = float(rng.uniform(0, 20))
        one_by_one = [_goal_frames_one_by_one(sim, i) for i in range(n)]
        assert sim._goal_frames_all() == one_by_one           # in C (hostsim/_kernels.c goal_frames)
        assert sim._goal_frames_reference() == one_by_one     # in numpy


def _state(sim):
    return (sim.motors.setpoint_rad_s.tolist(), sim.motors.last_cmd_s.tolist(), sim.motors.axis_state.tolist(),
            np.nan_to_num(sim.telemetry, nan=-1.0).tolist(), sim.robot_overruns.tolist(), sim.overruns_banked.tolist(),
            list(sim.last_done_tick), list(sim._outbox), vars(sim.counters), sim.board.rejected,
            sim.link_stats["motor"].sent, sim.link_stats["motor"].delivered)


def test_the_usual_tx_bundle_fast_path_has_the_general_paths_effects():
    """Simulator.apply's fast path (wheels, radio, telemetry, TICK_DONE) against the general
    decode-everything path, on the same bundles: well-formed, stale, torn, odd ones."""
    vel = lambda node, v: m.encode(m.SetInputVel(v, 0.0), node)
    done = lambda tick, over=0: m.encode(m.TickDone(tick, over, 0))
    tel = lambda k, v: m.encode(m.Telemetry(k, 2, 0, v))
    radio = [m.encode(m.RadioTx(part, frag)) for frag, part in m.fragments(b"0123456789abcdef", m.RADIO_TX_CHUNK, 1)]
    mode = m.encode(m.SetControllerMode(m.CONTROL_MODE_VELOCITY, m.INPUT_MODE_PASSTHROUGH), 1)
    bundles = [
        (0, [vel(1, 0.5), vel(2, -0.25), *radio, tel(0, 1.5), tel(1, 2.5), done(0)], 0),
        (1, [vel(1, 1e9), vel(2, float("nan")), done(0, 3)], 0),        # saturated; NaN rejected
        (1, [vel(1, 0.1), done(0, 1)], 0),                              # a fresh process: overruns banked
        (0, [vel(1, 0.2), done(7)], 0),                                 # stale: nothing applied
        (0, [vel(1, 0.3), done(0), done(0)], 0),                        # two TICK_DONEs: stale
        (0, [vel(1, 0.4)], None),                                       # real time: no TICK_DONE needed
        (1, [vel(1, 0.6), (0x7FF, b"x"), done(0)], 0),                  # an unknown frame among them
        (1, [vel(1, 0.7), (vel(2, 0.1)[0], b"abc"), done(0)], 0),       # a torn set-point
        (0, [mode, vel(2, 0.8), done(0)], 0),                           # a frame only the general path knows
        (0, [(m.RadioTx.CAN_ID, bytes([0x10]) + b"x"), done(0)], 0),    # fragment index past its count
    ]
    fast, general = make_sim([[0, 0, 0], [1, 0, 0]]), make_sim([[0, 0, 0], [1, 0, 0]])
    general._apply_plain = lambda *a: None
    for sim in (fast, general):
        sim.set_telemetry(2)
    for rid, frames, tick in bundles:
        payload = pack(frames)
        assert fast.apply(rid, payload, expect_tick=tick) == general.apply(rid, payload, expect_tick=tick)
        assert _state(fast) == _state(general)
    assert fast.counters.stale == 2 and fast.counters.malformed >= 3 and fast.board.rejected == 1
    assert fast.apply(0, b"\x01", expect_tick=0) == general.apply(0, b"\x01", expect_tick=0)   # truncated bundle
    assert _state(fast) == _state(general)


def test_the_fast_path_equals_the_general_path_on_random_bundles():
    """The C fast path (hostsim/_kernels.c apply_plain) against the general path over random
    bundles of the usual frames and odd ones, dead controllers and controllers out of velocity
    control, stale and real-time answers."""
    rng = random.Random(11)
    fast, general = make_sim([[0, 0, 0], [1, 0, 0], [2, 0, 0]]), make_sim([[0, 0, 0], [1, 0, 0], [2, 0, 0]])
    general._apply_plain = lambda *a: None
    for sim in (fast, general):
        sim.set_telemetry(3)
    speeds = [0.0, -0.0, 0.3, -2.5, 1e9, -1e9, 3.4e38, float("inf"), float("-inf"), float("nan"), 1e-40]
    seq = 0
    for trial in range(3000):
        tick = trial // 3
        frames = []
        usual = rng.random() < 0.7                     # only the frames of the fast path
        for _ in range(rng.randint(0, 6)):
            r = rng.random() * (0.8 if usual else 1.0)
            if r < 0.45:
                v = rng.choice(speeds) if rng.random() < 0.4 else rng.uniform(-30.0, 30.0)
                frames.append(m.encode(m.SetInputVel(v, 0.0), rng.choice(m.WHEEL_NODES)))
            elif r < 0.65:
                seq = (seq + 1) & 3
                payload = bytes(rng.randrange(256) for _ in range(rng.randint(1, 20)))
                frames += [m.encode(m.RadioTx(part, frag)) for frag, part in m.fragments(payload, m.RADIO_TX_CHUNK, seq)]
            elif r < 0.8:
                frames.append(m.encode(m.Telemetry(rng.randrange(5), 3, 0, rng.uniform(-1e3, 1e3))))
            elif r < 0.85:
                frames.append((m.odrive_id(rng.choice(m.WHEEL_NODES), m.SetInputVel.CMD), bytes(rng.randrange(9))))
            elif r < 0.88:
                frames.append(m.encode(m.SetControllerMode(rng.choice([m.CONTROL_MODE_VELOCITY, 3]),
                                                           m.INPUT_MODE_PASSTHROUGH), rng.choice(m.WHEEL_NODES)))
            elif r < 0.9:
                frames.append((rng.randrange(0x800), bytes(rng.randrange(9))))
            else:
                frames.append(m.encode(m.TickDone(tick if rng.random() < 0.8 else tick + 1, rng.randrange(40), 0)))
        if rng.random() < 0.03:
            frames.append(m.encode(m.TickDone(tick + 1, 0, 0)))          # stale
        elif rng.random() < 0.85:
            frames.insert(rng.randint(0, len(frames)), m.encode(m.TickDone(tick, rng.randrange(40), 0)))
        dead = (rng.randrange(3), rng.randrange(2)) if rng.random() < 0.05 else None
        for sim in (fast, general):
            sim.board.dead[:] = False
            if dead is not None:
                sim.board.dead[dead] = True                                # that controller is unpowered
        rid = rng.randrange(3)
        payload = pack(frames)
        if not usual and rng.random() < 0.1:
            payload = payload[:rng.randrange(len(payload) + 1)]          # torn bundle
        expect = None if rng.random() < 0.1 else tick
        for sim in (fast, general):
            sim.t_s = tick * 0.1
        assert fast.apply(rid, payload, expect_tick=expect) == general.apply(rid, payload, expect_tick=expect)
        assert _state(fast) == _state(general), (trial, frames)
    assert fast.counters.stale > 50 and fast.board.rejected > 50 and fast.counters.radio_broadcasts > 500


@pytest.mark.parametrize("first", range(0, 200, 50))
def test_bundles_assembled_in_c_are_the_general_paths(first):
    """sense's usual tick (hostsim/_kernels.c assemble_bundles) builds byte for byte the bundles
    of its general path (Simulator._assemble): robots dead or alive, any beam count, readings
    on rounding ties, beyond the frame's range and negative, extras (goal frames) and radio
    parts of any length, empty ones included."""
    for seed in range(first, first + 50):
        _check_assembled_bundles(seed)


def _check_assembled_bundles(seed):
    from hostsim._kernels import assemble_bundles
    rng = np.random.default_rng(seed)
    n = int(rng.integers(1, 12))
    sim = make_sim([[float(i), 0.0, 0.0] for i in range(n)])
    sim.alive[:] = rng.random(n) > 0.2
    k = int(rng.choice([1, 3, 4, 5, 8, 13]))
    prox = rng.uniform(-0.1, 70.0, (n, k))
    ties = rng.random((n, k)) < 0.3
    prox[ties] = (rng.integers(0, 3000, ties.sum()) + 0.5) / 1000.0
    size = int(rng.integers(0, 40))
    status = rng.bytes(n * size)
    rab_len = rng.integers(0, 30, n)
    rab_off = np.concatenate([[0], np.cumsum(rab_len)]).astype(np.int64)
    rab = rng.bytes(int(rab_off[-1]))
    goals = [rng.bytes(int(rng.integers(0, 25))) for _ in range(n)]
    radio = [rng.bytes(int(rng.choice([0, 11, 37]))) for _ in range(n)]
    clock = rng.bytes(11)
    extras = [goals] if seed % 2 else []
    got = assemble_bundles(sim.alive.tobytes(), status, size, rab, rab_off, np.ascontiguousarray(prox), k,
                           m.PROXIMITY_BASE_ID, m.PROXIMITY_BEAMS_PER_FRAME, extras, radio, clock, n)
    ref = sim._assemble(0.0, [status[i * size:(i + 1) * size] for i in range(n)],
                        [rab[rab_off[i]:rab_off[i + 1]] for i in range(n)], prox, goals if extras else None,
                        radio, clock)
    assert got == ref

"""Tests for hostsim.sensors: range-and-bearing, proximity ring and radio links."""
import math

import numpy as np
import pytest

from hostsim.sensors import ProximityRing, RangeBearingSensor, radio_links
from hostsim.world import Circle, Polygon, World

RB = 0.18
EMPTY = World()


def poses(*rows):
    return np.array([r if len(r) == 3 else (*r, 0.0) for r in rows], dtype=float)


def gens(n, seed=0):
    return [np.random.default_rng([seed, i]) for i in range(n)]


def as_dict(reading):
    ids, ranges, bearings = reading
    return {int(j): (float(r), float(b)) for j, r, b in zip(ids, ranges, bearings)}


class TestRangeBearingGeometry:
    def test_bearings_ahead_left_behind_right(self):
        p = poses((0, 0, 0), (1, 0), (0, 1), (-1, 0), (0, -1))
        got = as_dict(RangeBearingSensor(2.0).read(p, EMPTY, None)[0])
        assert got[1] == pytest.approx((1.0, 0.0))
        assert got[2] == pytest.approx((1.0, math.pi / 2))
        assert abs(got[3][1]) == pytest.approx(math.pi)
        assert got[4] == pytest.approx((1.0, -math.pi / 2))

    def test_heading_rotation(self):
        p = poses((1, 1, math.pi / 2), (2, 1, 0.3), (1, 3, -2.0))
        got = as_dict(RangeBearingSensor(5.0).read(p, EMPTY, None)[0])
        assert got[1] == pytest.approx((1.0, -math.pi / 2))
        assert got[2] == pytest.approx((2.0, 0.0), abs=1e-12)

    def test_output_types_and_order(self):
        rng = np.random.default_rng(5)
        p = np.column_stack([rng.uniform(-2, 2, (12, 2)), rng.uniform(-3, 3, 12)])
        out = RangeBearingSensor(2.0).read(p, EMPTY, None)
        assert len(out) == 12
        for i, (ids, ranges, bearings) in enumerate(out):
            assert ids.dtype == np.int64 and ranges.dtype == np.float64
            assert np.all(np.diff(ids) > 0) and i not in ids
            assert np.all((bearings > -math.pi) & (bearings <= math.pi))
            for j, r in zip(ids, ranges):
                assert r == pytest.approx(np.linalg.norm(p[j, :2] - p[i, :2]))

    def test_range_limit_inclusive(self):
        p = poses((0, 0), (1.5, 0), (1.5000001, 0.0))
        out = RangeBearingSensor(1.5).read(p[:2], EMPTY, None)
        assert list(out[0][0]) == [1] and list(out[1][0]) == [0]
        out = RangeBearingSensor(1.5).read(p[[0, 2]], EMPTY, None)
        assert len(out[0][0]) == 0 and len(out[1][0]) == 0

    def test_alive_mask(self):
        p = poses((0, 0), (1, 0), (0, 1))
        out = RangeBearingSensor(5.0).read(p, EMPTY, None, alive=np.array([True, False, True]))
        assert list(out[0][0]) == [2] and list(out[2][0]) == [0]
        assert len(out[1][0]) == 0

    def test_empty_swarm(self):
        assert RangeBearingSensor(1.0).read(np.zeros((0, 3)), EMPTY, None) == []


class TestOcclusion:
    P = poses((-2, 0), (2, 0), (-2, 2))

    @pytest.mark.parametrize("obstacle", [
        Circle((0.0, 0.0), 0.5),
        Polygon(((-0.5, -0.5), (0.5, -0.5), (0.5, 0.5), (-0.5, 0.5))),
    ])
    def test_obstacle_blocks_line_of_sight(self, obstacle):
        world = World([obstacle])
        seen = RangeBearingSensor(10.0, occlusion=True).read(self.P, world, None)
        assert list(seen[0][0]) == [2] and list(seen[1][0]) == [2]
        assert list(seen[2][0]) == [0, 1]
        seen = RangeBearingSensor(10.0, occlusion=False).read(self.P, world, None)
        assert list(seen[0][0]) == [1, 2]

    def test_concave_notch_does_not_block(self):
        u = Polygon(((-1, -1), (1, -1), (1, 1), (0.5, 1), (0.5, -0.5), (-0.5, -0.5),
                     (-0.5, 1), (-1, 1)))
        p = poses((-0.3, 0.5), (0.3, 0.5), (-3, 0))
        seen = RangeBearingSensor(10.0, occlusion=True).read(p, World([u]), None)
        assert list(seen[0][0]) == [1]


class TestRangeBearingNoise:
    def test_noise_statistics(self):
        sensor = RangeBearingSensor(10.0, range_noise_m=0.05, bearing_noise_rad=0.1)
        p = poses((0, 0, 0), (2, 0))
        rngs = gens(2, seed=42)
        draws = np.array([sensor.read(p, EMPTY, rngs)[0][1:] for _ in range(4000)])[:, :, 0]
        n = len(draws)
        range_err, bearing_err = draws[:, 0] - 2.0, draws[:, 1]
        assert abs(range_err.mean()) < 4 * 0.05 / math.sqrt(n)
        assert abs(bearing_err.mean()) < 4 * 0.1 / math.sqrt(n)
        assert range_err.std() == pytest.approx(0.05, rel=0.05)
        assert bearing_err.std() == pytest.approx(0.1, rel=0.05)

    def test_range_clipped_at_zero_and_bearing_wrapped(self):
        sensor = RangeBearingSensor(1.0, range_noise_m=1.0, bearing_noise_rad=2.0)
        p = poses((0, 0, 0), (-0.05, 0))        # behind: bearing noise must wrap
        rngs = gens(2)
        for _ in range(200):
            ids, r, b = sensor.read(p, EMPTY, rngs)[0]
            assert r[0] >= 0.0 and -math.pi < b[0] <= math.pi

    def test_determinism_and_per_robot_streams(self):
        sensor = RangeBearingSensor(3.0, range_noise_m=0.02, bearing_noise_rad=0.01)
        rng = np.random.default_rng(9)
        p = np.column_stack([rng.uniform(-2, 2, (10, 2)), rng.uniform(-3, 3, 10)])
        a = sensor.read(p, EMPTY, gens(10, seed=1))
        b = sensor.read(p, EMPTY, gens(10, seed=1))
        for x, y in zip(a, b):
            for u, v in zip(x, y):
                np.testing.assert_array_equal(u, v)
        # Robot 0's readings depend on rngs[0] only.
        other = gens(10, seed=1)
        other[1:] = gens(10, seed=2)[1:]
        c = sensor.read(p, EMPTY, other)
        np.testing.assert_array_equal(c[0][1], a[0][1])
        assert not np.array_equal(c[1][1], a[1][1])

    def test_draw_order_is_range_then_bearing_per_neighbour(self):
        sensor = RangeBearingSensor(5.0, range_noise_m=0.1, bearing_noise_rad=0.2)
        p = poses((0, 0, 0), (1, 0), (0, 2))
        _, r, b = sensor.read(p, EMPTY, gens(3, seed=4))[0]
        z = gens(3, seed=4)[0].standard_normal(4)
        np.testing.assert_allclose(r, [1 + 0.1 * z[0], 2 + 0.1 * z[2]])
        np.testing.assert_allclose(b, [0.2 * z[1], math.pi / 2 + 0.2 * z[3]])

    def test_dead_robots_draw_nothing(self):
        sensor = RangeBearingSensor(5.0, range_noise_m=0.1)
        rngs = gens(3)
        state = rngs[1].bit_generator.state
        out = sensor.read(poses((0, 0), (1, 0), (0, 1)), EMPTY, rngs,
                          alive=np.array([True, False, True]))
        assert rngs[1].bit_generator.state == state
        assert list(out[0][0]) == [2]

    def test_zero_noise_draws_nothing(self):
        rngs = gens(2)
        state = [g.bit_generator.state for g in rngs]
        RangeBearingSensor(5.0).read(poses((0, 0), (1, 0)), EMPTY, rngs)
        assert [g.bit_generator.state for g in rngs] == state

    def test_noise_without_generators_is_an_error(self):
        with pytest.raises(ValueError, match="Generator"):
            RangeBearingSensor(5.0, range_noise_m=0.1).read(poses((0, 0), (1, 0)), EMPTY, None)


class TestProximityRing:
    def test_beam_angles(self):
        ring = ProximityRing(beams=4)
        np.testing.assert_allclose(ring.beam_angles_rad, [0, math.pi / 2, math.pi, 1.5 * math.pi])

    def test_wall_ahead_and_nothing_else(self):
        world = World(arena=(-5, -5, 1.0, 5))
        out = ProximityRing(beams=8, range_m=0.5).read(poses((0.5, 0, 0)), world, RB, None)
        assert out.shape == (1, 8)
        assert out[0, 0] == pytest.approx(0.5 - RB)
        np.testing.assert_allclose(out[0, 1:], 0.5)

    def test_heading_and_ccw_beam_order(self):
        world = World(arena=(-5, -5, 5, 0.6))    # wall to the north
        ring = ProximityRing(beams=4, range_m=1.0)
        out = ring.read(poses((0, 0, 0.0), (2, 0, math.pi / 2), (-2, 0, -math.pi / 2)),
                        world, RB, None)
        np.testing.assert_allclose(out[:, 1], [0.6 - RB, 1.0, 1.0])   # heading 0: left beam
        np.testing.assert_allclose(out[:, 0], [1.0, 0.6 - RB, 1.0])   # heading +pi/2: ahead
        np.testing.assert_allclose(out[:, 2], [1.0, 1.0, 0.6 - RB])   # heading -pi/2: behind

    def test_circle_obstacle(self):
        world = World([Circle((0.0, -1.0), 0.5)])
        out = ProximityRing(beams=4, range_m=1.0).read(poses((0, 0, 0)), world, RB, None)
        np.testing.assert_allclose(out[0], [1.0, 1.0, 1.0, 0.5 - RB])

    def test_other_robot_seen_own_body_ignored(self):
        p = poses((0, 0, 0), (0.6, 0, math.pi))
        out = ProximityRing(beams=8, range_m=0.5).read(p, EMPTY, RB, None)
        assert out[0, 0] == pytest.approx(0.6 - 2 * RB)
        assert out[1, 0] == pytest.approx(0.6 - 2 * RB)     # facing robot 0
        np.testing.assert_allclose(out[:, 1:][out[:, 1:] < 0.5], [])
        touching = ProximityRing(beams=1).read(poses((0, 0), (2 * RB, 0)), EMPTY, RB, None)
        np.testing.assert_allclose(touching[:, 0], [0.0, 0.5], atol=1e-12)

    def test_noise_only_on_hits_and_clipped(self):
        world = World(arena=(-5, -5, 0.3, 5))
        ring = ProximityRing(beams=8, range_m=0.5, noise_m=0.2)
        rngs = gens(1)
        reads = np.array([ring.read(poses((0, 0, 0)), world, RB, rngs)[0] for _ in range(500)])
        np.testing.assert_array_equal(reads[:, 2:7], 0.5)       # misses stay at range_m
        assert np.all((reads >= 0.0) & (reads <= 0.5))
        assert reads[:, 0].std() > 0.05

    def test_noise_draw_order_is_beam_order(self):
        world = World(arena=(-0.4, -0.4, 0.4, 0.4))             # every beam hits a wall
        ring = ProximityRing(beams=4, range_m=0.5, noise_m=0.01)
        p = poses((0, 0, 0))
        clean = ProximityRing(beams=4, range_m=0.5).read(p, world, RB, None)
        got = ring.read(p, world, RB, gens(1, seed=8))
        z = gens(1, seed=8)[0].standard_normal(4)
        np.testing.assert_allclose(got, clean + 0.01 * z)

    def test_noise_deterministic(self):
        world = World([Circle((0.5, 0.0), 0.1)], arena=(-1, -1, 1, 1))
        ring = ProximityRing(beams=8, range_m=0.9, noise_m=0.01)
        p = poses((0, 0, 0.1), (0, 0.6, 2.0), (-0.6, -0.4, -1.0))
        a = ring.read(p, world, RB, gens(3, seed=3))
        np.testing.assert_array_equal(a, ring.read(p, world, RB, gens(3, seed=3)))


def test_radio_links():
    p = poses((0, 0), (1, 0), (3, 0), (0, 1))
    links = radio_links(p, 1.5)
    expected = np.array([[0, 1, 0, 1], [1, 0, 0, 1], [0, 0, 0, 0], [1, 1, 0, 0]], dtype=bool)
    np.testing.assert_array_equal(links, expected)
    dead = radio_links(p, 1.5, alive=np.array([True, False, True, True]))
    assert not dead[1].any() and not dead[:, 1].any() and dead[0, 3]


def _read_flat_numpy(sensor, poses, rngs, alive):
    """RangeBearingSensor.read_flat as numpy computed it before hostsim/_kernels.c rab_pairs
    (without occlusion): the reference the kernel must equal bit for bit."""
    from hostsim.kinematics import wrap_angle
    from hostsim.sensors import _within
    p = np.asarray(poses, dtype=np.float64)
    dx, dy, seen = _within(p, sensor.range_m, alive)
    rows, cols = np.nonzero(seen)
    ux, uy = dx[rows, cols], dy[rows, cols]
    ranges = np.hypot(ux, uy)
    bearings = np.arctan2(uy, ux) - p[rows, 2]
    counts = np.count_nonzero(seen, axis=1)
    if sensor.range_noise_m > 0.0 or sensor.bearing_noise_rad > 0.0:
        ranges, bearings = sensor._add_noise(ranges, bearings, np.cumsum(counts), rngs)
    return cols.astype(np.int64), ranges, wrap_angle(bearings), counts


def test_rab_readings_are_the_numpy_formulations_bit_for_bit():
    rng = np.random.default_rng(5)
    for trial in range(400):
        n = int(rng.integers(1, 40))
        poses = np.column_stack([rng.uniform(-4, 4, (n, 2)), rng.uniform(-12, 12, n)])
        if trial % 4 == 0 and n > 2:          # edge cases: coincident robots, one exactly at the range
            poses[1, :2] = poses[0, :2]
            poses[2, :2] = poses[0, :2] + (2.5, 0.0)
            poses[0, 2] = math.pi
        if trial % 7 == 0:
            poses[:, :2] = np.round(poses[:, :2] * 4) / 4       # ties in distance and bearing
        alive = None if trial % 3 else rng.random(n) < 0.8
        noise = [(0.0, 0.0), (0.02, 0.0), (0.0, 0.05), (0.01, 0.03)][trial % 4]
        sensor = RangeBearingSensor(2.5, *noise)
        seeds = [[trial, i] for i in range(n)]
        got = sensor.read_flat(poses, World(), [np.random.default_rng(s) for s in seeds], alive)
        want = _read_flat_numpy(sensor, poses, [np.random.default_rng(s) for s in seeds], alive)
        for a, b in zip(got, want):
            assert a.dtype == b.dtype and a.tobytes() == b.tobytes()


@pytest.mark.parametrize("first", range(0, 300, 50))
def test_the_proximity_ring_kernel_is_its_numpy_reference_bit_for_bit(first):
    """ProximityRing.read in a world without circles (hostsim/_kernels.c proximity_ring) gives
    exactly the readings of its numpy formulation (ProximityRing._geometry): swarms from one
    robot to dense, robots touching each other and the walls, beams along a wall, polygons."""
    for case in range(first, first + 50):
        _check_proximity_ring_case(case)


def _check_proximity_ring_case(case):
    rng = np.random.default_rng(7000 + case)
    n = int(rng.choice([1, 2, 3, 8, 20]))
    arena = None if case % 5 == 0 else (-1.5, -1.0, 1.5, 1.0)
    obstacles = [] if case % 3 else [Polygon(((0.2, 0.2), (0.6, 0.25), (0.4, 0.7))),
                                    Polygon(((-0.9, -0.6), (-0.5, -0.6), (-0.5, -0.2), (-0.9, -0.2)))]
    world = World(obstacles, arena=arena)
    r = 0.18
    poses = np.column_stack([rng.uniform(-1.3, 1.3, n), rng.uniform(-0.8, 0.8, n), rng.uniform(-np.pi, np.pi, n)])
    if n >= 2 and case % 2:
        poses[1, :2] = poses[0, :2] + [2 * r, 0.0]            # touching bodies
    if arena is not None and case % 4 == 1:
        poses[0, 0] = arena[2] - r                            # on the wall
        poses[0, 2] = rng.choice([0.0, np.pi / 2, np.pi])     # beams along and into it
    beams = int(rng.choice([1, 3, 8, 24]))
    ring = ProximityRing(beams=beams, range_m=float(rng.choice([0.1, 0.5, 3.0])))
    got = ring.read(poses, world, r, None)
    p = np.ascontiguousarray(poses)
    ref = ring._geometry(p, (p[:, 2, None] + ring.beam_angles_rad[None, :]).reshape(-1), world, r)
    assert got.shape == (n, beams) and got.tobytes() == ref.tobytes()

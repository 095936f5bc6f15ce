"""Robot sensors computed from the world state: range-and-bearing, proximity ring, radio links.

Poses are (N, 3) float64 ``[x_m, y_m, theta_rad]``. Bearings are in the sensing robot's frame
(0 ahead, +pi/2 to the left) wrapped to (-pi, pi]. Noise comes only from the
``numpy.random.Generator`` of the sensing robot (``rngs[i]`` for robot i), drawn in a documented
order, so the same inputs and generators give bit-identical readings. With zero noise no
generator is touched (and ``rngs`` may be None).
"""
from __future__ import annotations

import math
from typing import Sequence

import numpy as np

from hostsim.kinematics import wrap_angle
from hostsim._kernels import proximity_ring, rab_pairs, ray_bodies_min
from hostsim.rays import RAY_EPS_M
from hostsim.world import World

TWO_PI = 2.0 * math.pi

Reading = tuple[np.ndarray, np.ndarray, np.ndarray]


def _alive_mask(n: int, alive) -> np.ndarray:
    """(N,) bool alive mask; None means everyone is alive."""
    if alive is None:
        return np.ones(n, dtype=bool)
    mask = np.asarray(alive, dtype=bool).reshape(-1)
    if len(mask) != n:
        raise ValueError(f"alive mask has {len(mask)} entries for {n} robots")
    return mask


def _check_rngs(rngs, n: int) -> None:
    if rngs is None or len(rngs) < n:
        got = "None" if rngs is None else f"{len(rngs)}"
        raise ValueError(f"noisy sensor needs one Generator per robot: {n} robots, got {got}")


def _pairwise(poses: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """dx, dy, squared distance (N, N): [i, j] is the vector from robot i to robot j, in m."""
    xy = poses[:, :2]
    dx = xy[None, :, 0] - xy[:, None, 0]
    dy = xy[None, :, 1] - xy[:, None, 1]
    return dx, dy, dx * dx + dy * dy


def _within(poses: np.ndarray, range_m: float, alive) -> tuple[np.ndarray, ...]:
    """dx, dy (N, N) and mask (N, N): i != j, both alive, centre distance <= range_m."""
    ok = _alive_mask(len(poses), alive)
    dx, dy, d2 = _pairwise(poses)
    mask = (d2 <= range_m * range_m) & ok[:, None] & ok[None, :]
    np.fill_diagonal(mask, False)
    return dx, dy, mask


def radio_links(poses: np.ndarray, range_m: float, alive=None) -> np.ndarray:
    """(N, N) bool: [i, j] true when j hears i (centre distance <= range_m, i != j, both alive)."""
    return _within(np.asarray(poses, dtype=np.float64), range_m, alive)[2]


class RangeBearingSensor:
    """Range-and-bearing board: sees every other robot within range_m (centre to centre).

    range_m, range_noise_m in m; bearing_noise_rad in rad (Gaussian standard deviations). With
    ``occlusion`` the line of sight between centres must not cross an obstacle.
    """

    def __init__(self, range_m: float, range_noise_m: float = 0.0,
                 bearing_noise_rad: float = 0.0, occlusion: bool = False):
        if range_m < 0.0 or range_noise_m < 0.0 or bearing_noise_rad < 0.0:
            raise ValueError("range and noise levels must be >= 0")
        self.range_m = float(range_m)
        self.range_noise_m = float(range_noise_m)
        self.bearing_noise_rad = float(bearing_noise_rad)
        self.occlusion = bool(occlusion)

    def read(self, poses: np.ndarray, world: World, rngs: Sequence[np.random.Generator] | None,
             alive=None) -> list[Reading]:
        """One (ids (k,) int64, ranges (k,) m, bearings (k,) rad) per robot, ids ascending.

        Visibility uses the true distance (<= range_m). Noise for robot i comes from rngs[i]:
        one standard-normal draw per channel per neighbour, neighbours in ascending id, range
        before bearing for each (a channel with zero noise draws nothing). Noisy ranges are
        clipped at 0 and bearings wrapped. Dead robots neither sense nor are sensed.
        """
        ids, ranges, bearings, counts = self.read_flat(poses, world, rngs, alive)
        ends = np.cumsum(counts)
        starts = ends - counts
        return [(ids[a:b], ranges[a:b], bearings[a:b]) for a, b in zip(starts.tolist(), ends.tolist())]

    def read_flat(self, poses: np.ndarray, world: World, rngs: Sequence[np.random.Generator] | None,
                  alive=None) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``read``'s readings of all robots in one piece: ids, ranges, bearings (K,), robot by
        robot, and counts (N,), the number of readings of each robot."""
        p = np.asarray(poses, dtype=np.float64)
        n = len(p)
        if n == 0:
            return np.zeros(0, np.int64), np.zeros(0), np.zeros(0), np.zeros(0, np.int64)
        noisy = self.range_noise_m > 0.0 or self.bearing_noise_rad > 0.0
        if not self.occlusion:        # in C (hostsim/_kernels.c rab_pairs), the arithmetic below
            m = n * (n - 1)
            ids, ranges, bearings = np.empty(m, np.int64), np.empty(m), np.empty(m)
            counts = np.empty(n, np.int64)
            k = rab_pairs(np.ascontiguousarray(p), _alive_mask(n, alive), self.range_m * self.range_m, n,
                          ids, ranges, bearings, counts, not noisy)
            ids, ranges, bearings = ids[:k], ranges[:k], bearings[:k]
            if not noisy:
                return ids, ranges, bearings, counts        # bearings wrapped in C
            ranges, bearings = self._add_noise(ranges, bearings, np.cumsum(counts), rngs)
            return ids, ranges, wrap_angle(bearings), counts
        dx, dy, seen = _within(p, self.range_m, alive)
        seen = self._unoccluded(p, world, seen)
        rows, cols = np.nonzero(seen)                  # row-major: by i, then ascending j
        ux, uy = dx[rows, cols], dy[rows, cols]
        ranges = np.hypot(ux, uy)
        bearings = np.arctan2(uy, ux) - p[rows, 2]
        counts = np.count_nonzero(seen, axis=1)
        if noisy:
            ranges, bearings = self._add_noise(ranges, bearings, np.cumsum(counts), rngs)
        return cols.astype(np.int64), ranges, wrap_angle(bearings), counts

    @staticmethod
    def _unoccluded(p: np.ndarray, world: World, seen: np.ndarray) -> np.ndarray:
        """Drop pairs whose centre-to-centre segment is blocked. ``seen`` is symmetric and so
        is a line of sight, so only i < j is tested and the answer mirrored."""
        i, j = np.nonzero(np.triu(seen, k=1))
        if len(i) == 0:
            return seen
        blocked = world.segment_blocked(p[i, :2], p[j, :2])
        clear = seen.copy()
        clear[i[blocked], j[blocked]] = False
        clear[j[blocked], i[blocked]] = False
        return clear

    def _add_noise(self, ranges, bearings, ends, rngs):
        """Noisy copies of the flat (K,) ranges and bearings; robot i's readings are
        [ends[i-1], ends[i]) and its draws come from rngs[i] (k_i x channels, row-major)."""
        _check_rngs(rngs, len(ends))
        sigmas = np.array([s for s in (self.range_noise_m, self.bearing_noise_rad) if s > 0.0])
        counts = np.diff(ends, prepend=0)
        draws = [rngs[i].standard_normal((k, len(sigmas)))
                 for i, k in enumerate(counts.tolist()) if k]
        if not draws:
            return ranges, bearings
        z = np.concatenate(draws) * sigmas              # row: one neighbour's draws
        col = 0
        if self.range_noise_m > 0.0:
            ranges = np.maximum(ranges + z[:, col], 0.0)
            col += 1
        if self.bearing_noise_rad > 0.0:
            bearings = bearings + z[:, col]
        return ranges, bearings


class ProximityRing:
    """A ring of `beams` infrared range beams on the body rim.

    Beam k points 2 pi k / beams rad counter-clockwise from the heading and reads the distance
    in m from the rim to the first obstacle, wall or other robot body, range_m when nothing is
    that close. noise_m is a Gaussian standard deviation in m, applied to hits only.
    """

    def __init__(self, beams: int = 8, range_m: float = 0.5, noise_m: float = 0.0):
        if beams < 1:
            raise ValueError(f"beams must be >= 1, got {beams}")
        if range_m <= 0.0 or noise_m < 0.0:
            raise ValueError("range_m must be > 0 and noise_m >= 0")
        self.beams = int(beams)
        self.range_m = float(range_m)
        self.noise_m = float(noise_m)
        self.beam_angles_rad = TWO_PI * np.arange(self.beams) / self.beams

    def read(self, poses: np.ndarray, world: World, body_radius_m: float,
             rngs: Sequence[np.random.Generator] | None) -> np.ndarray:
        """Readings (N, beams) in m, in [0, range_m].

        Robot i's noise comes from rngs[i]: one standard-normal draw per hit beam, in beam
        order; noisy readings are clipped to [0, range_m].
        """
        p = np.ascontiguousarray(poses, dtype=np.float64)
        n = len(p)
        angles = (p[:, 2, None] + self.beam_angles_rad[None, :]).reshape(-1)   # (N * beams,)
        segments = world.ray_segments()
        if segments is None or n == 0:
            dist = self._geometry(p, angles, world, body_radius_m)
        else:                           # in C (hostsim/_kernels.c proximity_ring); _geometry its reference
            dist = np.empty(n * self.beams)
            a, b = segments
            proximity_ring(p, np.cos(angles), np.sin(angles), a, b, dist, n, self.beams, len(a),
                           float(body_radius_m), self.range_m, RAY_EPS_M)
            dist = dist.reshape(n, self.beams)
        if self.noise_m > 0.0:
            _check_rngs(rngs, n)
            dist = self._noisy(dist, rngs)
        return dist

    def _geometry(self, p: np.ndarray, angles: np.ndarray, world: World, body_radius_m: float) -> np.ndarray:
        """read's noiseless readings (N, beams) in numpy and the C kernels of the parts: the
        reference of proximity_ring, which read uses when the world has no circles (a test
        compares), and read's path when it has."""
        n = len(p)
        d = np.column_stack([np.cos(angles), np.sin(angles)])
        origins = np.repeat(p[:, :2], self.beams, axis=0) + body_radius_m * d
        dist = world.raycast(origins, angles, self.range_m)                  # obstacles, walls
        # Every other body is a target too; a beam never sees its own body (it starts on that rim).
        return np.minimum(dist, self._bodies(p, origins, d, body_radius_m)).reshape(n, self.beams)

    def _bodies(self, p: np.ndarray, origins: np.ndarray, d: np.ndarray, r: float) -> np.ndarray:
        """(N * beams,) distance along each beam to the first other robot body (inf if none).

        A beam starts on its robot's rim and points outward along its own direction alpha, so it
        can enter body j (seen from robot i at distance |v| and bearing phi) only when
        |alpha - phi| <= asin(r / |v|). For each pair within reach only the beams in that window
        (widened by 1e-7 rad against rounding) are worked out, with the same arithmetic
        (``hostsim.rays.ray_circle_pairs``) as any ray against any circle; every other beam provably
        misses, so the readings are exactly those of testing every pair. In C
        (hostsim/_kernels.c ``ray_bodies_min``), bit for bit the numpy formulation it replaced."""
        n, k = len(p), self.beams
        best = np.full(n * k, np.inf)
        if n >= 2:
            ray_bodies_min(np.ascontiguousarray(p), np.ascontiguousarray(origins), np.ascontiguousarray(d), best,
                           n, k, self.range_m, float(r), RAY_EPS_M)
        return best

    def _noisy(self, dist: np.ndarray, rngs) -> np.ndarray:
        """dist (N, beams) with noise on hits: rngs[i] draws one value per hit beam of robot i."""
        hits = dist < self.range_m
        counts = np.count_nonzero(hits, axis=1)
        draws = [rngs[i].standard_normal(k) for i, k in enumerate(counts.tolist()) if k]
        if not draws:
            return dist
        out = dist.copy()
        # Boolean indexing is row-major, the same robot-then-beam order as the draws.
        out[hits] = np.clip(dist[hits] + self.noise_m * np.concatenate(draws), 0.0, self.range_m)
        return out

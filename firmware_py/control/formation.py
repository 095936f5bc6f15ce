"""Formation-graph helpers for the regular-polygon formation of seed 000 (section 3.3).

This module is the single source of truth for the desired shape: the firmware apps
``rf-polygon`` and ``ap-polygon`` and the host's metrics import it (``firmware_py.formation``
re-exports it). Standard library only (it runs on the robot).

Robots have ids 0..n-1; robot i should sit at vertex i of a regular n-gon of side d.

Graph (seed 000, section 3.3, Figure 3): robot i is connected to i±1 ("adjacent", length d) and
to i±2 ("diagonal", length d_diag), indices mod n. Seed eq. 36 (reconstructed as the chord
formula, see ALGORITHMS.md) gives

    d_diag = d * sin(2 pi / n) / sin(pi / n) = 2 d cos(pi / n).

More generally the true polygon puts robots i and j, k = min(|i-j|, n-|i-j|) steps apart, at
the chord distance

    chord(k) = d * sin(k pi / n) / sin(pi / n),       circumradius R = d / (2 sin(pi / n)).

Small n (checked, and tested):
  * n = 2: one edge 0-1, adjacent, length d.
  * n = 3: i+2 = i-1, so every "diagonal" coincides with an adjacent edge; the formula gives
    2 d cos(pi/3) = d, consistent. The graph is the triangle, all edges adjacent, length d.
  * n = 4: i+2 = i-2 is the square's diagonal; 2 d cos(pi/4) = d sqrt(2). Complete graph,
    4 adjacent edges and 2 diagonals.
  * n = 5: 2 d cos(pi/5) = d (1 + sqrt 5)/2, the pentagon's diagonal. Complete graph, 5 + 5.
  * n >= 6: i±3 and farther are not connected (the seed: "graphs ... of less than 6 robots
    will be fully connected"); those pairs are where false formations come from.
When a pair is both i±1 and i±2 apart (only n = 3) it is classified "adjacent".
"""
from __future__ import annotations

import math

ADJACENT = "adjacent"
DIAGONAL = "diagonal"


def _check(n: int, i: int | None = None, j: int | None = None) -> None:
    if n < 1:
        raise ValueError(f"n must be >= 1, got {n}")
    for k in (i, j):
        if k is not None and not 0 <= k < n:
            raise ValueError(f"robot id {k} out of range 0..{n - 1}")


def ring_steps(n: int, i: int, j: int) -> int:
    """Number of polygon steps between vertices i and j: min(|i-j|, n-|i-j|), in 0..n//2."""
    _check(n, i, j)
    k = abs(i - j) % n
    return min(k, n - k)


def chord_length(n: int, d: float, steps: int) -> float:
    """Distance in m between two vertices ``steps`` apart on the regular n-gon of side d (m)."""
    if n < 2:
        raise ValueError("a polygon needs n >= 2")
    if steps == 0:
        return 0.0
    return d * math.sin(steps * math.pi / n) / math.sin(math.pi / n)


def diagonal_length(n: int, d: float) -> float:
    """Seed eq. 36: length in m of the i±2 edge, 2 d cos(pi/n) (= d for n = 3)."""
    return 2.0 * d * math.cos(math.pi / n)


def edge_kind(n: int, i: int, j: int) -> str | None:
    """"adjacent" for i±1, "diagonal" for i±2, None for i == j or an unconnected pair."""
    s = ring_steps(n, i, j)
    if s == 1:
        return ADJACENT
    if s == 2:
        return DIAGONAL
    return None


def polygon_edges(n: int) -> list[tuple[int, int]]:
    """Edges (i, j), i < j, each once, of the seed-000 n-gon graph; sorted."""
    _check(n)
    return [(i, j) for i in range(n) for j in range(i + 1, n) if edge_kind(n, i, j) is not None]


def polygon_desired_distance(n: int, d: float, i: int, j: int) -> float:
    """Desired distance in m between robots i and j (i != j) in the regular n-gon of side d.

    For graph edges this is the edge length (d adjacent, 2 d cos(pi/n) diagonal); for an
    unconnected pair it is the distance the pair has in the true polygon (the chord), which no
    control law enforces directly.
    """
    s = ring_steps(n, i, j)
    if s == 0:
        raise ValueError("i and j must differ")
    if s == 2:
        return diagonal_length(n, d)   # eq. 36 as written; equal to chord_length(n, d, 2)
    return chord_length(n, d, s)


def shortest_unconnected_length(n: int, d: float) -> float | None:
    """Shortest distance between two unconnected robots of the true polygon (i±3), or None for
    n <= 5 where the graph is complete."""
    if n <= 5:
        return None
    return chord_length(n, d, 3)


def polygon_positions(n: int, d: float) -> list[tuple[float, float]]:
    """Vertex i of the regular n-gon of side d (m), counter-clockwise, centred at the origin,
    vertex 0 on the +x axis. n = 1 gives the origin; n = 2 two points d apart on the x axis."""
    _check(n)
    if n == 1:
        return [(0.0, 0.0)]
    r = d / (2.0 * math.sin(math.pi / n))
    return [(r * math.cos(2.0 * math.pi * i / n), r * math.sin(2.0 * math.pi * i / n))
            for i in range(n)]


KIND_NONE, KIND_ADJ, KIND_DIAG, KIND_SELF = 0, 1, 2, 3   # neighbour_tables' edge kinds


def neighbour_tables(n: int, robot_id: int, d: float) -> tuple[list[int], list[float]]:
    """Robot ``robot_id``'s per-id tables for the n-gon of side d: the edge kind to every id
    (KIND_ADJ, KIND_DIAG, KIND_NONE, or KIND_SELF for itself) and its desired distance (0 where
    there is no edge). Built once at start-up, so the control loop only indexes lists."""
    kinds = [KIND_NONE] * n
    dists = [0.0] * n
    for j in range(n):
        if j == robot_id:
            kinds[j] = KIND_SELF
            continue
        kind = edge_kind(n, robot_id, j)
        if kind is not None:
            kinds[j] = KIND_ADJ if kind == ADJACENT else KIND_DIAG
            dists[j] = polygon_desired_distance(n, d, robot_id, j)
    return kinds, dists

class ActivationDistance:
    """Seed 000's false-formation avoidance (eq. 38, Table 1 in seconds), shared by rf-polygon
    and ap-polygon (their docstrings give each choice): unconnected pairs closer than

        d_a = max(a / b, d_floor)

    repel. While a temporary link is active and the total energy E_tot did not decrease by at
    least avoid_min_decay_per_s * E_tot * dt since the last tick, b grows by beta * dt and c
    by dt; when c exceeds c_max, b and c reset and a grows by a_step (back to a_0 past a_max).
    d_floor = d_diag + avoid_floor_frac * (d_3 - d_diag) when avoid_floor (0 otherwise).
    """

    __slots__ = ("a0", "a_step", "a_max", "beta", "c_max", "min_decay", "floor",
                 "a", "b", "c", "d_a", "resets", "e_prev")

    def __init__(self, p: dict, n: int, d: float):
        self.a0 = float(p["avoid_a0_nd"]) * n * d
        self.a_step = float(p["avoid_a_step_edges"]) * d
        self.a_max = float(p["avoid_a_max_nd"]) * n * d
        self.beta = float(p["avoid_beta_per_s"])
        self.c_max = float(p["avoid_c_max_s"])
        self.min_decay = float(p["avoid_min_decay_per_s"])
        d3 = shortest_unconnected_length(n, d)
        self.floor = 0.0
        if p["avoid_floor"] and d3 is not None:
            dd = diagonal_length(n, d)
            self.floor = dd + float(p["avoid_floor_frac"]) * (d3 - dd)
        self.a = self.a0
        self.b = 1.0
        self.c = 0.0
        self.d_a = max(self.a / self.b, self.floor)
        self.resets = 0                                # c > c_max resets so far
        self.e_prev = -1.0                             # E_tot of the previous tick (< 0: none)

    def update(self, e_tot: float, inside: bool, dt: float, adapt: bool = True) -> None:
        """One tick: adapt d_a (when ``adapt``: temporary links are in use) and remember E_tot."""
        if adapt:
            prev = self.e_prev
            if prev >= 0.0 and inside and e_tot - prev >= -self.min_decay * prev * dt:
                self.b += self.beta * dt
                self.c += dt
                if self.c > self.c_max:
                    self.b = 1.0
                    self.c = 0.0
                    self.a += self.a_step
                    if self.a > self.a_max:
                        self.a = self.a0
                    self.resets += 1
            da = self.a / self.b
            self.d_a = da if da > self.floor else self.floor
        self.e_prev = e_tot


class StallKick:
    """rf-polygon's random stall kick (docs/rf-polygon.md 7.): when E_tot has not fallen by
    kick_progress_frac within kick_stall_s (and is above the energy of an RMS edge error of
    kick_error_frac * d, in free mode), drive an arc for kick_s at a random speed in +-(0.5..1)
    v_max and a turn rate uniform in +-kick_omega_frac * omega_max."""

    __slots__ = ("stall", "frac", "e_min", "length", "w_max", "v_max",
                 "e_ref", "t_ref", "until", "v", "omega", "count")

    def __init__(self, p: dict, n: int, d: float, k: float, v_max: float, omega_max: float):
        self.stall = float(p["kick_stall_s"])
        self.frac = float(p["kick_progress_frac"])
        err = float(p["kick_error_frac"]) * d
        self.e_min = k * len(polygon_edges(n)) * err * err
        self.length = float(p["kick_s"])
        self.w_max = float(p["kick_omega_frac"]) * omega_max
        self.v_max = v_max
        self.e_ref = -1.0                              # E_tot at the last progress (< 0: none)
        self.t_ref = 0.0
        self.until = -math.inf                         # the current kick runs until then
        self.v = 0.0
        self.omega = 0.0
        self.count = 0                                 # kicks so far

    def stalled(self, t_s: float, e_tot: float, free: bool) -> bool:
        """True when a kick should start."""
        if t_s < self.until:
            return False
        ref = self.e_ref
        if ref < 0.0 or e_tot > ref or e_tot < (1.0 - self.frac) * ref:
            self.e_ref = e_tot                         # progress (or a rise): restart the window
            self.t_ref = t_s
            return False
        if t_s - self.t_ref >= self.stall and e_tot > self.e_min and free:
            self.e_ref = -1.0                          # the window restarts after the kick
            return True
        return False

    def start(self, t_s: float, rng) -> None:
        sign = 1.0 if rng.random() < 0.5 else -1.0
        self.v = sign * self.v_max * (0.5 + 0.5 * rng.random())
        self.omega = (2.0 * rng.random() - 1.0) * self.w_max
        self.until = t_s + self.length
        self.count += 1


def target_pull(goal, nb_x: list, nb_y: list, valid: int, front: bool, centroid: bool,
                r0: float, ramp: float, k_t: float) -> tuple[float, float, float, float] | None:
    """rf-polygon's target input (docs/rf-polygon.md 9.) toward ``goal`` (range, bearing, or
    None) with the first ``valid`` robots seen at (nb_x, nb_y): (pull x, pull y, its direction
    phi, 0.5 move E_t), or None without a target or inside r0. ``front``: r_ref is the smallest
    range to the target of this robot and those it sees; ``centroid``: phi is the target's
    bearing from the centroid of this robot and those it sees."""
    if goal is None:
        return None
    r_ref, tgt_phi = goal
    if front or centroid:
        gx = r_ref * math.cos(tgt_phi)             # the target in this robot's frame
        gy = r_ref * math.sin(tgt_phi)
        if front:                                  # the nearest robot's range to the target
            for q in range(valid):
                rq = math.hypot(nb_x[q] - gx, nb_y[q] - gy)
                if rq < r_ref:
                    r_ref = rq
        if centroid and valid:                     # bearing of the target from the centroid
            cx = cy = 0.0
            for q in range(valid):
                cx += nb_x[q]
                cy += nb_y[q]
            cx /= valid + 1
            cy /= valid + 1
            if math.hypot(gx - cx, gy - cy) > 1e-12:
                tgt_phi = math.atan2(gy - cy, gx - cx)
    rho = r_ref - r0
    if not rho > 0.0:
        return None
    if rho > ramp:
        rho = ramp
    pull = k_t * rho                               # 0.5 move |grad E_t| = 0.5 * 2 k_t rho
    return (pull * math.cos(tgt_phi), pull * math.sin(tgt_phi), tgt_phi,
            0.5 * k_t * rho * rho)                 # 0.5 move E_t (seed eq. 60)

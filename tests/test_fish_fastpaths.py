"""fish-school's fast paths against the app as it was before them (``RefFish`` below: the
methods of main at de534a1, verbatim), on random observations: the same commands, the same
telemetry, tick after tick. The changed methods: _neighbours (a refilled pool of points),
_beams (per-K trig table, a range window on the robots), _own_group -> _outside_group (a grid
search that stops once the sector holds no unreached robot; a plain scan when the grid would
be too large), _sweep_from, _second (stops at the first range that cannot win), _select (the
first robot in the sector), _drive and _govern (sorted-prefix and early exits, cos/sin carried
in the hit), step (the SB prefix)."""
from __future__ import annotations

import math
import random

from hypothesis import given, settings, strategies as st

from firmware_py.app import Command, Geometry, Neighbour, Observation, reverse_gear, wrap_angle
from firmware_py.apps.fish_school import (MODE_LOST, MODE_MAINTENANCE, MODE_PARTITION, MODE_UNIFICATION,
                                          _SLIDE_PASSES, _TINY, _TWO_PI, FishSchool, _dist, _Pt)

def ref_second(s1: _Pt, pts: list[_Pt]) -> _Pt | None:
    """s2 = argmin_j |p_s1 - p_j| + |p_j - p_i| over pts other than s1 (first in pts on a tie)."""
    best = None
    best_c = math.inf
    for p in pts:
        if p is s1:
            continue
        c = _dist(s1, p) + p.r
        if c < best_c:
            best, best_c = p, c
    return best


class RefFish(FishSchool):
    """fish-school as it was before its fast paths (main at de534a1): the reference."""

    @staticmethod
    def _neighbours(obs: Observation) -> list[_Pt]:
        """Valid readings as points, sorted by (range, bearing): every later choice and every
        sum runs in this order, so the result does not depend on the order the sensor lists
        its readings in."""
        pts = []
        for nb in obs.neighbours:
            r, a = nb.range_m, nb.bearing_rad
            if r > 0.0 and math.isfinite(r) and math.isfinite(a):
                pts.append((r, wrap_angle(a)))
        pts.sort()
        return [_Pt(r, a) for r, a in pts]

    def _beams(self, obs: Observation, pts: list[_Pt]) -> list:
        """Per beam: (alpha, rho, hx, hy) for an obstacle hit (rad, m from the rim, hit point in
        m), None for an open beam (no hit, or a hit on a visible robot's body)."""
        prox = obs.proximity_m
        k = len(prox)
        pmax = obs.proximity_max_m
        body = self._body
        reach2 = (body + self._tol) ** 2
        out: list = []
        for b in range(k):
            rho = prox[b]
            if not (rho < pmax) or not math.isfinite(rho):     # no hit (or NaN)
                out.append(None)
                continue
            rho = max(rho, 0.0)
            alpha = _TWO_PI * b / k
            hx = (body + rho) * math.cos(alpha)
            hy = (body + rho) * math.sin(alpha)
            robot = False
            for p in pts:
                if (hx - p.x) ** 2 + (hy - p.y) ** 2 < reach2:
                    robot = True
                    break
            out.append(None if robot else (alpha, rho, hx, hy))
        return out

    def _sweep_from(self, du: list[_Pt], ref: _Pt, sense: float) -> tuple[float, _Pt]:
        """Seed 4.4 sweep (sense -1 clockwise, +1 counter-clockwise): total turn and last hit."""
        cur = ref
        total = 0.0
        used = {id(ref)}
        while total < _TWO_PI:
            nxt = None
            nxt_d = 0.0
            for q in du:
                if id(q) in used:
                    continue
                d = math.fmod(sense * (q.a - cur.a) + 4.0 * math.pi, _TWO_PI)
                if 0.0 < d <= self._sweep and d > nxt_d:
                    nxt, nxt_d = q, d
            if nxt is None:
                break
            used.add(id(nxt))
            total += nxt_d
            cur = nxt
        return total, cur

    def _own_group(self, pts: list[_Pt]) -> set[int]:
        """ids of the visible robots connected to this robot by links shorter than the group
        range, computed from this robot's own readings (its local view of its group)."""
        gr2 = self._g_range * self._g_range
        group = [p for p in pts if p.r < self._g_range]
        seen = {id(p) for p in group}
        k = 0
        while k < len(group):
            p = group[k]
            k += 1
            for q in pts:
                if id(q) not in seen and (p.x - q.x) ** 2 + (p.y - q.y) ** 2 < gr2:
                    seen.add(id(q))
                    group.append(q)
        return seen

    def _unification(self, pts: list[_Pt], g: float | None) -> tuple[_Pt, _Pt | None] | None:
        """(s1, s2) of the unification rule, or None when UA is empty."""
        mine = self._own_group(pts)
        others = [p for p in pts if id(p) not in mine]
        if g is not None:
            others = self._in_sector(others, g, self._u_sector)
        if not others:
            return None
        du = [p for p in pts if p.r < self._g_range]
        if not du:
            return others[0], ref_second(others[0], pts)
        if g is None:
            ref = du[0]
        else:
            ref = min(du, key=lambda p: (abs(wrap_angle(p.a - g)), p.r, p.a))
        cw, rn = self._sweep_from(du, ref, -1.0)
        ccw, ln = self._sweep_from(du, ref, 1.0)
        span = cw + ccw
        if span >= _TWO_PI - self._sweep:
            return None                                   # surrounded by its group
        lo = rn.a - self._margin
        width = span + 2.0 * self._margin
        ua = [p for p in others if math.fmod(p.a - lo + 4.0 * math.pi, _TWO_PI) > width]
        if not ua:
            return None
        s1 = ua[0]
        s2 = rn if _dist(s1, rn) + rn.r <= _dist(s1, ln) + ln.r else ln
        return s1, s2

    def _select(self, pts: list[_Pt], goal, beams,
                obs_max: float) -> tuple[str, _Pt | None, _Pt | None]:
        """The mode and (s1, s2) in the seed's priority (the module docstring)."""
        g = None if goal is None or goal[0] <= self._arrival else goal[1]
        ref = 0.0 if g is None else g
        if self._partition and beams and self._constraint(beams, ref):
            f = self._passage(beams, ref, self._body + obs_max)
            if f is not None:
                self.passage = f
                cand = self._in_sector(pts, f, self._sector)
                s1 = cand[0] if cand else self._virtual(f)
                return MODE_PARTITION, s1, self._second_or_virtual(s1, pts, g)
        if self._unify and pts:
            pair = self._unification(pts, g)
            if pair is not None:
                return MODE_UNIFICATION, pair[0], pair[1]
        if g is not None:
            cand = self._in_sector(pts, g, self._sector)
            s1 = cand[0] if cand else self._virtual(g)
        elif pts:
            s1 = pts[0]
        else:
            return MODE_LOST, None, None
        return MODE_MAINTENANCE, s1, self._second_or_virtual(s1, pts, g)

    def _second_or_virtual(self, s1: _Pt, pts: list[_Pt], g: float | None) -> _Pt | None:
        if s1.virtual and self._lead_straight:
            return None
        s2 = ref_second(s1, pts)
        if s2 is None and g is not None and not s1.virtual:
            s2 = self._virtual(g)
        return s2

    def _drive(self, tx: float, ty: float, v_lim: float, pts: list[_Pt], beams,
               dt: float) -> Command:
        """(v, omega) toward the target with the safety layer (the module docstring)."""
        ux, uy = tx, ty
        close = [p for p in pts if p.r < self._safety]
        for p in close:
            push = self._k_s * (self._safety - p.r) / p.r
            ux -= push * p.x
            uy -= push * p.y
        if self._slide > 0.0 and close:
            contact = 2.0 * self._body + self._clear
            span = max(self._safety - contact, _TINY)
            for _ in range(_SLIDE_PASSES):             # one slide can undo another: repeat
                for p in close:
                    cx, cy = p.x / p.r, p.y / p.r
                    a = ux * cx + uy * cy              # what still drives toward the robot
                    if a > 0.0:
                        la = min(1.0, (self._safety - p.r) / span) * a
                        side = 1.0
                        if self._slide_along and ux * cy - uy * cx < 0.0:
                            side = -1.0                # u already passes it on the left
                        ux += la * (side * self._slide * cy - cx)
                        uy -= la * (side * self._slide * cx + cy)
        o_span = max(self._R - self._clear, _TINY)
        for hit in beams:
            if hit is not None and hit[1] < self._R:
                cx, cy = math.cos(hit[0]), math.sin(hit[0])
                a = ux * cx + uy * cy                  # what drives toward the hit
                if a > 0.0:
                    la = min(1.0, (self._R - hit[1]) / o_span) * a
                    ux -= la * cx
                    uy -= la * cy
                if hit[1] < self._push:
                    push = self._k_o * (self._push - hit[1])
                    ux -= push * cx
                    uy -= push * cy
        norm = math.hypot(ux, uy)
        if norm < self._arrive:
            return Command(0.0, 0.0)
        dth = math.atan2(uy, ux)
        if self._reverse:
            self._dir, err = reverse_gear(self._dir, dth, self._rev_thr)
        else:
            self._dir, err = 1, dth
        w = max(-self._w_max, min(self._w_max, self._k_w * err))
        if norm < self._turn_full:
            w *= norm / self._turn_full
        v = 0.0
        align = math.cos(err)
        if align > 0.0:
            v = self._dir * min(v_lim, self._k_v * norm) * align
            self._braking = False
            v = self._govern(v, pts, beams, dt, w)
            if self._braking:
                w = self._hold_turn(w)
        return Command(v, w)

    def _govern(self, v: float, pts: list[_Pt], beams, dt: float, w: float = 0.0) -> float:
        """Speed governor with a braking model [OURS]. Moving at speed s, the robot commanded
        now and told to stop at the next tick travels at most

            s (lag + dt) + s^2 / (2 a)          (lag = motor_lag_s, a = brake_mps2)

        toward what lies ahead of its motion; that must fit in governor_share of the gap
        (minus clearance_m) to each robot ahead (the other robot, running the same rule, may
        close its own share) and governor_wall_share of the gap to each obstacle hit, both
        divided by the cosine c between the motion and the bearing (the larger of c now and c
        after turning at w for lag + dt). s is the larger of the command and the measured wheel
        speed: when the measured speed already exceeds the limit, the command is 0 (brake)."""
        if dt <= 0.0 or v == 0.0:
            return v
        sgn = 1.0 if v > 0.0 else -1.0
        T = self._lag + dt
        turn = w * T if self._turn_aware else 0.0
        ct, st = math.cos(turn), math.sin(turn)
        budget = math.inf
        contact = 2.0 * self._body + self._clear
        for p in pts:
            cx, cy = p.x / p.r, p.y / p.r
            c = max(sgn * cx, sgn * (cx * ct + cy * st))
            if c > 1e-9:
                budget = min(budget, self._share * (p.r - contact) / c)
        for hit in beams:
            if hit is not None:
                cx, cy = math.cos(hit[0]), math.sin(hit[0])
                c = max(sgn * cx, sgn * (cx * ct + cy * st))
                if c > 1e-9:
                    budget = min(budget, self._share_wall * (hit[1] - self._clear) / c)
        if budget == math.inf:
            return v
        if budget <= 0.0:
            return 0.0
        a = self._brake
        lim = a * (math.sqrt(T * T + 2.0 * budget / a) - T)
        if sgn * self._v_meas > lim:
            self._braking = True
            return 0.0
        return sgn * min(abs(v), lim)

    def step(self, obs: Observation) -> Command:
        all_pts = self._neighbours(obs)
        wl, wr = obs.wheel_vel_rad_s
        self._v_meas = 0.5 * self._r_wheel * (wl + wr)
        self._w_meas = self._r_wheel * (wr - wl) / self._axle
        pts = [p for p in all_pts if p.r <= self._sb]
        goal = self._goal(obs)
        beams = self._beams(obs, all_pts)
        self.goal_bearing = None if goal is None else goal[1]
        self.passage = None
        mode, s1, s2 = self._select(pts, self._goal_seen(goal, pts), beams,
                                    obs.proximity_max_m)
        self.mode = mode
        self.s1 = None if s1 is None else (s1.x, s1.y)
        self.s2 = None if s2 is None else (s2.x, s2.y)
        self.s1_virtual = s1 is not None and s1.virtual
        if s1 is None:
            self.target = None
            self._stalled_s = self._kick_left_s = 0.0
            return self._lost(obs, all_pts, beams)
        tx, ty = self._target(s1, s2)
        self.target = (tx, ty)
        dt = max(obs.dt_s, 0.0)
        if self._kick_left_s > 0.0:
            return self._kick(all_pts, beams, dt)
        v_lim = self._v_lead if s1.virtual else self._v_max
        cmd = self._drive(tx, ty, v_lim, all_pts, beams, dt)
        if self._kick_on:
            jammed = abs(cmd.v_mps) < self._stall_v and math.hypot(tx, ty) > self._stall_tgt
            self._stalled_s = self._stalled_s + dt if jammed else 0.0
            if self._stalled_s >= self._stall_s:
                self._stalled_s = 0.0
                self._kick_left_s = self._kick_s
                self._kick_omega = (2.0 * self.rng.random() - 1.0) * self._kick_w
                self.kicks += 1
                return self._kick(all_pts, beams, dt)
        return cmd


# ------------------------------------------------------------------------------ the inputs
special = st.sampled_from([0.0, -0.1, math.nan, math.inf])


@st.composite
def readings(draw):
    """(range, bearing) pairs: a jittered lattice patch around the robot, maybe a second patch
    (another school), scattered robots, now and then an invalid reading or a duplicate."""
    out = []
    d = draw(st.sampled_from([0.45, 0.6, 0.7]))
    for _ in range(draw(st.integers(0, 2))):
        ox, oy = draw(st.floats(-3.5, 3.5)), draw(st.floats(-3.5, 3.5))
        n = draw(st.integers(1, 5))
        keep = draw(st.floats(0.4, 1.0))
        rnd = random.Random(draw(st.integers(0, 2**31)))
        for i in range(-n, n + 1):
            for j in range(-n, n + 1):
                if rnd.random() > keep:
                    continue
                x = ox + i * d * 0.866 + rnd.gauss(0.0, 0.04)
                y = oy + j * d + (0.5 * d if i % 2 else 0.0) + rnd.gauss(0.0, 0.04)
                r = math.hypot(x, y)
                if r > 0.25:
                    out.append((r, math.atan2(y, x) + rnd.choice([0.0, 0.0, _TWO_PI, -_TWO_PI])))
    out += draw(st.lists(st.tuples(st.floats(0.2, 4.0), st.floats(-7.0, 7.0)), max_size=6))
    if out and draw(st.booleans()):
        out.append(out[draw(st.integers(0, len(out) - 1))])              # a duplicate reading
    out += draw(st.lists(st.tuples(special, st.floats(-3.0, 3.0)), max_size=1))
    out += draw(st.lists(st.tuples(st.floats(0.3, 2.0), st.sampled_from([math.nan, math.inf])), max_size=1))
    draw(st.randoms()).shuffle(out)
    return out


@st.composite
def observation(draw, beams, prox_max):
    prox = [prox_max if draw(st.integers(0, 2)) else draw(st.floats(-0.05, prox_max)) for _ in range(beams)]
    if draw(st.integers(0, 9)) == 0:
        prox[draw(st.integers(0, beams - 1))] = draw(st.sampled_from([math.nan, -math.inf]))
    goals = draw(st.lists(st.tuples(st.floats(0.1, 12.0), st.floats(-4.0, 4.0)), max_size=2))
    wheels = (draw(st.floats(-12.0, 12.0)), draw(st.floats(-12.0, 12.0)))
    return Observation(dt_s=0.1, neighbours=[Neighbour(-1, r, a) for r, a in draw(readings())],
                             proximity_m=prox, proximity_max_m=prox_max, goals=goals, wheel_vel_rad_s=wheels)


PARAMS = [{}, {"goal_from_centroid": False}, {"d_u_m": 0.05}, {"sensing_boundary_m": 1.5},
          {"lost_behaviour": "wander", "stall_s": 0.2, "stall_target_m": 0.0, "stall_v_mps": 10.0},
          {"slide_along": False, "governor_turn": False, "allow_reverse": False, "lead_straight": False},
          {"unify_sector_half_rad": 3.2, "group_range_frac": 1.5}, {"governor_share": -0.5},
          {"proximity_robot_tol_m": 0.0},   # the least the spec allows (a length: >= 0)
          {"partition": False, "unification": False}]


def state(app, cmd):
    return repr((cmd.v_mps, cmd.omega_rad_s, cmd.radio, app.mode, app.goal_bearing, app.s1, app.s2,
                 app.s1_virtual, app.target, app.passage, app._dir, app._braking, app._stalled_s,
                 app._kick_left_s, app._kick_omega, app.kicks, app._wander_until, app._wander_omega))


@settings(max_examples=250, deadline=None)
@given(st.sampled_from(PARAMS), st.sampled_from([(16, 2.0), (8, 0.5), (64, 2.0)]), st.data())
def test_fish_step_equals_the_reference(params, ring, data):
    fast = FishSchool(0, 30, dict(params), Geometry(), random.Random(5))
    ref = RefFish(0, 30, dict(params), Geometry(), random.Random(5))
    for tick in range(data.draw(st.integers(1, 4))):
        obs = data.draw(observation(*ring))
        obs.tick, obs.t_s = tick, 0.1 * tick
        assert state(fast, fast.step(obs)) == state(ref, ref.step(obs))


def pts_of(obs):
    return [(p.r, p.a, p.x, p.y, p.virtual) for p in obs]


@settings(max_examples=200, deadline=None)
@given(st.sampled_from(PARAMS), st.data())
def test_fish_parts_equal_the_reference(params, data):
    """The parts one by one, on the same points (identities compared where the law picks one)."""
    fast = FishSchool(0, 30, dict(params), Geometry(), random.Random(5))
    ref = RefFish(0, 30, dict(params), Geometry(), random.Random(5))
    obs = data.draw(observation(16, 2.0))
    pts = fast._neighbours(obs)
    assert pts_of(pts) == pts_of(ref._neighbours(obs))
    hits, ref_hits = fast._beams(obs, pts), ref._beams(obs, pts)
    assert [h if h is None else h[:4] for h in hits] == ref_hits
    assert all(h is None or h[4:] == (math.cos(h[0]), math.sin(h[0])) for h in hits)
    g = data.draw(st.one_of(st.none(), st.floats(-4.0, 4.0)))
    assert fast._unification(pts, g) == ref._unification(pts, g)
    if pts:
        s1 = pts[data.draw(st.integers(0, len(pts) - 1))]
        from firmware_py.apps.fish_school import _second
        assert _second(s1, pts) is ref_second(s1, pts)
    for direction in (0.0, 1.0, -3.0, 3.1):
        cand = fast._in_sector(pts, direction, 0.5)
        assert fast._first_in_sector(pts, direction, 0.5) is (cand[0] if cand else None)
    for v, w in ((0.3, 0.0), (-0.2, 1.5), (0.1, -2.0)):
        fast._v_meas = ref._v_meas = data.draw(st.floats(-0.5, 0.5))
        fast._braking = ref._braking = False
        assert fast._govern(v, pts, hits, 0.1, w) == ref._govern(v, pts, ref_hits, 0.1, w)
        assert fast._braking == ref._braking

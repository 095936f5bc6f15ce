"""fish-school: seed 004, Lee & Chong's fish-school flocking, as a differential-drive controller.

Each robot picks one or two neighbours (or a virtual one at an obstacle or the goal) by its
mode and steers to the local-interaction target between them, under a braking governor. The
law, its equations (numbered as the comments cite them) and the choices behind it:
docs/fish-school.md. The lattice geometry is control.lattice's, the sensing control.sensing's.
"""
from __future__ import annotations

import math

from ..app import App, Command, Observation, register
from ..control import TWO_PI as _TWO_PI, reverse_gear, wrap_angle  # noqa: F401  (_TWO_PI: tests)
from ..control.drive import stop_speed
from ..control.lattice import (dist as _dist, first_in_sector, in_sector, local_interaction,  # noqa: F401
                               passage, second as _second, unification)
from ..control.sensing import Pt as _Pt, nearest_goal, open_beams, points
from ..params import POSITIVE, ParamSpec

_GOV_MARGIN = 1.0 + 1e-9     # _govern's early exit: a bound this far above the budget cannot lower it
_TINY = 1e-9
_SLIDE_PASSES = 3

MODE_MAINTENANCE, MODE_PARTITION, MODE_UNIFICATION, MODE_LOST = (
    "maintenance", "partition", "unification", "lost")


@register
class FishSchool(App):
    """Seed 004 fish-school flocking: maintenance, partition, unification, tracking."""
    name = "fish-school"
    ROBOT_PARAMS = {"motor_lag_s": "motor_time_constant_s", "brake_mps2": "max_accel_mps2"}   # from the Geometry

    FORMATION_EDGE_PARAM = "d_u_m"        # the scenario's formation.edge_m is d_u
    DEFAULTS: dict = {                    # the reason behind each: docs/fish-school.md, Parameters
        # --- lattice and neighbour selection -------------------------------------------------
        "d_u_m": 0.6,                     # m, lattice spacing d_u (seed: "a uniform distance")
        "sensing_boundary_m": 3.0,        # m, SB: robots beyond it are ignored (ours; 5 d_u)
        "virtual_distance_m": 1.2,        # m, d_v of the virtual point (ours; > d_u: a leader still pulls)
        "sector_half_rad": math.pi / 6,   # rad, half-width of A(G) and A(f_max) (ours; 60 deg sector)
        "lead_straight": True,            # a virtual s1 is driven at straight, no s2 (ours; seed: a wiggle)
        "goal_from_centroid": True,       # G from the centroid of this robot and those it sees (ours)
        "goal_arrival_m": 0.5,            # m, that centroid this close to the goal: no G (ours; 0 = never)
        # --- partition (geographic constraint) ----------------------------------------------
        "partition": True,                # seed 4.3 on/off (off: walls only via the safety layer)
        "constraint_range_m": 1.5,        # m from the rim: an obstacle hit this close is a constraint ...
        "constraint_fov_rad": 1.4,        # rad, ... if less than this from G (heading without G)
        "passage_min_width_m": 0.5,       # m, narrower openings are not passageways (0.36 m body)
        "passage_fov_rad": 2.0,           # rad, passages with a bisector farther from G are ignored
        # --- unification ------------------------------------------------------------------------
        "unification": True,              # seed 4.4 on/off
        "group_range_frac": 1.2,          # 1, group links and D_u: closer than this * d_u (seed: d_u)
        "unify_sweep_rad": math.radians(75.0),   # rad, sweep step (seed 60 deg + 15 deg tolerance)
        "unify_margin_rad": math.radians(20.0),  # rad, the group cone is widened by this each side
        "unify_sector_half_rad": math.pi / 2,    # rad, half-width of A(G) for UA (ours)
        # --- motion (ours) ----------------------------------------------------------------------
        "speed_gain_per_s": 5.0,          # 1/s, v = gain * |u| before saturation
        "v_max_mps": 0.35,                # m/s, speed limit (the wheels allow 0.75)
        "v_lead_mps": 0.18,               # m/s, speed limit while s1 is a virtual point
        "turn_gain_per_s": 3.0,           # 1/s, omega = gain * heading error
        "omega_max_rad_s": 2.5,           # rad/s, turn-rate limit
        "turn_full_m": 0.10,              # m, below this |u| the turn rate is scaled by |u| / this
        "arrive_m": 0.02,                 # m, |u| below this: stand still
        "allow_reverse": True,            # drive backwards to a target behind
        "reverse_hysteresis_rad": 0.3,    # rad, hysteresis of the forward/reverse choice
        # --- safety (ours; the seed's robots are points) ------------------------------------
        "safety_m": 0.50,                 # m centre to centre, closer robots repel
        "safety_gain": 1.5,               # 1, metres of u per metre inside safety_m
        "slide": 1.0,                     # 1, the share of u toward a close robot turned sideways
        "slide_along": True,              # slide on the side u passes it on (False: always its right)
        "obstacle_range_m": 0.30,         # m from the rim: u toward a closer hit is removed (no push)
        "obstacle_push_m": 0.10,          # m from the rim, closer obstacle hits also repel
        "obstacle_gain": 1.5,             # 1, metres of u per metre inside obstacle_push_m
        "clearance_m": 0.04,              # m, rim gap the speed governor keeps
        "governor_share": 0.5,            # 1, share of a robot gap the stopping distance may use
        "governor_wall_share": 0.9,       # 1, the same for an obstacle hit (walls do not move)
        "governor_turn": True,            # also check the bearing after turning for lag + dt
        "motor_lag_s": 0.05,              # s, motor lag (default: Geometry.motor_time_constant_s)
        "brake_mps2": 1.5,                # m/s^2, braking (default: Geometry.max_accel_mps2)
        "proximity_robot_tol_m": 0.10,    # m, a beam hit this close to a robot body is that robot
        # --- jam escape (ours) ----------------------------------------------------------------
        "stall_kick": True,               # back off on a random arc when jammed
        "stall_s": 3.0,                   # s, jammed for this long: |target| > stall_target_m
        "stall_target_m": 0.15,           # m    but |v| < stall_v_mps
        "stall_v_mps": 0.01,              # m/s
        "kick_s": 1.0,                    # s, duration of one back-off arc
        "kick_speed_mps": 0.10,           # m/s, reverse speed of the arc (speed-governed)
        "kick_omega_rad_s": 1.5,          # rad/s, turn rate drawn uniformly in +-this
        # --- no neighbour, no goal (ours) -----------------------------------------------------
        "lost_behaviour": "stop",         # "stop" | "wander"
        "wander_speed_mps": 0.10,         # m/s
        "wander_omega_rad_s": 0.8,        # rad/s, turn rate drawn uniformly in +-this
        "wander_period_s": 2.0,           # s, a new arc every period
    }

    PARAMS = ParamSpec(name, DEFAULTS, choices={"lost_behaviour": ("stop", "wander")},
                       ranges={"d_u_m": POSITIVE})

    def __init__(self, robot_id, n_robots, params, geometry, rng) -> None:
        super().__init__(robot_id, n_robots, params, geometry, rng)
        p = self.configure(params)
        self._du = float(p["d_u_m"])
        self._sb = float(p["sensing_boundary_m"])
        self._dv = float(p["virtual_distance_m"])
        self._sector = float(p["sector_half_rad"])
        self._arrival = float(p["goal_arrival_m"])
        self._g_centroid = bool(p["goal_from_centroid"])
        self._partition = bool(p["partition"])
        self._c_range = float(p["constraint_range_m"])
        self._c_fov = float(p["constraint_fov_rad"])
        self._w_min = float(p["passage_min_width_m"])
        self._p_fov = float(p["passage_fov_rad"])
        self._lead_straight = bool(p["lead_straight"])
        self._unify = bool(p["unification"])
        self._g_range = float(p["group_range_frac"]) * self._du
        self._sweep = float(p["unify_sweep_rad"])
        self._margin = float(p["unify_margin_rad"])
        self._u_sector = float(p["unify_sector_half_rad"])
        self._k_v = float(p["speed_gain_per_s"])
        self._v_max = float(p["v_max_mps"])
        self._v_lead = float(p["v_lead_mps"])
        self._k_w = float(p["turn_gain_per_s"])
        self._w_max = float(p["omega_max_rad_s"])
        self._turn_full = max(float(p["turn_full_m"]), _TINY)
        self._arrive = float(p["arrive_m"])
        self._reverse = bool(p["allow_reverse"])
        self._rev_thr = math.sin(float(p["reverse_hysteresis_rad"]))
        self._safety = float(p["safety_m"])
        self._k_s = float(p["safety_gain"])
        self._slide = float(p["slide"])
        self._slide_along = bool(p["slide_along"])
        self._R = float(p["obstacle_range_m"])
        self._push = float(p["obstacle_push_m"])
        self._k_o = float(p["obstacle_gain"])
        self._clear = float(p["clearance_m"])
        self._share = float(p["governor_share"])
        self._share_wall = float(p["governor_wall_share"])
        self._lag = float(p["motor_lag_s"])
        self._brake = max(float(p["brake_mps2"]), _TINY)
        self._r_wheel = geometry.wheel_radius_m
        self._axle = geometry.axle_m
        self._v_meas = 0.0                # measured forward speed of this tick (m/s)
        self._w_meas = 0.0                # measured turn rate of this tick (rad/s)
        self._braking = False             # the governor braked this tick (telemetry and turn hold)
        self._turn_aware = bool(p["governor_turn"])
        self._tol = float(p["proximity_robot_tol_m"])
        self._wander = p["lost_behaviour"] == "wander"
        self._wander_v = float(p["wander_speed_mps"])
        self._wander_w = float(p["wander_omega_rad_s"])
        self._wander_T = float(p["wander_period_s"])
        self._body = geometry.body_radius_m
        self._kick_on = bool(p["stall_kick"])
        self._stall_s = float(p["stall_s"])
        self._stall_tgt = float(p["stall_target_m"])
        self._stall_v = float(p["stall_v_mps"])
        self._kick_s = float(p["kick_s"])
        self._kick_v = float(p["kick_speed_mps"])
        self._kick_w = float(p["kick_omega_rad_s"])
        self._stalled_s = 0.0             # time spent jammed so far
        self._kick_left_s = 0.0           # time left of the current kick
        self._kick_omega = 0.0
        self.kicks = 0                    # number of kicks so far (telemetry)

        self._pool: list[_Pt] = [_Pt(0.0, 0.0) for _ in range(64)]    # the readings' points, refilled each step
        self._trig: dict[int, list[tuple[float, float, float]]] = {}   # beams K -> (alpha, cos, sin) per beam
        self._dir = 1                     # +1 forward, -1 reverse (hysteresis state)
        self._wander_until = -math.inf    # obs.t_s at which a new wander arc is drawn
        self._wander_omega = 0.0
        # Telemetry of the last step (read by tests and loggers; not used by the law).
        self.mode = MODE_LOST
        self.goal_bearing: float | None = None
        self.s1: tuple[float, float] | None = None
        self.s2: tuple[float, float] | None = None
        self.s1_virtual = False
        self.target: tuple[float, float] | None = None
        self.passage: float | None = None

    # ------------------------------------------------------------------------------ sensing
    # _neighbours, _beams, _passage, _unification: the parts by name (tests, subclasses); step and
    # _select call the control functions directly (a call less per tick on the hot path).
    def _neighbours(self, obs: Observation) -> list[_Pt]:
        """Valid readings as the pool's points, sorted by (range, bearing) (control.sensing)."""
        return points(obs.neighbours, self._pool)

    _goal = staticmethod(nearest_goal)   # the tracked goal (range, bearing): max 1/d^2 (seed eq. 2)

    def _goal_seen(self, goal, pts: list[_Pt]) -> tuple[float, float] | None:
        """(range, bearing) of the goal from the point G is taken from: the robot itself, or
        (goal_from_centroid) the centroid of itself and the robots it sees within SB. The sum
        runs in the (range, bearing) order of pts."""
        if goal is None or not self._g_centroid or not pts:
            return goal
        sx = sy = 0.0
        for p in pts:
            sx += p.x
            sy += p.y
        k = 1.0 / (len(pts) + 1)
        gx = goal[0] * math.cos(goal[1]) - sx * k
        gy = goal[0] * math.sin(goal[1]) - sy * k
        return math.hypot(gx, gy), math.atan2(gy, gx)

    def _beams(self, obs: Observation, pts: list[_Pt]) -> list:
        """Per beam (alpha, rho, hx, hy, cos alpha, sin alpha) of an obstacle hit, or None for an
        open beam (no hit, or a hit on a visible robot's body): control.sensing.open_beams."""
        return open_beams(obs.proximity_m, obs.proximity_max_m, self._body, self._tol, pts, self._trig)

    # ---------------------------------------------------------------------------- selection
    def _virtual(self, direction: float) -> _Pt:
        return _Pt(self._dv, direction, virtual=True)

    _in_sector = staticmethod(in_sector)
    _first_in_sector = staticmethod(first_in_sector)

    def _constraint(self, beams, ref: float) -> bool:
        for hit in beams:
            if (hit is not None and hit[1] <= self._c_range
                    and abs(wrap_angle(hit[0] - ref)) < self._c_fov):
                return True
        return False

    def _passage(self, beams, ref: float, w_open: float) -> float | None:
        """Direction (rad) of the maximum-favourite passageway (seed eq. 1), or None."""
        return passage(beams, ref, w_open, self._body, self._w_min, self._p_fov)

    def _unification(self, pts: list[_Pt], g: float | None) -> tuple[_Pt, _Pt | None] | None:
        """(s1, s2) of the unification rule, or None when UA is empty."""
        return unification(pts, g, self._g_range, self._u_sector, self._sweep, self._margin)

    def _select(self, pts: list[_Pt], goal, beams,
                obs_max: float) -> tuple[str, _Pt | None, _Pt | None]:
        """The mode and (s1, s2) in the seed's priority (the module docstring)."""
        g = None if goal is None or goal[0] <= self._arrival else goal[1]
        ref = 0.0 if g is None else g
        if self._partition and beams and self._constraint(beams, ref):
            f = passage(beams, ref, self._body + obs_max, self._body, self._w_min, self._p_fov)
            if f is not None:
                self.passage = f
                s1 = self._first_in_sector(pts, f, self._sector)
                if s1 is None:
                    s1 = self._virtual(f)
                return MODE_PARTITION, s1, self._second_or_virtual(s1, pts, g)
        if self._unify and pts:
            pair = unification(pts, g, self._g_range, self._u_sector, self._sweep, self._margin)
            if pair is not None:
                return MODE_UNIFICATION, pair[0], pair[1]
        if g is not None:
            s1 = self._first_in_sector(pts, g, self._sector)
            if s1 is None:
                s1 = self._virtual(g)
        elif pts:
            s1 = pts[0]
        else:
            return MODE_LOST, None, None
        return MODE_MAINTENANCE, s1, self._second_or_virtual(s1, pts, g)

    def _second_or_virtual(self, s1: _Pt, pts: list[_Pt], g: float | None) -> _Pt | None:
        if s1.virtual and self._lead_straight:
            return None
        s2 = _second(s1, pts)
        if s2 is None and g is not None and not s1.virtual:
            s2 = self._virtual(g)
        return s2

    def _target(self, s1: _Pt, s2: _Pt | None) -> tuple[float, float]:
        if s2 is not None:
            return local_interaction((0.0, 0.0), (s1.x, s1.y), (s2.x, s2.y), self._du)
        if s1.virtual:
            return s1.x, s1.y
        k = 1.0 - self._du / s1.r                      # keep d_u from a lone neighbour
        return k * s1.x, k * s1.y

    # ------------------------------------------------------------------------------- motion
    def _drive(self, tx: float, ty: float, v_lim: float, pts: list[_Pt], beams,
               dt: float) -> Command:
        """(v, omega) toward the target with the safety layer (the module docstring)."""
        ux, uy = tx, ty
        safety = self._safety
        close = []
        for p in pts:                                  # sorted by range: the close ones lead
            if not p.r < safety:
                break
            close.append(p)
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
                cx, cy = hit[4], hit[5]                # cos, sin of the beam's angle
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

    def _hold_turn(self, w: float) -> float:
        """While braking, keep the measured turn rate (within the commanded sense): the wheels
        then spend their acceleration limit on stopping, not on changing the turn."""
        wm = self._w_meas
        return max(-abs(w), min(abs(w), wm)) if w * wm > 0.0 else 0.0

    def _govern(self, v: float, pts: list[_Pt], beams, dt: float, w: float = 0.0) -> float:
        """Speed governor with a braking model [OURS]: the stopping distance s (lag + dt) +
        s^2 / (2 a) must fit in governor_share of the gap to each robot ahead and
        governor_wall_share of the gap to each obstacle hit, over the cosine c of the bearing
        (now or after turning at w); measured faster than that: 0 (brake). docs/fish-school.md."""
        if dt <= 0.0 or v == 0.0:
            return v
        sgn = 1.0 if v > 0.0 else -1.0
        T = self._lag + dt
        turn = w * T if self._turn_aware else 0.0
        ct, st = math.cos(turn), math.sin(turn)
        budget = math.inf
        contact = 2.0 * self._body + self._clear
        share = self._share
        sorted_exit = share > 0.0
        for p in pts:
            r = p.r
            x = share * (r - contact)
            # pts are sorted by range: x grows with it and c <= 1 (to rounding), so once x is
            # above the budget no later robot's x / c can lower it
            if sorted_exit and x > 0.0 and x >= budget * _GOV_MARGIN:
                break
            cx, cy = p.x / r, p.y / r
            c = sgn * cx                                 # c = max(sgn * cx, sgn * (...)), without the call
            c2 = sgn * (cx * ct + cy * st)
            if c2 > c:
                c = c2
            if c > 1e-9:
                x /= c                                   # = share * (p.r - contact) / c
                if x < budget:                           # = min(budget, x)
                    budget = x
        share_wall, clear = self._share_wall, self._clear
        for hit in beams:
            if hit is not None:
                cx, cy = hit[4], hit[5]                  # cos, sin of the beam's angle
                c = sgn * cx                             # = max(sgn * cx, sgn * (...))
                c2 = sgn * (cx * ct + cy * st)
                if c2 > c:
                    c = c2
                if c > 1e-9:
                    x = share_wall * (hit[1] - clear) / c
                    if x < budget:                       # = min(budget, x)
                        budget = x
        if budget == math.inf:
            return v
        if budget <= 0.0:
            return 0.0
        a = self._brake
        lim = stop_speed(budget, 1.0, a, T)              # budget already holds the share
        if sgn * self._v_meas > lim:
            self._braking = True
            return 0.0
        return sgn * min(abs(v), lim)

    def _lost(self, obs: Observation, pts, beams) -> Command:
        if not self._wander:
            return Command(0.0, 0.0)
        if obs.t_s >= self._wander_until:
            self._wander_omega = (2.0 * self.rng.random() - 1.0) * self._wander_w
            self._wander_until = obs.t_s + self._wander_T
        v = self._govern(self._wander_v, pts, beams, obs.dt_s, self._wander_omega)
        return Command(v, self._wander_omega)

    # --------------------------------------------------------------------------------- step
    def step(self, obs: Observation) -> Command:
        all_pts = points(obs.neighbours, self._pool)   # = self._neighbours(obs)
        wl, wr = obs.wheel_vel_rad_s
        self._v_meas = 0.5 * self._r_wheel * (wl + wr)
        self._w_meas = self._r_wheel * (wr - wl) / self._axle
        sb = self._sb
        if all_pts and not all_pts[-1].r <= sb:          # sorted by range: those within SB lead
            n = 0
            for p in all_pts:
                if not p.r <= sb:
                    break
                n += 1
            pts = all_pts[:n]
        else:
            pts = all_pts
        goal = self._goal(obs)
        beams = open_beams(obs.proximity_m, obs.proximity_max_m, self._body, self._tol, all_pts, self._trig)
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

    def _kick(self, pts: list[_Pt], beams, dt: float) -> Command:
        """Jam escape [OURS]: reverse on the drawn arc for kick_s (speed-governed)."""
        self._kick_left_s -= dt
        return Command(self._govern(-self._kick_v, pts, beams, dt, self._kick_omega),
                       self._kick_omega)
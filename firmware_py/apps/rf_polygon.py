"""rf-polygon: seed 000's Robot Frame (RF) algorithm as a differential-drive controller.

Each robot forms the regular n-gon from the range and bearing of its neighbours, a proximity
ring and one radio value per neighbour. The law, its equations (numbered 1.-9., as the comments
below cite them) and the measurements behind each choice: docs/rf-polygon.md.
"""
from __future__ import annotations

import math
import operator

from ..app import App, Command, Observation, radio_items, register
from ..control import TWO_PI, beam_trig, formation, reverse_gear, wrap_angle
from ..control.avoid import keep_right, obstacle_term
from ..control.consensus import majority, mirror_pull, total_energy, turn_sign
from ..control.drive import capped_wheels, govern_gaps, slew, twist
from ..control.formation import target_pull
from ..control.radio import encode_energy, ingest_energies
from ..control.sensing import first_goal
from ..params import ANY, NON_NEGATIVE, POSITIVE, UNIT, ParamSpec, between

_TINY = 1e-12

_KIND_NONE, _KIND_ADJ, _KIND_DIAG = formation.KIND_NONE, formation.KIND_ADJ, formation.KIND_DIAG
MODE_FREE, MODE_OBSTACLE, MODE_COLLISION = "free", "obstacle", "collision"
_CHOICES = {"heading_mode": ("vector", "angle_sum"), "speed_law": ("gradient", "energy"),
            "target_ref": ("front", "own"), "target_heading": ("own", "centroid")}


@register
class RfPolygon(App):
    """Seed 000 Robot Frame formation control of a regular n-gon (see the module docstring)."""
    name = "rf-polygon"

    DEFAULTS: dict = {                  # the target's: docs/rf-polygon.md, Target parameters
        # --- formation (1.) ---------------------------------------------------------------
        "edge_m": 1.0,                  # m, adjacent edge length d (seed: 50 cells)
        "tension_k": 1.0,               # 1/m^2, k of E = k (r - d)^2 (only k * speed_gain matters)
        # --- heading and speed (8.) -------------------------------------------------------
        "heading_mode": "vector",       # "vector" (ours: sum of vectors) | "angle_sum" (seed eq. 61)
        "speed_law": "gradient",        # "gradient" (ours: g |u| cos e) | "energy" (seed eq. 57/60)
        "speed_gain_per_s": 1.5,        # 1/s, g of the gradient law (u in m when k = 1)
        "energy_speed_gain": 2.0,       # 1/(m s), g_E of the energy law
        "v_max_frac": 0.6,              # 1, speed limit (the seed's s_max) / geometry.max_speed_mps
        "turn_gain_per_s": 3.0,         # 1/s, omega = turn_gain * wrapped heading error
        "omega_max_rad_s": 2.5,         # rad/s, turn-rate limit (the wheels allow 5.4)
        "turn_full_norm_m": 0.01,       # m, below this |u| the turn rate is scaled by |u| / it
        "allow_reverse": True,          # drive backwards when the goal direction is behind
        "reverse_hysteresis_rad": 0.3,  # rad, hysteresis of forward/reverse around +-90 deg
        # --- robot safety (5., ours) ------------------------------------------------------
        "safety_m": 0.55,               # m, centre-to-centre distance inside which robots repel
        "safety_k": 1.0,                # 1/m^2, k_s of that repulsion (loop gain 2 k_s g dt < 1)
        "keep_right": 1.0,              # 1, fraction of the blocked approach turned sideways
        "clearance_m": 0.04,            # m, rim-to-rim gap the speed governor keeps
        "governor_share": 0.5,          # 1, fraction of a gap this robot may use up (the other half)
        "wheel_accel_rad_s2": 25.0,     # rad/s^2, wheel set-point slew limit; braking: this * radius
        "brake_lag_s": 0.15,            # s, added to the period before braking counts (motor lag + margin)
        # --- obstacles (4., seed eqs. 39-40, Table 2) ---------------------------------------
        "obstacle_range_m": 0.36,       # m from the rim, R (seed: 3 robot radii from the centre)
        "obstacle_collision_m": 0.10,   # m from the rim, Table 2 "collision" below this
        "obstacle_k": 5.0,              # 1/m^2, k_o (ours; the seed's point robots use k)
        "proximity_ignore_robots": True,  # a beam hit on a visible robot's body is no obstacle
        "proximity_robot_tol_m": 0.10,  # m, tolerance of that attribution
        # --- false-formation avoidance (2., 3., 7.) -----------------------------------------
        "avoidance": True,              # False: no temporary links, no vote, no kick (pure 1.)
        "avoid_k": 1.0,                 # 1/m^2, k_a of the temporary links (seed: the same k)
        "avoid_a0_nd": 0.35,            # 1, a_0 = this * n * edge_m, initial d_a (b = 1)
        "avoid_a_step_edges": 1.0,      # 1, increase of a at a reset, in edge lengths
        "avoid_a_max_nd": 1.0,          # 1, a_max = this * n * edge_m; beyond it a = a_0
        "avoid_beta_per_s": 1.0,        # 1/s, beta: growth of b per second of stagnation
        "avoid_c_max_s": 10.0,          # s, c_max: stagnation before a reset (b = 1, a += step)
        "avoid_min_decay_per_s": 0.05,  # 1/s, E_tot decaying slower than this "did not decrease"
        "avoid_floor": True,            # keep d_a >= d_floor (ours, see 2.)
        "avoid_floor_frac": 0.5,        # 1, d_floor = d_diag + frac * (d_3 - d_diag), in 0..1
        "chirality": True,              # the chirality vote of 3. (ours)
        "chirality_k": 1.0,             # 1/m^2, k_c of the pull to the mirror position
        "chirality_min_frac": 0.3,      # 1, |turn| < this * sin(2 pi / n) votes 0
        "stall_kick": True,             # the random stall kick of 7. (ours)
        "kick_stall_s": 4.0,            # s, window in which E_tot must fall by kick_progress_frac
        "kick_progress_frac": 0.1,      # 1, relative fall of E_tot that counts as progress
        "kick_error_frac": 0.05,        # 1, no kick below an RMS edge error of this * edge_m
        "kick_s": 2.0,                  # s, duration of a kick
        "kick_omega_frac": 0.5,         # 1, kick turn rate uniform in +-this * omega_max_rad_s
        "radio_timeout_s": 1.0,         # s, received energies and votes older than this expire
        # --- target input (9., seed eqs. 59-61, Table 2) -------------------------------------
        "target": False,                # [SEED] move: steer toward goal beacon 0 (obs.goals[0])
        "target_k": 0.3,                # 1/m^2, k_t of E_t = k_t rho^2 [INF form, OURS value]
        "target_ramp_m": 1.0,           # m, rho = clip(r_ref - r_0, 0, this) [OURS]
        "target_speed_gain_per_s": 0.75,  # 1/s, g of the gradient law while the target is on [OURS]
        "target_heading": "centroid",   # pull direction: "centroid" [OURS] | "own" = phi_it [SEED]
        "target_ref": "front",          # r_ref: "front" [OURS] | "own" = r_it [SEED]
        "target_stop_m": 0.6,           # m, r_0 of "front": the nearest robot stops this far [OURS]
        "target_standoff_margin_m": 0.3,  # m, r_0 of "own" = circumradius(n, d) + this [OURS]
    }
    PARAMS = ParamSpec(name, DEFAULTS, choices=_CHOICES, ranges={
        "edge_m": POSITIVE, "tension_k": NON_NEGATIVE, "energy_speed_gain": NON_NEGATIVE,
        "v_max_frac": NON_NEGATIVE, "reverse_hysteresis_rad": between(0.0, math.pi / 2),
        "safety_k": NON_NEGATIVE, "governor_share": UNIT, "obstacle_k": NON_NEGATIVE,
        "avoid_k": NON_NEGATIVE, "avoid_a0_nd": NON_NEGATIVE, "avoid_a_step_edges": NON_NEGATIVE,
        "avoid_a_max_nd": NON_NEGATIVE, "avoid_floor_frac": UNIT, "chirality_k": NON_NEGATIVE,
        "chirality_min_frac": NON_NEGATIVE, "kick_progress_frac": NON_NEGATIVE,
        "kick_error_frac": NON_NEGATIVE, "kick_omega_frac": NON_NEGATIVE, "target_k": NON_NEGATIVE,
        "target_standoff_margin_m": ANY})

    def __init__(self, robot_id, n_robots, params, geometry, rng) -> None:
        super().__init__(robot_id, n_robots, params, geometry, rng)
        p = self.configure(params)                     # merged parameters (read only): self.cfg
        n = n_robots
        d = float(p["edge_m"])

        # Law constants.
        self._k = float(p["tension_k"])
        self._angle_sum = p["heading_mode"] == "angle_sum"
        self._energy_law = p["speed_law"] == "energy"
        self._g = float(p["speed_gain_per_s"])
        self._g_e = float(p["energy_speed_gain"])
        self._v_max = float(p["v_max_frac"]) * geometry.max_speed_mps
        self._k_turn = float(p["turn_gain_per_s"])
        self._w_max = float(p["omega_max_rad_s"])
        self._u_turn = max(float(p["turn_full_norm_m"]), _TINY)
        self._reverse = bool(p["allow_reverse"])
        self._rev_thr = math.sin(float(p["reverse_hysteresis_rad"]))
        self._body = geometry.body_radius_m
        self._safety = float(p["safety_m"])
        self._k_s = float(p["safety_k"])
        self._keep_right = float(p["keep_right"])
        self._clear = float(p["clearance_m"])
        self._contact = 2.0 * self._body + self._clear
        self._share = float(p["governor_share"])
        self._wheel_acc = max(float(p["wheel_accel_rad_s2"]), _TINY)
        self._brake = self._wheel_acc * geometry.wheel_radius_m
        self._brake_lag = max(float(p["brake_lag_s"]), 0.0)
        self._r_w = geometry.wheel_radius_m
        self._half_axle = 0.5 * geometry.axle_m
        self._w_wheel_max = geometry.max_wheel_speed_rad_s
        self._wl = 0.0                                 # last commanded wheel set-points, rad/s
        self._wr = 0.0
        self._R = float(p["obstacle_range_m"])
        self._collide = float(p["obstacle_collision_m"])
        self._k_o = float(p["obstacle_k"])
        self._ignore_robots = bool(p["proximity_ignore_robots"])
        self._rob_reach = self._body + float(p["proximity_robot_tol_m"])
        self._reach2 = self._rob_reach * self._rob_reach
        self._timeout = float(p["radio_timeout_s"])
        # 9. target input (off by default: the seed's move = 0).
        self._target = bool(p["target"])
        self._k_t = float(p["target_k"])
        self._g_t = float(p["target_speed_gain_per_s"])
        self._t_ramp = max(float(p["target_ramp_m"]), 0.0)
        self._t_front = p["target_ref"] == "front"
        self._t_centroid = p["target_heading"] == "centroid"
        if self._t_front:
            self._t_r0 = float(p["target_stop_m"])
        else:
            circ = d / (2.0 * math.sin(math.pi / n)) if n >= 2 else 0.0
            self._t_r0 = circ + float(p["target_standoff_margin_m"])

        # Per-id formation tables: edge kind and desired distance.
        self._kind, self._dist = formation.neighbour_tables(n, robot_id, d)
        self._seen = [-1] * n                          # tick stamp: first reading of an id wins
        self._prev_id = (robot_id - 1) % n
        self._next_id = (robot_id + 1) % n
        self._pv = self._nx = None                     # this tick's i-1, i+1 in this robot's frame

        # 2. temporary links and the seed's d_a adaptation.
        avoidance = bool(p["avoidance"])
        self._links = avoidance and n >= 6
        self._k_a = float(p["avoid_k"])
        self.avoid = formation.ActivationDistance(p, n, d)   # d_a and its adaptation

        # 3. chirality vote.
        self._chir = avoidance and bool(p["chirality"]) and n >= 4
        self._k_c = float(p["chirality_k"])
        self._chir_min = float(p["chirality_min_frac"]) * math.sin(TWO_PI / n) if n >= 4 else 0.0
        self.sigma = 0                                 # this robot's vote, as last broadcast

        # 6. radio: latest energy and vote per source, and when they arrived.
        self._rx_e = [0.0] * n
        self._rx_s = [0] * n
        self._rx_t = [-math.inf] * n
        self._send_vote = self._chir

        # 7. stall kick.
        self._kick_on = avoidance and bool(p["stall_kick"]) and n >= 3
        self.kick = formation.StallKick(p, n, d, self._k, self._v_max, self._w_max)

        # Scratch buffers, grown on demand and never shrunk: neighbours in body-frame
        # Cartesian coordinates, governor constraints (cos of the direction, gap), beam cosines.
        self._nb_x: list[float] = []
        self._nb_y: list[float] = []
        self._gv_c: list[float] = []
        self._gv_gap: list[float] = []
        self._beam_k = -1
        self._beam_c: list[float] = []
        self._beam_s: list[float] = []

        self._dir = 1                                  # +1 forward, -1 reverse
        self._tick = 0
        # Telemetry of the last step (for tests and loggers; the law does not read it).
        self.mode = MODE_FREE
        self.u = (0.0, 0.0)
        self.e_local = 0.0
        self.e_total = 0.0
        self.majority = 0
        self.target_active = False                     # the target input was on this tick (9.)
        self.u_target = (0.0, 0.0)                     # its vector (0.5 move grad E_t), own frame

    @property
    def kicks(self) -> int:
        """Stall kicks so far (telemetry)."""
        return self.kick.count

    # ------------------------------------------------------------------------------------
    def step(self, obs: Observation) -> Command:
        self._tick += 1
        t_s = obs.t_s
        dt = obs.dt_s if obs.dt_s > 0.0 else 0.0
        ingest_energies(radio_items(obs.radio, self.n_robots, self.robot_id),      # 6.
                        self._rx_e, self._rx_s, self._rx_t, t_s)
        self._reserve(len(obs.neighbours), len(obs.proximity_m))
        valid, inside, terms = self._robots(obs)
        obs_x, obs_y, e_obs, rho_min, n_gv = obstacle_term(                      # 4.
            obs.proximity_m, obs.proximity_max_m, self._R, self._k_o, self._clear, self._body,
            self._reach2, self._beam_c, self._beam_s, self._nb_x, self._nb_y, valid,
            self._ignore_robots, self._gv_c, self._gv_gap)
        mode, rx, ry, e_act = self._switch(terms, e_obs, rho_min)

        # Target input (9.): only when no obstacle is seen (Table 2).
        tgt_x = tgt_y = tgt_phi = 0.0
        tgt_on = False
        if self._target and mode == MODE_FREE:
            tgt = target_pull(first_goal(obs), self._nb_x, self._nb_y, valid, self._t_front,
                              self._t_centroid, self._t_r0, self._t_ramp, self._k_t)
            if tgt is not None:
                tgt_x, tgt_y, tgt_phi, e_t = tgt
                e_act += e_t
                tgt_on = True
                if not self._angle_sum:                # one vector with the robot terms
                    rx += tgt_x
                    ry += tgt_y

        sigma = 0
        if self._chir:                                 # chirality vote (3.)
            sigma = self._turn()
            self.majority = major = self._vote(t_s)
            if mode != MODE_COLLISION and sigma != 0 and major != 0 and sigma != major:
                pull = mirror_pull(self._pv[0], self._pv[1], self._nx[0] - self._pv[0],
                                   self._nx[1] - self._pv[1], self._k_c)
                if pull is not None:
                    rx += pull[0]
                    ry += pull[1]

        # Safety (5.): keep right of close robots, then their repulsion, then the obstacles.
        if valid:
            rx, ry = keep_right(rx, ry, self._nb_x, self._nb_y, valid, self._safety,
                                self._contact, self._keep_right)
        rx += terms[6]
        ry += terms[7]
        ux = rx + obs_x
        uy = ry + obs_y
        if tgt_on and self._angle_sum:
            ux += tgt_x
            uy += tgt_y

        # Energies, the seed's d_a adaptation (2.), the stall kick (7.).
        e_local = terms[8] + terms[9] + terms[10]
        e_tot = total_energy(e_local, self._rx_e, self._rx_t, t_s - self._timeout)
        self.avoid.update(e_tot, inside, dt, adapt=self._links)
        kick = self.kick
        if self._kick_on and kick.stalled(t_s, e_tot, mode == MODE_FREE):
            kick.start(t_s, self.rng)

        if t_s < kick.until:
            v, w = kick.v, kick.omega
        else:
            v, w = self._steer(ux, uy, rx, ry, obs_x, obs_y, tgt_phi if tgt_on else None, e_act)
        v, w = self._drive(v, w, n_gv, dt)

        self.mode = mode
        self.u = (ux, uy)
        self.target_active = tgt_on
        self.u_target = (tgt_x, tgt_y)
        self.e_local = e_local
        self.e_total = e_tot
        self.sigma = sigma
        return Command(v_mps=v, omega_rad_s=w, radio=encode_energy(e_local, sigma if self._send_vote else None))

    def _robots(self, obs: Observation) -> tuple[int, bool, tuple]:
        """The robot terms: edge tension (1.), temporary links (2.), safety repulsion (5.).
        Fills the neighbour and governor buffers and self._pv / self._nx (ring neighbours i-1,
        i+1 in this robot's frame, or None). Returns (valid readings, whether a temporary link
        is active, (adj x, y, diag x, y, tmp x, y, safety x, y, E_adj, E_diag, E_tmp))."""
        tick = self._tick
        nb_x, nb_y, gv_c, gv_gap = self._nb_x, self._nb_y, self._gv_c, self._gv_gap
        n = self.n_robots
        k = self._k
        k_a = self._k_a
        d_a = self.avoid.d_a
        links = self._links
        safety = self._safety
        k_s2 = 2.0 * self._k_s
        contact = self._contact
        kind_tab = self._kind
        dist_tab = self._dist
        seen = self._seen
        prev_id = self._prev_id
        next_id = self._next_id
        adj_x = adj_y = diag_x = diag_y = tmp_x = tmp_y = saf_x = saf_y = 0.0
        e_adj = e_diag = e_tmp = 0.0
        self._pv = self._nx = None
        inside = False
        valid = 0
        cos, sin, isfinite, index = math.cos, math.sin, math.isfinite, operator.index
        for nb in obs.neighbours:
            r = nb.range_m
            phi = nb.bearing_rad
            if not (r > 0.0 and isfinite(r) and isfinite(phi)):
                continue
            cx = cos(phi)
            cy = sin(phi)
            nb_x[valid] = r * cx
            nb_y[valid] = r * cy
            gv_c[valid] = cx
            gv_gap[valid] = r - contact
            valid += 1
            if r < safety:
                f = k_s2 * (r - safety)
                saf_x += f * cx
                saf_y += f * cy
            j = nb.id
            if type(j) is not int:                     # the driver's ids are ints
                try:
                    j = index(j)
                except TypeError:
                    continue
            if not 0 <= j < n or seen[j] == tick:      # the first reading of an id wins
                continue
            seen[j] = tick
            if j == prev_id:
                self._pv = (r * cx, r * cy)
            if j == next_id:
                self._nx = (r * cx, r * cy)
            kind = kind_tab[j]
            if kind == _KIND_ADJ:
                err = r - dist_tab[j]
                f = 2.0 * k * err
                adj_x += f * cx
                adj_y += f * cy
                e_adj += k * err * err
            elif kind == _KIND_DIAG:
                err = r - dist_tab[j]
                f = 2.0 * k * err
                diag_x += f * cx
                diag_y += f * cy
                e_diag += k * err * err
            elif kind == _KIND_NONE and links and r < d_a:
                err = r - d_a
                f = 2.0 * k_a * err
                tmp_x += f * cx
                tmp_y += f * cy
                e_tmp += k_a * err * err
                inside = True
        return valid, inside, (adj_x, adj_y, diag_x, diag_y, tmp_x, tmp_y, saf_x, saf_y, e_adj, e_diag, e_tmp)

    def _switch(self, terms: tuple, e_obs: float, rho_min: float) -> tuple[str, float, float, float]:
        """Input switching of the seed's Table 2 by the closest obstacle hit: the mode, the
        robot-term vector (rx, ry) and the active energy."""
        adj_x, adj_y, diag_x, diag_y, tmp_x, tmp_y, _, _, e_adj, e_diag, e_tmp = terms
        if rho_min == math.inf:
            return MODE_FREE, adj_x + diag_x + tmp_x, adj_y + diag_y + tmp_y, e_adj + e_diag + e_tmp
        if rho_min >= self._collide:
            return MODE_OBSTACLE, adj_x + tmp_x, adj_y + tmp_y, e_adj + e_tmp + e_obs
        return MODE_COLLISION, 0.0, 0.0, e_obs

    def _turn(self) -> int:
        """sigma_i of 3.: which way the ring i-1, i, i+1 turns (0 without both neighbours)."""
        if self._pv is None or self._nx is None:
            return 0
        return turn_sign(self._pv[0], self._pv[1], self._nx[0], self._nx[1], self._chir_min)

    def _steer(self, ux: float, uy: float, rx: float, ry: float, obs_x: float, obs_y: float,
               tgt_phi: float | None, e_act: float) -> tuple[float, float]:
        """Heading and speed of 8. from u (tgt_phi: the target's direction when it is on)."""
        norm = math.hypot(ux, uy)
        if not norm > _TINY:
            return 0.0, 0.0
        if self._angle_sum:                            # seed eq. 61: add the angles
            dth = wrap_angle((math.atan2(ry, rx) if (rx or ry) else 0.0)
                             + (math.atan2(obs_y, obs_x) if (obs_x or obs_y) else 0.0)
                             + (0.5 * tgt_phi if tgt_phi is not None else 0.0))
        else:
            dth = math.atan2(uy, ux)
        if self._reverse:
            self._dir, err = reverse_gear(self._dir, dth, self._rev_thr)
        else:
            self._dir, err = 1, dth
        w = min(self._w_max, max(-self._w_max, self._k_turn * err))
        if norm < self._u_turn:                        # no spinning on the noise of a vanishing u
            w *= norm / self._u_turn
        align = math.cos(err)
        if not align > 0.0:
            return 0.0, w
        if self._energy_law:
            speed = min(self._g_e * e_act, self._v_max) * align
        else:
            speed = min((self._g_t if tgt_phi is not None else self._g) * norm * align, self._v_max)
        return self._dir * speed, w

    def _drive(self, v: float, w: float, n_gv: int, dt: float) -> tuple[float, float]:
        """The governor and the wheel slew limit of 5.; stores and returns the twist sent."""
        lag = dt + self._brake_lag
        if v != 0.0 and n_gv:
            v = govern_gaps(v, self._gv_c, self._gv_gap, n_gv, self._share, self._brake, lag)
        wl, wr = self._slew(v, w, dt)
        v = 0.5 * self._r_w * (wl + wr)
        if v != 0.0 and n_gv:
            cap = govern_gaps(v, self._gv_c, self._gv_gap, n_gv, self._share, self._brake, lag)
            if abs(cap) < abs(v) - 1e-9:
                # Still closing in faster than the braking curve allows (the slew kept the
                # old speed): spend the whole slew budget on braking, keep the old turn rate.
                wl, wr = self._slew(cap, twist(self._wl, self._wr, self._r_w, self._half_axle)[1], dt)
        self._wl = wl
        self._wr = wr
        return twist(wl, wr, self._r_w, self._half_axle)

    # ------------------------------------------------------------------------------------
    def _reserve(self, m: int, kb: int) -> None:
        """Grow the scratch buffers for m neighbours and kb beams (no-op once large enough)."""
        if len(self._nb_x) < m:
            grow = [0.0] * (m - len(self._nb_x))
            self._nb_x.extend(grow)
            self._nb_y.extend(grow)
        if len(self._gv_c) < m + kb:
            grow = [0.0] * (m + kb - len(self._gv_c))
            self._gv_c.extend(grow)
            self._gv_gap.extend(grow)
        if kb and kb != self._beam_k:
            self._beam_k = kb
            self._beam_c, self._beam_s = beam_trig(kb)

    def _slew(self, v: float, w: float, dt: float) -> tuple[float, float]:
        """Wheel set-points (left, right) rad/s for the twist (v, w): capped at the top wheel
        speed keeping the curvature, then moved from the last ones by at most
        wheel_accel_rad_s2 * dt, both wheels by the same fraction. Does not store them."""
        wl, wr = capped_wheels(v, w, self._r_w, self._half_axle, self._w_wheel_max)
        if dt > 0.0:
            wl, wr = slew(wl, wr, self._wl, self._wr, self._wheel_acc * dt)
        return wl, wr

    def _vote(self, t_s: float) -> int:
        """Majority of this robot's last broadcast vote and the fresh received votes; a tie
        goes to the vote of the lowest id that has one; 0 if nobody votes."""
        cutoff = t_s - self._timeout
        me = self.robot_id
        rx_s, rx_t = self._rx_s, self._rx_t
        return majority(self.sigma if j == me else (rx_s[j] if rx_t[j] >= cutoff else 0)
                        for j in range(self.n_robots))

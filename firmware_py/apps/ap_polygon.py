"""ap-polygon: seed 000's Absolute Position (AP) algorithm as a differential-drive controller.

Each robot forms the regular n-gon from its own pose and its neighbours' broadcast positions,
with rf-polygon's false-formation avoidance and safety. The law, its equations (numbered as
the comments cite them) and the choices behind it: docs/ap-polygon.md.
"""
from __future__ import annotations

import math

from ..app import App, Command, Observation, radio_items, register
from ..control import TWO_PI, beam_trig, formation
from ..control.avoid import hits_robot, keep_right
from ..control.consensus import majority, mirror_pull, total_energy, turn_sign
from ..control.drive import DRIVE_DEFAULTS, DRIVE_RANGES, DRIVE_ROBOT_PARAMS, drive_from_params
from ..control.radio import decode_state, encode_state, finite_pose
from ..params import NON_NEGATIVE, POSITIVE, UNIT, ParamError, ParamSpec

_TINY = 1e-12
_KIND_NONE, _KIND_ADJ, _KIND_DIAG = formation.KIND_NONE, formation.KIND_ADJ, formation.KIND_DIAG
_CHOICES = {"target_ref": ("closest", "centroid")}


@register
class ApPolygon(App):
    """Seed 000 Absolute Position formation control of a regular n-gon (module docstring)."""
    name = "ap-polygon"
    ROBOT_PARAMS = DRIVE_ROBOT_PARAMS                # the wheels' limit comes from the robot's Geometry

    DEFAULTS: dict = {
        # --- formation (1.) ---------------------------------------------------------------
        "edge_m": 1.0,                  # m, adjacent edge length d (as rf-polygon)
        "tension_k": 1.0,               # 1/m^2, k of E = k (r - d)^2 (only k g matters)
        "gain_per_s": 1.0,              # 1/s, g: x_dot = g (sum of the terms); <= 1.5 for
                                        # 0.5 s radio delay (7.)
        "v_max_frac": 0.6,              # 1, |x_dot| cap / geometry.max_speed_mps (as rf)
        "ell_m": 0.15,                  # m, off-axis distance of the velocity tracking (6.)
        # --- obstacles (2.) ---------------------------------------------------------------
        "obstacle_range_m": 0.36,       # m from the rim, R [SEED: 3 robot radii]
        "obstacle_k": 5.0,              # 1/m^2, k_o (as rf-polygon)
        "proximity_ignore_robots": True,  # a beam hit on a seen robot's body is no obstacle
        "proximity_robot_tol_m": 0.10,  # m, tolerance of that attribution
        # --- target (3.) ------------------------------------------------------------------
        "target_xy": [],                # [x_m, y_m] or [] (no target)
        "target_gain_per_s": 0.5,       # 1/s, kappa_t
        "target_speed_mps": 0.15,       # m/s, cap of |u_t|
        "target_ref": "closest",        # x_ref: "closest" [SEED code] | "centroid"
        "target": False,                # the target is goal beacon 0, placed with the own pose
        # --- false-formation avoidance (4., as rf-polygon) --------------------------------
        "avoidance": True,              # False: no temporary links, no chirality
        "avoid_k": 1.0,                 # 1/m^2, k_a
        "avoid_a0_nd": 0.35,            # 1, a_0 = this * n * edge_m
        "avoid_a_step_edges": 1.0,      # 1, increase of a at a reset, in edge lengths
        "avoid_a_max_nd": 1.0,          # 1, a_max = this * n * edge_m
        "avoid_beta_per_s": 1.0,        # 1/s, growth of b per second of stagnation
        "avoid_c_max_s": 10.0,          # s, stagnation before a reset
        "avoid_min_decay_per_s": 0.05,  # 1/s, slower decay of E_tot counts as "not decreasing"
        "avoid_floor": True,            # keep d_a >= d_floor
        "avoid_floor_frac": 0.5,        # 1, d_floor = d_diag + frac * (d_3 - d_diag)
        "chirality": True,              # the chirality pull (n >= 4)
        "chirality_k": 1.0,             # 1/m^2, k_c
        "chirality_min_frac": 0.3,      # 1, |turn| < this * sin(2 pi / n) votes 0
        # --- safety (5.) ------------------------------------------------------------------
        "safety_m": 0.55,               # m, centre distance inside which robots repel
        "safety_k": 1.0,                # 1/m^2, k_s
        "keep_right": 1.0,              # 1, fraction of the blocked approach turned sideways
        # --- radio (7.) -------------------------------------------------------------------
        "radio_timeout_s": 1.0,         # s, broadcasts older than this are forgotten
        # --- drive (5., 6.; flores.Drive) -------------------------------------------------
        **DRIVE_DEFAULTS,
    }
    PARAMS = ParamSpec(name, DEFAULTS, choices=_CHOICES, shapes={"target_xy": "xy"}, ranges={
        "edge_m": POSITIVE, "ell_m": POSITIVE, "tension_k": NON_NEGATIVE,
        "v_max_frac": NON_NEGATIVE, "obstacle_k": NON_NEGATIVE, "avoid_k": NON_NEGATIVE,
        "avoid_a0_nd": NON_NEGATIVE, "avoid_a_step_edges": NON_NEGATIVE,
        "avoid_a_max_nd": NON_NEGATIVE, "avoid_floor_frac": UNIT, "chirality_k": NON_NEGATIVE,
        "chirality_min_frac": NON_NEGATIVE, "safety_k": NON_NEGATIVE, **DRIVE_RANGES})

    @classmethod
    def check_params(cls, p: dict, n_robots: int) -> None:
        if p["target"] and p["target_xy"]:
            raise ParamError("ap-polygon", "target_xy", "give target_xy or target = true, not both")

    def __init__(self, robot_id, n_robots, params, geometry, rng) -> None:
        super().__init__(robot_id, n_robots, params, geometry, rng)
        p = self.configure(params)
        n = n_robots
        d = float(p["edge_m"])
        self._k = float(p["tension_k"])
        self._g = float(p["gain_per_s"])
        self._v_max = float(p["v_max_frac"]) * geometry.max_speed_mps
        self._ell = float(p["ell_m"])
        self._body = geometry.body_radius_m
        self._R = float(p["obstacle_range_m"])
        self._k_o = float(p["obstacle_k"])
        self._ignore_robots = bool(p["proximity_ignore_robots"])
        self._rob_reach = self._body + float(p["proximity_robot_tol_m"])
        tgt = p["target_xy"]                           # [] or [x, y] (PARAMS)
        self._target = (float(tgt[0]), float(tgt[1])) if tgt else None
        self._beacon = bool(p["target"])
        self._k_t = float(p["target_gain_per_s"])
        self._v_t = float(p["target_speed_mps"])
        self._ref_closest = p["target_ref"] == "closest"
        self._safety = float(p["safety_m"])
        self._k_s = float(p["safety_k"])
        self._keep_right = float(p["keep_right"])
        self._timeout = float(p["radio_timeout_s"])
        self.drive = drive_from_params(p, geometry)

        self._kind, self._dist = formation.neighbour_tables(n, robot_id, d)

        avoidance = bool(p["avoidance"])
        self._links = avoidance and n >= 6
        self._k_a = float(p["avoid_k"])
        self.avoid = formation.ActivationDistance(p, n, d)   # d_a and its adaptation (rf-polygon's)
        self._chir = avoidance and bool(p["chirality"]) and n >= 4
        self._k_c = float(p["chirality_k"])
        self._chir_min = float(p["chirality_min_frac"]) * math.sin(TWO_PI / n) if n >= 4 else 0.0

        self._rx_x = [0.0] * n
        self._rx_y = [0.0] * n
        self._rx_e = [0.0] * n
        self._rx_t = [-math.inf] * n
        self._px = [0.0] * n                           # this tick's known positions
        self._py = [0.0] * n
        self._known = [False] * n
        self._nb_x: list[float] = []                   # range-and-bearing, body frame
        self._nb_y: list[float] = []
        self._beam_k = -1
        self._beam_c: list[float] = []
        self._beam_s: list[float] = []
        # Telemetry of the last step (the law does not read it).
        self.u = (0.0, 0.0)                            # world-frame desired velocity, m/s
        self.e_local = 0.0
        self.e_total = 0.0
        self.sigma = 0
        self.majority = 0
        self.n_known = 0

    # ------------------------------------------------------------------------------------
    def consensus(self, xi: float, yi: float, xj: float, yj: float, j: int
                  ) -> tuple[float, float, float]:
        """w_ij (x_j - x_i) = 2 k (r - d_ij) e_ij and E_ij for a graph neighbour j (1.);
        (0, 0, 0) for an unconnected pair or coincident positions."""
        kind = self._kind[j]
        if kind not in (_KIND_ADJ, _KIND_DIAG):
            return 0.0, 0.0, 0.0
        dx, dy = xj - xi, yj - yi
        r = math.hypot(dx, dy)
        if r < _TINY:
            return 0.0, 0.0, 0.0
        err = r - self._dist[j]
        f = 2.0 * self._k * err / r
        return f * dx, f * dy, self._k * err * err

    def step(self, obs: Observation) -> Command:
        t_s = obs.t_s
        dt = obs.dt_s if obs.dt_s > 0.0 else 0.0
        self._ingest_radio(obs)
        drive = self.drive
        drive.begin(dt)
        pose = finite_pose(getattr(obs, "pose", None))
        if pose is None:
            self.u = (0.0, 0.0)
            v, w = drive.finish(0.0, 0.0, dt)
            return Command(v_mps=v, omega_rad_s=w, radio=None)
        x, y, th = pose
        c, s = math.cos(th), math.sin(th)
        n = self.n_robots
        me = self.robot_id
        cutoff = t_s - self._timeout
        px, py, known = self._px, self._py, self._known
        n_known = 0
        for j in range(n):
            if j == me:
                px[j], py[j], known[j] = x, y, True
            elif self._rx_t[j] >= cutoff:
                px[j], py[j], known[j] = self._rx_x[j], self._rx_y[j], True
            else:
                known[j] = False
                continue
            n_known += 1
        self.n_known = n_known

        # --- consensus (1.) and temporary links (4.), world frame ---------------------------
        ux = uy = e_loc = 0.0
        inside = False
        d_a = self.avoid.d_a
        for j in range(n):
            if j == me or not known[j]:
                continue
            kind = self._kind[j]
            if kind != _KIND_NONE:
                fx, fy, e = self.consensus(x, y, px[j], py[j], j)
                ux += fx
                uy += fy
                e_loc += e
            elif self._links:
                dx, dy = px[j] - x, py[j] - y
                r = math.hypot(dx, dy)
                if _TINY < r < d_a:
                    err = r - d_a
                    f = 2.0 * self._k_a * err / r
                    ux += f * dx
                    uy += f * dy
                    e_loc += self._k_a * err * err
                    inside = True

        # --- chirality (4.) -----------------------------------------------------------------
        self.sigma = 0
        if self._chir:
            ux_c, uy_c = self._chirality()
            ux += ux_c
            uy += uy_c

        # --- range and bearing: safety repulsion (5.), governor constraints ----------------
        nb_x, nb_y = self._nb_x, self._nb_y
        valid = 0
        sx = sy = 0.0
        for nb in obs.neighbours:
            r, ph = nb.range_m, nb.bearing_rad
            if not (r > 0.0 and math.isfinite(r) and math.isfinite(ph)):
                continue
            cph, sph = math.cos(ph), math.sin(ph)
            if valid == len(nb_x):
                nb_x.append(0.0)
                nb_y.append(0.0)
            nb_x[valid], nb_y[valid] = r * cph, r * sph
            valid += 1
            drive.constrain_robot(r, cph)
            if r < self._safety:
                f = 2.0 * self._k_s * (r - self._safety)
                sx += f * cph
                sy += f * sph

        # --- obstacles (2.), body frame -----------------------------------------------------
        ox, oy = self._obstacles(obs, valid)

        # --- sum, target (3.), cap, off-axis tracking (6.) ----------------------------------
        bx = self._g * (c * ux + s * uy + sx + ox)          # body frame, m/s
        by = self._g * (-s * ux + c * uy + sy + oy)
        if self._beacon:
            self._sight_beacon(obs, x, y, c, s)
        if self._target is not None:
            tx, ty = self._target_term(n)
            bx += c * tx + s * ty
            by += -s * tx + c * ty
        if valid:                                       # jam resolution of 5. (rf-polygon's)
            bx, by = keep_right(bx, by, self._nb_x, self._nb_y, valid, self._safety,
                                self.drive.contact, self._keep_right)
        norm = math.hypot(bx, by)
        if norm > self._v_max:
            bx *= self._v_max / norm
            by *= self._v_max / norm
        v, w = drive.finish(bx, by / self._ell, dt)

        # --- energies and the d_a adaptation (4.) -------------------------------------------
        e_tot = total_energy(e_loc, self._rx_e, self._rx_t, t_s - self._timeout)
        self.avoid.update(e_tot, inside, dt, adapt=self._links)
        self.e_local = e_loc
        self.e_total = e_tot
        self.u = (c * bx - s * by, s * bx + c * by)
        return Command(v_mps=v, omega_rad_s=w, radio=encode_state(x, y, e_loc))

    # ------------------------------------------------------------------------------------
    def _turn(self, j: int) -> int:
        """sigma_j of 4. from the known positions: +1 / -1 / 0."""
        n = self.n_robots
        a, b = (j - 1) % n, (j + 1) % n
        px, py, known = self._px, self._py, self._known
        if not (known[a] and known[b] and known[j]):
            return 0
        return turn_sign(px[a] - px[j], py[a] - py[j], px[b] - px[j], py[b] - py[j], self._chir_min)

    def _chirality(self) -> tuple[float, float]:
        """Majority of the signs, and the pull to the mirror position if ours disagrees."""
        n = self.n_robots
        me = self.robot_id
        signs = [self._turn(j) for j in range(n)]
        self.sigma = sig = signs[me]
        self.majority = major = majority(signs)
        if not sig or not major or sig == major:
            return 0.0, 0.0
        a, b = (me - 1) % n, (me + 1) % n
        px, py = self._px, self._py
        pull = mirror_pull(px[a] - px[me], py[a] - py[me], px[b] - px[a], py[b] - py[a], self._k_c)
        return pull if pull is not None else (0.0, 0.0)

    def _obstacles(self, obs: Observation, valid: int) -> tuple[float, float]:
        """Obstacle term of 2. in the body frame; adds governor constraints for the hits."""
        prox = obs.proximity_m
        if not prox:
            return 0.0, 0.0
        kb = len(prox)
        if kb != self._beam_k:
            self._beam_k = kb
            self._beam_c, self._beam_s = beam_trig(kb)
        lim = self._R
        pmax = obs.proximity_max_m
        if 0.0 < pmax < lim:
            lim = pmax
        bc, bs = self._beam_c, self._beam_s
        body = self._body
        reach2 = self._rob_reach * self._rob_reach
        nb_x, nb_y = self._nb_x, self._nb_y
        drive = self.drive
        ox = oy = 0.0
        for b, rho in enumerate(prox):
            if not rho < lim:                              # no hit (also rejects NaN)
                continue
            if rho < 0.0:
                rho = 0.0
            if self._ignore_robots and valid:
                hx, hy = (body + rho) * bc[b], (body + rho) * bs[b]
                if hits_robot(hx, hy, nb_x, nb_y, valid, reach2):
                    continue
            f = 2.0 * self._k_o * (rho - self._R)
            ox += f * bc[b]
            oy += f * bs[b]
            drive.constrain(bc[b], rho - drive.clearance)
        return ox, oy

    def _sight_beacon(self, obs: Observation, x: float, y: float, c: float, s: float) -> None:
        """target = true: goal beacon 0 in the world frame, kept while it is out of sight."""
        goals = getattr(obs, "goals", None)
        if not goals:
            return
        try:
            r, b = float(goals[0][0]), float(goals[0][1])
        except (TypeError, ValueError, IndexError):
            return
        if r >= 0.0 and math.isfinite(r) and math.isfinite(b):
            cb, sb = math.cos(b), math.sin(b)
            self._target = (x + r * (c * cb - s * sb), y + r * (s * cb + c * sb))

    def _target_term(self, n: int) -> tuple[float, float]:
        """u_t of 3., world frame, m/s."""
        tx, ty = self._target
        px, py, known = self._px, self._py, self._known
        if self._ref_closest:
            best = math.inf
            rx = ry = 0.0
            for j in range(n):
                if known[j]:
                    d2 = (px[j] - tx) ** 2 + (py[j] - ty) ** 2
                    if d2 < best:
                        best, rx, ry = d2, px[j], py[j]
        else:
            m = sum(known)
            rx = sum(px[j] for j in range(n) if known[j]) / m
            ry = sum(py[j] for j in range(n) if known[j]) / m
        dx, dy = self._k_t * (tx - rx), self._k_t * (ty - ry)
        norm = math.hypot(dx, dy)
        if norm > self._v_t:
            dx *= self._v_t / norm
            dy *= self._v_t / norm
        return dx, dy

    def _ingest_radio(self, obs: Observation) -> None:
        """Store the latest (x, y, E_local) per source; ignore anything malformed (7.)."""
        n = self.n_robots
        me = self.robot_id
        for src, payload in radio_items(obs.radio, n, me):
            st = decode_state(payload)
            if st is None:
                continue
            self._rx_x[src], self._rx_y[src], self._rx_e[src] = st
            self._rx_t[src] = obs.t_s

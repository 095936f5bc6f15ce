"""lft: seed 001's leader-follower formation with the LFT transformation and a dynamic window.

The leader follows waypoints; each follower tracks its slot of the (transformed) wedge from
range, bearing and radio, and a dynamic window over its wheel speeds keeps it clear of robots
and obstacles. The law, its equations (numbered as the comments cite them) and the choices
behind it: docs/lft.md.
"""
from __future__ import annotations

import math
import operator

from ..app import App, Command, Observation, radio_items, register
from ..control import wrap_angle
from ..control.drive import capped_wheels, slew, twist
from ..control.dwa import arc_contact, margin_and_free as _margin_and_free  # noqa: F401 (arc_contact: tests)
from ..control.fov import beam_hits, density
from ..control.headings import leader_heading, update_relative_headings
from ..control.paths import WaypointPath
from ..control.radio import HOPS_NONE as _HOPS_NONE, LFT_MAX_ENTRIES, decode_lft, encode_lft
from ..control.transform import (choose_lon_eta, closest_slots, formation_slots, lft_lateral,
                                 lft_longitudinal, sig as _sig)
from ..params import NON_NEGATIVE, POSITIVE, UNIT, ParamError, ParamSpec, at_least, between, per_robot

_CHOICES: dict = {}


@register
class Lft(App):
    """Seed 001 leader-follower formation with LFT and DWA (see the module docstring)."""
    name = "lft"
    TELEMETRY = ("eta",)                             # obstacle density in the field of view (seed's E_A)
    ROBOT_PARAMS = {"wheel_accel_rad_s2": "max_wheel_accel_rad_s2"}   # from the robot's Geometry

    def telemetry(self) -> tuple[float, ...]:
        return (float(self.eta),)

    DEFAULTS: dict = {
        # --- formation (2., seed S1-I) ------------------------------------------------------
        "leader_id": 0,                 # robot that drives the waypoints
        "side_m": 1.0,                  # m, side of the default wedge (seed: triangle of 1 m)
        "slots": [],                    # [[ahead_m, left_m], ...] per robot id; [] = wedge_slots
        "gain_u": 0.8,                  # 1/s, K_u of eq. 4 (seed 0.8)
        "gain_phi": 0.8,                # 1/s, K_phi of eq. 5 (seed 0.8)
        "weight_low": 1.0,              # 1, w_lo of the weight functions (ours)
        "weight_high": 3.0,             # 1, w_hi
        "weight_mid_m": 0.5,            # m, c_iL - |s_i| at which w_fl = w_ff
        "weight_width_m": 0.25,         # m, logistic width h of the weights
        "feedforward": 0.0,             # 1, f: slot-velocity feedforward (seed: none)
        "offaxis_m": 0.15,              # m, l: control point ahead of the centre (ours)
        "align_speed_mps": 0.1,         # m/s, eq. 5 fades in below this |u| (ours)
        "heading_filter": 0.5,          # 1, gain of the relative-heading filter (1 = none)
        # --- LFT (4.) ---------------------------------------------------------------------
        "lft": True,                    # False: fixed slots
        "lft_period_s": 0.1,            # s, T: eta and slot update period (seed 100 ms)
        "fov_range_m": 1.5,             # m, gamma: field-of-view range from the rim (ours)
        "fov_angle_rad": 1.5707963267948966,  # rad, sigma: full field-of-view angle (ours)
        "slot_query": True,             # eta also looks toward the default slot (seed III-A)
        "lft_k1": 10.0,                 # 1, k1 of eq. 11 (ALGORITHMS.md [INF])
        "lft_k2": 0.5,                  # 1, k2 of eq. 11
        "lft_normalise": True,          # rescale the sigmoid to exactly 0 and 1 at the ends
        "eta_tau_rise_s": 0.3,          # s, eta filter time constant when eta_raw > eta
        "eta_tau_fall_s": 1.5,          # s, ... when eta_raw < eta (leave the column slowly)
        "bias_rate_mps": 0.4,           # m/s, largest slot speed (Remark 2)
        "column_spacing_m": 0.8,        # m, spacing of the column psi(1)
        "column_rank": [],              # rank in the column per robot id; [] = followers by id
        "column_lon_eta": 0.0,          # 1, eta at which a slot reaches its column place ahead-
                                        # back (1: the seed's psi^y; 0: 1 if eq. 9 holds, else
                                        # the largest of 0.9 ... 0.3 that keeps it)
        "slot_min_sep_m": 0.45,         # m, epsilon of eq. 9 (diameter 0.36 + margin)
        "robot_tol_m": 0.1,             # m, a beam hit this close to a seen robot's rim is it
        # --- DWA (5.) ---------------------------------------------------------------------
        "dwa": True,                    # False: drive the reference directly
        "dwa_a": 1.0,                   # 1, a of eq. 6 (seed)
        "dwa_b": 10.0,                  # 1, b of eq. 6 (seed)
        "dwa_grid": 5,                  # grid points per wheel axis
        "dwa_free_path_m": 1.0,         # m, free arc length at which C saturates to 1
        "dwa_soft_margin_m": 0.0,       # m, added to the contact radius for C only
        "dwa_margin_m": 0.03,           # m, added to the contact radii
        "dwa_brake_mps2": 1.0,          # m/s^2, deceleration assumed for stopping
        "dwa_brake_lag_s": 0.15,        # s, time before braking takes hold
        "wheel_accel_rad_s2": 25.0,     # rad/s^2, wheel acceleration of the window (default:
                                        # the robot's Geometry.max_wheel_accel_rad_s2)
        "v_max_frac": 1.0,              # 1, V_MAX = this * geometry max speed
        "allow_reverse": True,          # candidates may drive backwards
        # --- leader (7.) ------------------------------------------------------------------
        "waypoints": [],                # [[x_m, y_m], ...] in the leader's localisation frame
        "loop": True,                   # close the waypoint list
        "leader_speed_mps": 0.5,        # m/s (seed S1-I: ~0.5)
        "wait_lag_m": 0.0,              # m, the leader slows while a follower lags its slot by more
                                        # (0: never, the seed's leader); stops at twice this
        "lookahead_m": 0.6,             # m, pure-pursuit carrot distance
        "stop_radius_m": 0.05,          # m, the leader stops this close to the last waypoint
        # --- radio (6.) -------------------------------------------------------------------
        "radio_timeout_s": 0.5,         # s, received data older than this expire
    }
    PARAMS = ParamSpec(name, DEFAULTS, choices=_CHOICES,
                       shapes={"slots": "points", "waypoints": "points"}, ranges={
                           "leader_id": NON_NEGATIVE, "side_m": POSITIVE, "gain_u": NON_NEGATIVE,
                           "gain_phi": NON_NEGATIVE, "heading_filter": UNIT,
                           "fov_angle_rad": between(0.0, 2.0 * math.pi), "dwa_grid": at_least(2),
                           "v_max_frac": NON_NEGATIVE,
                           "column_lon_eta": between(0.0, 1.0)})

    @classmethod
    def check_params(cls, p: dict, n_robots: int) -> None:
        if not 0 <= p["leader_id"] < n_robots:
            raise ParamError("lft", "leader_id", f"leader_id {p['leader_id']} outside 0..{n_robots - 1}",
                             f"a robot id 0..{n_robots - 1}")
        per_robot("lft", "slots", p["slots"], n_robots, "[ahead, left] pair")
        per_robot("lft", "column_rank", p["column_rank"], n_robots, "rank")

    def __init__(self, robot_id, n_robots, params, geometry, rng) -> None:
        super().__init__(robot_id, n_robots, params, geometry, rng)
        p = self.configure(params)
        n = n_robots
        self._lid = int(p["leader_id"])
        self.is_leader = robot_id == self._lid
        self.slots0, self.col_lon = formation_slots(n, self._lid, p["slots"], float(p["side_m"]),
                                                    p["column_rank"], float(p["column_spacing_m"]))
        self._k1 = float(p["lft_k1"])
        self._k2 = float(p["lft_k2"])
        self._norm = bool(p["lft_normalise"])
        eps = float(p["slot_min_sep_m"])
        lon_eta = float(p["column_lon_eta"])
        if lon_eta > 0.0:
            best = closest_slots(self.slots0, self.col_lon, self._lid, self._k1, self._k2, self._norm, lon_eta)
        else:
            lon_eta, best = choose_lon_eta(self.slots0, self.col_lon, self._lid, self._k1, self._k2, self._norm, eps)
        if best < eps:
            raise ParamError("lft", "slot_min_sep_m", f"slots violate eq. 9: two slots come "
                             f"{best:.3f} m close (< slot_min_sep_m = {eps})")
        self.lon_eta = lon_eta
        self.min_slot_separation = best

        self.wheel_limits(p["v_max_frac"])
        self._ku = float(p["gain_u"])
        self._kphi = float(p["gain_phi"])
        self._w_lo = float(p["weight_low"])
        self._w_hi = float(p["weight_high"])
        self._w_mid = float(p["weight_mid_m"])
        self._w_h = max(float(p["weight_width_m"]), 1e-6)
        self._ff = float(p["feedforward"])
        self._l = max(float(p["offaxis_m"]), 1e-3)
        self._v_align = max(float(p["align_speed_mps"]), 1e-6)
        self._hf = min(max(float(p["heading_filter"]), 0.0), 1.0)
        self._lft = bool(p["lft"]) and not self.is_leader
        self._lft_T = float(p["lft_period_s"])
        self._gamma = float(p["fov_range_m"])
        self._half_fov = 0.5 * float(p["fov_angle_rad"])
        self._query = bool(p["slot_query"])
        self._tau_up = max(float(p["eta_tau_rise_s"]), 1e-6)
        self._tau_dn = max(float(p["eta_tau_fall_s"]), 1e-6)
        self._rate = float(p["bias_rate_mps"])
        self._rob_tol = float(p["robot_tol_m"])
        self._dwa = bool(p["dwa"])
        self._a = float(p["dwa_a"])
        self._b = float(p["dwa_b"])
        self._grid = max(int(p["dwa_grid"]), 2)
        self._free_cap = max(float(p["dwa_free_path_m"]), 1e-6)
        self._soft = max(float(p["dwa_soft_margin_m"]), 0.0)
        self._margin = float(p["dwa_margin_m"])
        self._brake = max(float(p["dwa_brake_mps2"]), 1e-6)
        self._lag = max(float(p["dwa_brake_lag_s"]), 0.0)
        self._wacc = max(float(p["wheel_accel_rad_s2"]), 1e-6)
        self._reverse = bool(p["allow_reverse"])
        self._timeout = float(p["radio_timeout_s"])
        wps = p["waypoints"]
        self.path = WaypointPath(wps, bool(p["loop"]), float(p["lookahead_m"]),
                                 float(p["stop_radius_m"]))
        self._v_lead = float(p["leader_speed_mps"])
        self._wait = float(p["wait_lag_m"])

        # Radio state per source: time, slot, eta, v, w, psi, hops, bearings {id: bearing}.
        self._rx_t = [-math.inf] * n
        self._rx_slot = list(self.slots0)
        self._rx_eta = [0.0] * n
        self._rx_v = [0.0] * n
        self._rx_w = [0.0] * n
        self._rx_psi = [0.0] * n
        self._rx_hops = [_HOPS_NONE] * n
        self._rx_bear: list[dict] = [{} for _ in range(n)]
        self._rx_new = [False] * n
        # Relative headings phi_j - phi_i: estimate, last update time.
        self._rel = [0.0] * n
        self._rel_t = [-math.inf] * n
        self._prev_bear: dict = {}                      # own bearings of the last tick
        self._wl = self._wr = 0.0                       # last wheel set-points, rad/s
        self._w_cmd = 0.0                               # last commanded omega
        self._v_cmd = 0.0
        self._t_lft = -math.inf
        self._eta_raw = 0.0
        # Telemetry (tests and loggers; the law does not read it).
        self.slot = self.slots0[robot_id]
        self.eta = 0.0
        self.psi = None                                 # phi_L - phi_i estimate or None
        self.hops = 0 if self.is_leader else _HOPS_NONE
        self.u = (0.0, 0.0)
        self.ref = (0.0, 0.0)
        self.dwa_active = False
        self.dwa_admissible = 0

    # ------------------------------------------------------------------------------ setup
    def slot_target(self, j: int, eta: float) -> tuple[float, float]:
        """psi_j(eta) of 4. for robot j (the leader's slot never moves)."""
        lon0, lat0 = self.slots0[j]
        if j == self._lid:
            return (lon0, lat0)
        return (lft_longitudinal(lon0, self.col_lon[j], eta, self.lon_eta),
                lft_lateral(lat0, eta, self._k1, self._k2, self._norm))

    # ------------------------------------------------------------------------------ step
    def step(self, obs: Observation) -> Command:
        dt = obs.dt_s if obs.dt_s > 0.0 else 0.0
        t = obs.t_s
        me = self.robot_id
        self._ingest(obs)
        seen = {}                                       # id -> (range, bearing), copied
        pts = []                                # (x, y, contact radius, obstacle?) body frame
        rc_robot = 2.0 * self._body + self._margin
        for nb in obs.neighbours:
            r = nb.range_m
            b = nb.bearing_rad
            if not (r > 0.0 and math.isfinite(r) and math.isfinite(b)):
                continue
            pts.append((r * math.cos(b), r * math.sin(b), rc_robot, False))
            try:
                j = operator.index(nb.id)
            except TypeError:
                continue
            if 0 <= j < self.n_robots and j != me and j not in seen:
                seen[j] = (r, b)
        robots = list(pts)
        self._update_headings(seen, t, dt)
        hits = beam_hits(obs.proximity_m, obs.proximity_max_m, self._body, self._rob_tol, robots)
        if self.is_leader:
            v_ref, w_ref, ux, uy = self._leader_ref(obs, seen, t)
        else:
            if self._lft and t - self._t_lft >= self._lft_T - 1e-9:
                self._update_lft(obs, hits, t - self._t_lft if self._t_lft > -math.inf else dt)
                self._t_lft = t
            v_ref, w_ref, ux, uy = self._follower_ref(seen, t)
        self.u = (ux, uy)
        self.ref = (v_ref, w_ref)
        rc_obs = self._body + self._margin
        pts.extend((x, y, rc_obs, True) for x, y, _ in hits)
        v, w = self._choose(v_ref, w_ref, pts, dt)
        self._v_cmd, self._w_cmd = v, w
        self._prev_bear = {j: rb[1] for j, rb in seen.items()}
        return Command(v_mps=v, omega_rad_s=w, radio=self._payload(seen))

    # ------------------------------------------------------------------------------ radio
    def _ingest(self, obs: Observation) -> None:
        n = self.n_robots
        new = self._rx_new
        for k in range(n):
            new[k] = False
        for src, data in radio_items(obs.radio, n, self.robot_id):
            msg = decode_lft(data, n, src)
            if msg is None:
                continue
            eta, slot, v, w, psi, hops, bear = msg
            self._rx_t[src] = obs.t_s
            self._rx_eta[src] = eta
            self._rx_slot[src] = slot if src != self._lid else (0.0, 0.0)
            self._rx_v[src] = v
            self._rx_w[src] = w
            self._rx_psi[src] = psi
            self._rx_hops[src] = hops
            self._rx_bear[src] = bear
            new[src] = True

    def _payload(self, seen: dict) -> bytes:
        near = sorted(seen.items(), key=lambda kv: kv[1][0])[:LFT_MAX_ENTRIES]
        psi = self.psi if self.psi is not None else 0.0
        hops = 0 if self.is_leader else (self.hops if self.psi is not None else _HOPS_NONE)
        return encode_lft(self.eta, self.slot, self._v_cmd, self._w_cmd, psi, hops, near)

    # ------------------------------------------------------------------------------ 1. headings
    def _update_headings(self, seen: dict, t: float, dt: float) -> None:
        n, me = self.n_robots, self.robot_id
        update_relative_headings(me, n, t, dt, self._w_cmd, self._timeout, self._hf, self._rel, self._rel_t,
                                 self._rx_t, self._rx_w, self._rx_new, self._rx_bear, self._prev_bear)
        if self.is_leader:
            self.psi, self.hops = 0.0, 0
        else:
            self.psi, self.hops = leader_heading(me, n, self._lid, t, self._timeout, self._rel, self._rel_t,
                                                 self._rx_t, self._rx_hops, self._rx_psi, _HOPS_NONE)

    # ------------------------------------------------------------------------------ 4. LFT
    def _update_lft(self, obs: Observation, hits: list, period: float) -> None:
        k, body = len(obs.proximity_m), self._body
        eta_raw = density(k, hits, 0.0, self._half_fov, self._gamma, body)
        if self._query and self.psi is not None:
            lon0, lat0 = self.slots0[self.robot_id]
            dx, dy = lon0 - self.slot[0], lat0 - self.slot[1]
            if math.hypot(dx, dy) > 0.05:
                c, s = math.cos(self.psi), math.sin(self.psi)
                qx, qy = c * dx - s * dy, s * dx + c * dy
                dist = math.hypot(qx, qy)
                eta_raw = max(eta_raw, density(k, hits, math.atan2(qy, qx), self._half_fov, dist + body, body))
        self._eta_raw = eta_raw
        tau = self._tau_up if eta_raw > self.eta else self._tau_dn
        self.eta += (1.0 - math.exp(-period / tau)) * (eta_raw - self.eta)
        self.eta = min(1.0, max(0.0, self.eta))
        tx, ty = self.slot_target(self.robot_id, self.eta)
        dx, dy = tx - self.slot[0], ty - self.slot[1]
        d = math.hypot(dx, dy)
        lim = self._rate * period
        if d > lim:
            dx, dy = dx * lim / d, dy * lim / d
        self.slot = (self.slot[0] + dx, self.slot[1] + dy)

    # ------------------------------------------------------------------------------ 2., 3.
    def weights(self, c_il: float | None) -> tuple[float, float]:
        """(w_fl, w_ff) for the follower-leader distance c_il (None: unknown, the midpoint)."""
        if c_il is None:
            s = 0.5
        else:
            base = math.hypot(*self.slot)
            s = _sig((c_il - base - self._w_mid) / self._w_h)
        w_fl = self._w_lo + (self._w_hi - self._w_lo) * s
        return w_fl, self._w_lo + self._w_hi - w_fl

    def _follower_ref(self, seen: dict, t: float) -> tuple[float, float, float, float]:
        psi = self.psi
        if psi is None or not seen:
            return 0.0, 0.0, 0.0, 0.0
        c, s = math.cos(psi), math.sin(psi)
        lid = self._lid
        w_fl, w_ff = self.weights(seen[lid][0] if lid in seen else None)
        si = self.slot
        sx = sy = wsum = 0.0
        deg = 0
        for j, (r, b) in seen.items():
            if j == lid:
                sj, w = (0.0, 0.0), w_fl
            else:
                sj = self._rx_slot[j] if t - self._rx_t[j] <= self._timeout else self.slots0[j]
                w = w_ff
            bx, by = sj[0] - si[0], sj[1] - si[1]
            sx += w * (r * math.cos(b) - (c * bx - s * by))
            sy += w * (r * math.sin(b) - (s * bx + c * by))
            wsum += w
            deg += 1
        inv = 1.0 / (deg + 1)
        kap = wsum * inv
        ux = self._ku * (sx * inv + kap * self._l * (c - 1.0))
        uy = self._ku * (sy * inv + kap * self._l * s)
        if self._ff and t - self._rx_t[lid] <= self._timeout:
            vl, wl = self._rx_v[lid], self._rx_w[lid]
            px, py = c * si[0] - s * si[1], s * si[0] + c * si[1]
            ux += self._ff * (vl * c - wl * py)
            uy += self._ff * (vl * s + wl * px)
        mag = math.hypot(ux, uy)
        if mag > self._v_max:                          # keep the direction, bound the speed
            ux *= self._v_max / mag
            uy *= self._v_max / mag
        mag = math.hypot(ux, uy)
        lam = max(0.0, 1.0 - mag / self._v_align)
        return ux, uy / self._l + lam * self._kphi * wrap_angle(psi), ux, uy

    # ------------------------------------------------------------------------------ 7. leader
    def _leader_ref(self, obs: Observation, seen: dict, t: float) -> tuple[float, float, float, float]:
        speed = self._v_lead
        if self._wait > 0.0:
            lag = 0.0
            for j, (r, _b) in seen.items():           # lag: range beyond the slot's distance
                sj = self._rx_slot[j] if t - self._rx_t[j] <= self._timeout else self.slots0[j]
                d = r - (sj[0] * sj[0] + sj[1] * sj[1]) ** 0.5
                if d > lag:
                    lag = d
            speed *= min(1.0, max(0.0, 2.0 - lag / self._wait))
        ux, uy = self.path.reference(getattr(obs, "pose", None), speed, self._l)
        return ux, uy / self._l, ux, uy

    # ------------------------------------------------------------------------------ 5. DWA
    def _wheels(self, v: float, w: float) -> tuple[float, float]:
        return capped_wheels(v, w, self._r_w, self._half_axle, self._w_wheel)

    def _slew(self, wl: float, wr: float, dw: float) -> tuple[float, float]:
        return slew(wl, wr, self._wl, self._wr, dw)

    def _twist(self, wl: float, wr: float) -> tuple[float, float]:
        return twist(wl, wr, self._r_w, self._half_axle)

    def _choose(self, v_ref: float, w_ref: float, pts: list, dt: float) -> tuple[float, float]:
        dw = self._wacc * dt if dt > 0.0 else self._w_wheel
        want = self._slew(*self._wheels(v_ref, w_ref), dw)
        if not self._reverse and self._twist(*want)[0] < 0.0:
            want = self._slew(*self._wheels(0.0, w_ref), dw)
        self.dwa_active = False
        if not self._dwa:
            return self._commit(want)
        v_top = self._v_max
        reach = v_top * self._lag + v_top * v_top / (2.0 * self._brake)
        reach = max(reach, self._free_cap + self._soft)
        near = [q for q in pts if math.hypot(q[0], q[1]) - q[2] < reach]
        if not near:
            return self._commit(want)
        self.dwa_active = True
        g = self._grid
        lo_l, hi_l = max(-self._w_wheel, self._wl - dw), min(self._w_wheel, self._wl + dw)
        lo_r, hi_r = max(-self._w_wheel, self._wr - dw), min(self._w_wheel, self._wr + dw)
        cands = [want, self._slew(0.0, 0.0, dw)]
        for a in range(g):
            wl = lo_l + (hi_l - lo_l) * a / (g - 1)
            for b in range(g):
                cands.append((wl, lo_r + (hi_r - lo_r) * b / (g - 1)))
        l = self._l
        soft = self._soft
        best = None
        best_score = -math.inf
        fallback = None
        fb_margin = -math.inf
        admissible = 0
        for wl, wr in cands:
            v, w = self._twist(wl, wr)
            if not self._reverse and v < -1e-9:
                continue
            s_stop = abs(v) * self._lag + v * v / (2.0 * self._brake)
            margin, free = _margin_and_free(v, w, near, s_stop, soft, fb_margin)
            if margin > fb_margin:
                fb_margin, fallback = margin, (wl, wr)
            if margin < 0.0:
                continue
            admissible += 1
            p_term = -math.hypot(v - v_ref, l * (w - w_ref)) / v_top
            c_term = min(1.0, free / self._free_cap)
            score = self._a * p_term + self._b * c_term
            if score > best_score + 1e-12:
                best_score, best = score, (wl, wr)
        self.dwa_admissible = admissible
        return self._commit(best if best is not None else fallback)

    def _commit(self, wheels: tuple[float, float]) -> tuple[float, float]:
        self._wl, self._wr = wheels
        return self._twist(*wheels)

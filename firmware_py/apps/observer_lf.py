"""observer-lf: seed 003's leader-follower with distributed observers and a dynamic-gain APF.

Each follower estimates the leader's state (from range, bearing and the radio), tracks its slot
relative to the estimate and keeps clear of robots and obstacles with an artificial potential
field. The law, its equations (numbered as the comments cite them) and the choices behind
it: docs/observer-lf.md.
"""
from __future__ import annotations

import math
import operator

from ..app import App, Command, Observation, radio_items, register
from ..control import wrap_angle
from ..control.drive import cap_twist, unicycle_step
from ..control.paths import WaypointPath, wedge_slots
from ..control.potential import apf_coefficient, omega_factor
from ..control.radio import MILLI, decode_observer, encode_observer
from ..control.sensing import obstacle_points, own_pose
from ..params import NON_NEGATIVE, POSITIVE, UNIT, ParamError, ParamSpec, per_robot, robot_ids

_F_LEADER, _F_VALID, _F_PINNED = 1, 2, 4
_CHOICES = {"omega_form": ("tanh", "sin"), "offset_frame": ("world", "leader"),
            "leader_position": ("rab", "radio"), "observer_init": ("first", "own")}


@register
class ObserverLf(App):
    """Seed 003 leader-follower formation with observers and APF (see the module docstring)."""
    name = "observer-lf"
    TELEMETRY = ("leader_x_est", "leader_y_est")    # this robot's estimate of the leader's position

    def telemetry(self) -> tuple[float, ...]:
        if self.est is None or not self.valid:
            return (math.nan, math.nan)
        return (self.est[0], self.est[1])

    DEFAULTS: dict = {
        # --- formation and graph (1.) -----------------------------------------------------
        "leader_id": 0,                 # robot that drives the waypoints
        "side_m": 1.0,                  # m, side of the default wedge of offsets (ours)
        "offsets": [],                  # [[dx, dy], ...] per robot id, leader [0, 0]; [] = wedge
        "offset_frame": "world",        # "world" (seed's proof) | "leader" (rotated by th^_L)
        "graph_edges": [],              # [[i, j], ...] follower pairs; [] = who sees whom
        "pinned": [],                   # follower ids with b_i = 1; [] = who sees the leader
        # --- observers (2.) ----------------------------------------------------------------
        "obs_k_pos": 3.0,               # 1/s, k_x = k_y
        "obs_k_theta": 3.0,             # 1/s
        "obs_k_v": 3.0,                 # 1/s
        "obs_k_v_sign": 0.1,            # m/s^2, k_v' of the sign term
        "obs_k_w": 3.0,                 # 1/s
        "obs_k_w_sign": 0.1,            # rad/s^2, k_w'
        "sign_width": 0.05,             # (m/s or rad/s) boundary layer of sgn
        "observer_step_max": 0.9,       # 1, bound on dt k (d_i + b_i)
        "leader_position": "rab",       # pinned: leader position from "rab" or "radio"
        "observer_init": "first",       # start from the "first" information or "own" pose
        # --- controller (4.) ---------------------------------------------------------------
        "ctrl_k1": 0.5,                 # 1/s, k1 of eq. 29
        "ctrl_k2": 0.5,                 # 1/s, k2 of eq. 30
        "track_error_max_m": 1.0,       # m, |x^_L + delta - p_i| is clipped to this (ours)
        "omega_form": "tanh",           # f of eq. 30: "tanh" (slide) | "sin"
        "v_max_frac": 1.0,              # 1, speed limit / geometry max speed
        # --- APF and dynamic gain (3., 5.) ---------------------------------------------------
        "apf_robot_r_m": 0.40,          # m, collision range r between robot centres
        "apf_robot_R_m": 0.90,          # m, detection range R between robot centres
        "apf_obstacle_r_m": 0.22,       # m, collision range r, centre to obstacle point
        "apf_obstacle_R_m": 0.70,       # m, detection range R, centre to obstacle point
        "apf_gain": 0.01,               # m^2, vs_0: static gain / initial dynamic gain
        "apf_grad_max_m": 3.0,          # m, bound on |dV/dp_i| per object (> track_error_max_m)
        "dynamic_gain": True,           # eq. 31 (False: static gain)
        "gain_rate": 0.02,              # m^2/s, gain_rate of 5.
        "gain_min": 0.005,              # m^2, lower bound of vs
        "gain_max": 0.1,                # m^2, upper bound of vs (Assumption 4)
        "cluster_gap_m": 0.15,          # m, proximity hits closer than this are one object
        "robot_tol_m": 0.1,             # m, a hit this close to a seen robot's rim is it
        # --- leader (7.) -------------------------------------------------------------------
        "waypoints": [],                # [[x_m, y_m], ...] in the localisation frame
        "loop": True,                   # close the waypoint list
        "leader_speed_mps": 0.3,        # m/s (seed: missing; QBot2e-like)
        "lookahead_m": 0.6,             # m, pure-pursuit carrot distance
        "offaxis_m": 0.15,              # m, the leader's pursuit point ahead of its centre
        "stop_radius_m": 0.05,          # m, the leader stops this close to the last waypoint
        # --- radio (6.) ---------------------------------------------------------------------
        "radio_timeout_s": 0.5,         # s, received data older than this expire
        "radio_timestamps": True,       # trust the senders' clocks (lockstep: the host clock)
    }
    PARAMS = ParamSpec(name, DEFAULTS, choices=_CHOICES, shapes={
        "offsets": "points", "graph_edges": "pairs", "pinned": "ids", "waypoints": "points"}, ranges={
        "leader_id": NON_NEGATIVE, "side_m": POSITIVE, "observer_step_max": UNIT,
        "ctrl_k1": NON_NEGATIVE, "ctrl_k2": NON_NEGATIVE, "v_max_frac": NON_NEGATIVE})

    @classmethod
    def check_params(cls, p: dict, n_robots: int) -> None:
        if not 0 <= p["leader_id"] < n_robots:
            raise ParamError("observer-lf", "leader_id", f"leader_id {p['leader_id']} outside "
                             f"0..{n_robots - 1}", f"a robot id 0..{n_robots - 1}")
        per_robot("observer-lf", "offsets", p["offsets"], n_robots, "[dx, dy] pair")
        robot_ids("observer-lf", "pinned", p["pinned"], n_robots)
        for e in p["graph_edges"]:
            robot_ids("observer-lf", "graph_edges", e, n_robots)

    def __init__(self, robot_id, n_robots, params, geometry, rng) -> None:
        super().__init__(robot_id, n_robots, params, geometry, rng)
        p = self.configure(params)
        n = n_robots
        self._lid = lid = int(p["leader_id"])
        self.is_leader = robot_id == lid
        offs = p["offsets"]
        if not offs:
            base = wedge_slots(n, float(p["side_m"]))
            order = [lid] + [j for j in range(n) if j != lid]
            offs = [None] * n
            for k, j in enumerate(order):
                offs[j] = base[k]
        lx, ly = offs[lid]
        self.offsets = [(float(o[0]) - lx, float(o[1]) - ly) for o in offs]
        self._leader_frame = p["offset_frame"] == "leader"
        edges = p["graph_edges"]
        self._graph = None
        if edges:
            self._graph = set()
            for e in edges:                            # [i, j] robot ids (check_params)
                i, j = int(e[0]), int(e[1])
                if i == robot_id and j != robot_id and 0 <= j < n:
                    self._graph.add(j)
                elif j == robot_id and i != robot_id and 0 <= i < n:
                    self._graph.add(i)
            self._graph.discard(lid)
        self._pinned_cfg = None
        if p["pinned"]:
            self._pinned_cfg = robot_id in {int(x) for x in p["pinned"]}
        self._kp = float(p["obs_k_pos"])
        self._kth = float(p["obs_k_theta"])
        self._kv = float(p["obs_k_v"])
        self._kvs = float(p["obs_k_v_sign"])
        self._kw = float(p["obs_k_w"])
        self._kws = float(p["obs_k_w_sign"])
        self._sw = max(float(p["sign_width"]), 1e-9)
        self._step_max = float(p["observer_step_max"])
        self._lead_rab = p["leader_position"] == "rab"
        self._init_first = p["observer_init"] == "first"
        self._k1 = float(p["ctrl_k1"])
        self._k2 = float(p["ctrl_k2"])
        self._track_max = max(float(p["track_error_max_m"]), 1e-6)
        self._form = p["omega_form"]
        self.wheel_limits(p["v_max_frac"])
        self._rr = float(p["apf_robot_r_m"])
        self._rR = float(p["apf_robot_R_m"])
        self._or = float(p["apf_obstacle_r_m"])
        self._oR = float(p["apf_obstacle_R_m"])
        self._gain0 = float(p["apf_gain"])
        self._gmax_grad = float(p["apf_grad_max_m"])
        self._dyn = bool(p["dynamic_gain"])
        self._rate = float(p["gain_rate"])
        self._g_lo = float(p["gain_min"])
        self._g_hi = float(p["gain_max"])
        self._cluster = float(p["cluster_gap_m"])
        self._rob_tol = float(p["robot_tol_m"])
        self._timeout = float(p["radio_timeout_s"])
        self._stamps = bool(p["radio_timestamps"])
        self.path = WaypointPath(p["waypoints"], bool(p["loop"]), float(p["lookahead_m"]),
                                 float(p["stop_radius_m"]))
        self._v_lead = float(p["leader_speed_mps"])
        self._l = max(float(p["offaxis_m"]), 1e-3)

        # Radio: latest per source (time, flags, x, y, th, v, w).
        self._rx_t = [-math.inf] * n                   # receive time
        self._rx_ref = [0.0] * n                       # time the data stand for
        self._t_s = 0.0
        self._rx_f = [0] * n
        self._rx = [(0.0, 0.0, 0.0, 0.0, 0.0)] * n
        # Estimate of the leader's state and whether it is valid.
        self.est = None                                # (x, y, th, v, w) once initialised
        self.valid = False
        self.pinned = False
        self.gains = [self._gain0] * n                 # vs_ij per robot id
        self.gain_obstacle = self._gain0               # shared obstacle gain
        self._v_cmd = self._w_cmd = 0.0
        # Telemetry.
        self.error = (0.0, 0.0, 0.0)                   # (x_E, y_E, th_E)
        self.push = (0.0, 0.0)                         # - sum dV/dp_i, world frame, m
        self.degree = 0

    # ------------------------------------------------------------------------------ step
    def step(self, obs: Observation) -> Command:
        dt = obs.dt_s if obs.dt_s > 0.0 else 0.0
        t = obs.t_s
        self._t_s = t
        self._ingest(obs)
        pose = self._pose(obs)
        if self.is_leader:
            return self._lead(pose)
        if pose is None:
            self._v_cmd = self._w_cmd = 0.0
            return Command(0.0, 0.0, self._payload())
        x, y, th = pose
        lid = self._lid
        c, s = math.cos(th), math.sin(th)
        robots = []                                    # (id, world x, world y, range)
        seen_leader = None
        for nb in obs.neighbours:
            r, b = nb.range_m, nb.bearing_rad
            if not (r > 0.0 and math.isfinite(r) and math.isfinite(b)):
                continue
            bx, by = r * math.cos(b), r * math.sin(b)
            wx, wy = x + c * bx - s * by, y + s * bx + c * by
            try:
                j = operator.index(nb.id)
            except TypeError:
                j = -1
            robots.append((j, wx, wy, r))
            if j == lid and seen_leader is None:
                seen_leader = (wx, wy)
        self._observe(pose, robots, seen_leader, t, dt)
        if not self.valid:
            self._v_cmd = self._w_cmd = 0.0
            return Command(0.0, 0.0, self._payload())
        obstacles = obstacle_points(obs.proximity_m, obs.proximity_max_m, pose, self._body,  # = self._obstacles
                                    self._body + self._rob_tol, robots, self._cluster)
        v, w = self._control(pose, robots, obstacles, dt)
        self._v_cmd, self._w_cmd = v, w
        return Command(v_mps=v, omega_rad_s=w, radio=self._payload())

    _pose = staticmethod(own_pose)        # obs.pose as three finite floats, or None

    def _lead(self, pose) -> Command:
        ux, uy = self.path.reference(pose, self._v_lead, self._l)
        v, w = self._saturate(ux, uy / self._l)
        self._v_cmd, self._w_cmd = v, w
        if pose is not None:
            self.est = (pose[0], pose[1], pose[2], v, w)
            self.valid = True
        return Command(v_mps=v, omega_rad_s=w, radio=self._payload())

    # ------------------------------------------------------------------------------ radio
    def _ingest(self, obs: Observation) -> None:
        n = self.n_robots
        me = self.robot_id
        for src, data in radio_items(obs.radio, n, me):
            msg = decode_observer(data)
            if msg is None:
                continue
            flags, x, y, th, v, w, t_ms = msg
            if bool(flags & _F_LEADER) != (src == self._lid):
                continue
            # Time the data stand for: the sender's stamp if it is plausible (a common clock),
            # else one period before arrival; a follower's estimate is for one period later.
            dt = obs.dt_s if obs.dt_s > 0.0 else 0.0
            age = ((int(round(obs.t_s * MILLI)) - t_ms) & 0xFFFFFFFF) / MILLI
            if not (self._stamps and 0.0 <= age <= self._timeout):
                age = dt
            ref = obs.t_s - age + (0.0 if src == self._lid else dt)
            self._rx_t[src] = obs.t_s
            self._rx_ref[src] = ref
            self._rx_f[src] = flags
            self._rx[src] = (x, y, th, v, w)

    def _payload(self) -> bytes:
        flags = 0
        if self.is_leader:
            flags |= _F_LEADER
        if self.valid:
            flags |= _F_VALID
        if self.pinned:
            flags |= _F_PINNED
        x, y, th, v, w = self.est if self.est is not None else (0.0, 0.0, 0.0, 0.0, 0.0)
        x = x if abs(x) < 1e30 else 0.0
        y = y if abs(y) < 1e30 else 0.0
        return encode_observer(flags, x, y, wrap_angle(th), v, w, self._t_s)

    # ------------------------------------------------------------------------------ 2.
    _predict = staticmethod(unicycle_step)  # the estimate dt later (control.drive)

    def _observe(self, pose, robots, seen_leader, t: float, dt: float) -> None:
        lid = self._lid
        fresh = [t - self._rx_t[j] <= self._timeout for j in range(self.n_robots)]
        seen_ids = {j for j, *_ in robots}
        # Pinning b_i.
        if self._pinned_cfg is None:
            b = 1 if (lid in seen_ids and fresh[lid]) else 0
        else:
            b = 1 if (self._pinned_cfg and fresh[lid]) else 0
        self.pinned = bool(b)
        lead = None
        if b:
            # Sent one period before it arrived; older still if nothing came since.
            lead = self._predict(self._rx[lid], t - self._rx_ref[lid])
            if self._lead_rab and seen_leader is not None:
                lead = (seen_leader[0], seen_leader[1]) + lead[2:]
        # Neighbours with a fresh, valid estimate.
        nbrs = []
        for j in range(self.n_robots):
            if j == self.robot_id or j == lid or not fresh[j] or not (self._rx_f[j] & _F_VALID):
                continue
            if self._graph is not None:
                if j not in self._graph:
                    continue
            elif j not in seen_ids:
                continue
            age = t - self._rx_ref[j]
            nbrs.append(self._predict(self._rx[j], age) if age > 0.0 else self._rx[j])
        self.degree = len(nbrs)
        if self.est is None:
            self.est = (pose[0], pose[1], pose[2], 0.0, 0.0)
        if not (b or nbrs):
            if self.valid:                             # no input: dead-reckon the estimate
                self.est = self._predict(self.est, dt)
            return
        if not self.valid:
            if self._init_first:
                self.est = tuple(lead if lead is not None else nbrs[0])
            self.valid = True
        xh, yh, thh, vh, wh = self.est
        ex = ey = eth = ev = ew = 0.0
        for q in nbrs:
            ex += xh - q[0]
            ey += yh - q[1]
            eth += wrap_angle(thh - q[2])
            ev += vh - q[3]
            ew += wh - q[4]
        if lead is not None:
            ex += xh - lead[0]
            ey += yh - lead[1]
            eth += wrap_angle(thh - lead[2])
            ev += vh - lead[3]
            ew += wh - lead[4]
        deg = len(nbrs) + b
        scale = 1.0
        kmax = max(self._kp, self._kth, self._kv, self._kw)
        if dt > 0.0 and kmax * dt * deg > self._step_max:
            scale = self._step_max / (kmax * dt * deg)
        kp, kth = self._kp * scale, self._kth * scale
        kv, kw = self._kv * scale, self._kw * scale
        sw = self._sw
        nx = xh + dt * (vh * math.cos(thh) - kp * ex)
        ny = yh + dt * (vh * math.sin(thh) - kp * ey)
        nth = wrap_angle(thh + dt * (wh - kth * eth))
        nv = vh + dt * (-kv * ev - self._kvs * math.tanh(ev / sw))
        nw = wh + dt * (-kw * ew - self._kws * math.tanh(ew / sw))
        self.est = (nx, ny, nth, nv, nw)

    # ------------------------------------------------------------------------------ 3.
    def _obstacles(self, obs: Observation, pose, robots) -> list:
        """World points (x, y) of the obstacle objects of 3. (closest hit per beam cluster)."""
        return obstacle_points(obs.proximity_m, obs.proximity_max_m, pose, self._body,
                               self._body + self._rob_tol, robots, self._cluster)

    def _grad(self, px: float, py: float, qx: float, qy: float, r: float, big_r: float):
        """(g, dx, dy, Delta): g of 3., p_i - p_j and its length."""
        dx, dy = px - qx, py - qy
        d = math.hypot(dx, dy)
        return apf_coefficient(d, r, big_r), dx, dy, d

    # ------------------------------------------------------------------------------ 4., 5.
    def _control(self, pose, robots, obstacles, dt: float) -> tuple[float, float]:
        x, y, th = pose
        xh, yh, thh, vh, wh = self.est
        dx, dy = self.offsets[self.robot_id]
        if self._leader_frame:
            c, s = math.cos(thh), math.sin(thh)
            dx, dy = c * dx - s * dy, s * dx + c * dy
        tx, ty = xh + dx - x, yh + dy - y
        dist = math.hypot(tx, ty)
        if dist > self._track_max:                     # bounded pull: the APF can win (ours)
            tx *= self._track_max / dist
            ty *= self._track_max / dist
        terms = []                                     # (kind, id, g, px_i - px_j, py, Delta)
        for j, rx, ry, _ in robots:
            g, ddx, ddy, d = self._grad(x, y, rx, ry, self._rr, self._rR)
            if g:
                terms.append((0, j, g, ddx, ddy, d))
        for ox, oy in obstacles:
            g, ddx, ddy, d = self._grad(x, y, ox, oy, self._or, self._oR)
            if g:
                terms.append((1, -1, g, ddx, ddy, d))
        pushx = pushy = 0.0
        cap = self._gmax_grad
        for kind, j, g, ddx, ddy, d in terms:
            vs = self.gain_obstacle if kind else (self.gains[j] if 0 <= j < self.n_robots else self._gain0)
            gx, gy = vs * g * ddx, vs * g * ddy         # dV/dp_i
            mag = math.hypot(gx, gy)
            if mag > cap:
                gx *= cap / mag
                gy *= cap / mag
            pushx -= gx
            pushy -= gy
        ex_w, ey_w = tx + pushx, ty + pushy
        self.push = (pushx, pushy)
        if self._dyn and dt > 0.0:
            dobs = 0.0
            for kind, j, g, ddx, ddy, d in terms:
                # |g| [E . (p_j - p_i)] = |g| (-E . (p_i - p_j))
                rate = self._rate * abs(g) * (-(ex_w * ddx + ey_w * ddy))
                if kind:
                    dobs += rate
                elif 0 <= j < self.n_robots:
                    self.gains[j] = min(self._g_hi, max(self._g_lo, self.gains[j] + dt * rate))
            if dobs:
                self.gain_obstacle = min(self._g_hi, max(self._g_lo, self.gain_obstacle + dt * dobs))
        c, s = math.cos(th), math.sin(th)
        x_e = c * ex_w + s * ey_w
        y_e = -s * ex_w + c * ey_w
        th_e = wrap_angle(thh - th)
        self.error = (x_e, y_e, th_e)
        v = vh * math.cos(th_e) + self._k1 * x_e
        w = wh + self._k2 * th_e + vh * y_e * omega_factor(th_e, self._form)
        return self._saturate(v, w)

    def _saturate(self, v: float, w: float) -> tuple[float, float]:
        """Clip |v| to V_MAX, then scale both to the wheel limit keeping the curvature."""
        if abs(v) > self._v_max:
            f = self._v_max / abs(v)
            v, w = v * f, w * f
        return cap_twist(v, w, self._r_w, self._half_axle, self._w_wheel)

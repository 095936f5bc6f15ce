"""flores: seed 002's saturated formation law with unstable-focus collision avoidance.

Flores-Resendiz, Meza-Herrera, Aranda-Bricaire, "Formation control with collision avoidance for
first-order multi-agent systems: experimental results", IFAC 2019 (ALGORITHMS.md "Seed 002").
Tags: [SEED] from the seed text, [INF] ALGORITHMS.md's reconstruction, [OURS] our choice, with
the reason. Ids are 0-based: our robot k is the seed's R_{k+1}. docs/flores.md has the
measurements.

1. Controlled point [SEED eqs. 21-25]. The law acts on the point z_i = p_i + ell h_i,
   h_i = (cos theta_i, sin theta_i), ell = 0.15 m ahead of the wheel axle, whose velocity the
   decoupling matrix A(theta) = [[cos, -ell sin], [sin, ell cos]] makes a free input:

       [v; omega] = A^-1 u = [[cos th, sin th], [-sin th / ell, cos th / ell]] u,  z_dot = u

   i.e. in the body frame v = u_x, omega = u_y / ell. theta stays uncontrolled [SEED].

2. Formation term [SEED eqs. 4-5, 26], on the directed graph N_i (robot i listens to j in N_i):

       z_i* = (1 / |N_i|) sum_{j in N_i} (z_j + c_ji),     gamma_i = -mu phi((z_i - z_i*) / s)

   c_ji is R_i's desired position relative to R_j. phi is a componentwise saturation with
   |phi| <= 1 and x phi(x) > 0 [SEED Definition 1]; the seed does not name it: "tanh" [INF,
   default] or "sat" (clip to [-1, 1]). "Parametrised by unity gain" [SEED]: s = 1 m, so
   |gamma_k| <= mu per component and gamma ~ -(mu / s) (z - z*) near the formation.
   [OURS] a neighbour whose broadcast is older than radio_timeout_s is left out of the mean;
   with none left gamma = 0 (hold rather than chase a stale target).

3. Collision avoidance [SEED eqs. 6-10], over every robot j with delta_ij = 1:

       beta_i = -eps sum_j delta_ij [p_ij - q_ij; p_ij + q_ij],  (p_ij, q_ij) = z_j - z_i
              = eps sqrt(2) sum_j delta_ij R(pi/4) (z_i - z_j)

   an unstable focus around each too-close robot: away from it and counter-clockwise (the
   pair's relative position obeys r_dot = 2 eps sqrt(2) R(pi/4) r + bounded terms, seed eq. 12).
   (The brief wrote beta without the minus; with p_ij = x_j - x_i that would be an attracting
   focus, so the seed's sign is used.) The seed's theorem needs eps > 2 mu / d; __init__
   refuses a smaller eps unless enforce_epsilon_condition is False. u_i = gamma_i + beta_i.

   delta_ij [SEED eq. 9 + OURS]: 1 if |z_i - z_j| <= d + guard. The seed has guard = 0 and a
   continuous-time proof; at 10 Hz two robots close up to 2 sqrt(2) mu dt = 0.14 m between
   two looks, and the discontinuous field then chatters across the boundary inside it.
   guard_m = 0.1 m switches the field on about one period early (measured, seed four-robot
   run, ideal wheels, no governor or slew: min |z_i - z_j| 0.54 m without it, 0.62 m with it);
   the formation's own distances (0.866, 1.5 m) stay outside d + guard.

4. Where the positions come from [OURS]:
   * own pose: obs.pose (the seed's motion capture). Without it there is no world frame:
     gamma = 0, beta from range and bearing alone (centres), no broadcast.
   * formation neighbours (gamma): the radio. Every tick each robot broadcasts its measured
     pose, struct.pack("<Bfff", 0x46, x_m, y_m, theta_rad) (13 bytes, 0x46 = "F" tags the
     format); receivers keep the latest per source with its arrival time. The seed's N_i need
     not be within sensing range (the seed assumes R_i "can determine the position of a
     specific set of neighbours"), and z_j needs theta_j, which only the radio carries.
   * collision avoidance (beta): range and bearing first. The seed's agents "sense" the others
     inside d (its M_i); range and bearing has no radio delay or loss and is relative, so
     localisation noise in x, y does not enter and heading noise cancels (beta is rotated into
     the world by theta_i and back by A^-1: we compute it in the body frame). The other's
     point is z_j = p_j + ell h_j with h_j from its last broadcast heading (relative to ours);
     without a fresh heading z_j = p_j. Readings with id -1 count, as centres. A robot heard on
     the radio but not seen this tick is taken from its broadcast (repulsion_radio_fallback).

5. Drive (class ``Drive``, shared with ap-polygon) [OURS]: the seed's robots accept any twist
   at once; ours have wheel-speed and acceleration limits and bodies.
   * wheel cap: (v, omega) scaled down together so neither wheel exceeds wheel_speed_frac *
     max_wheel_speed_rad_s. Scaling (v, omega) scales z_dot = A (v, omega) by the same factor,
     so the point keeps its commanded direction. |beta| reaches eps sqrt(2) d = 2.3 m/s per
     close robot at the seed's values, three times what the wheels allow: near contacts the
     law runs saturated.
   * governor: toward every robot seen by range and bearing (centre distance r, bearing phi)
     the closing speed v cos(phi) must let the robot stop within governor_share of the gap
     g = r - 2 body - clearance after one period plus brake_lag_s (L), braking at
     a = brake_accel_mps2: w L + w^2 / (2 a) <= share g. Only v is capped (turning does not move
     the centre).
   * slew: wheel set-points move by at most wheel_accel_rad_s2 * dt a tick, both wheels by the
     same fraction; if the slewed speed still closes faster than the governor allows, the whole
     budget goes to braking. With hostsim's motors (25 rad/s^2) a command the wheels cannot
     follow would make the governor's braking curve a fiction.
   Measured (docs/flores.md, 50 random 4-robot starts with hostsim's motor response): the
   seed's law alone touched in 13 runs, without the governor 8, without the slew 1, with all
   of 5. none.
   governor = False and wheel_accel_rad_s2 = 0 leave the seed's law with only the wheel cap.

Default formation [SEED Fig. 5 vectors, decoded in ALGORITHMS.md; the text says "square" but
the vectors close into an equilateral triangle of side 1.5 m with R2 at its centroid]:
neighbours = [[2], [0, 2], [0, 3], [1]] (seed N1 = {3}, N2 = {1, 3}, N3 = {1, 4}, N4 = {2});
offsets, in units of formation_scale_m = 1.5 m, in the order of the neighbour lists:
c_31 = (1/2, -sqrt3/2); c_12 = (-1/2, 1/(2 sqrt3)), c_32 = (0, -1/sqrt3);
c_13 = (-1/2, sqrt3/2), c_43 = (1/2, sqrt3/2); c_24 = (-1/2, -1/(2 sqrt3)).
Relative to R3 (our 2) at the origin: R1 (0.75, -1.299), R4 (-0.75, -1.299), R2 (0, -0.866).
"""
from __future__ import annotations

import math
import operator
import struct

from ..app import App, Command, Geometry, Observation, radio_items, register
from ..params import NON_NEGATIVE, POSITIVE, UNIT, ParamError, ParamSpec, robot_defaults

_S3 = math.sqrt(3.0)
_F32_MAX = 3.0e38
_CHOICES = {"saturation": ("tanh", "sat")}

POSE_TAG = 0x46                            # "F"
_POSE = struct.Struct("<Bfff")             # tag, x_m, y_m, theta_rad: 13 bytes

SEED_NEIGHBOURS = [[2], [0, 2], [0, 3], [1]]
SEED_OFFSETS = [
    [[0.5, -_S3 / 2.0]],                                   # R1 <- R3: c_31
    [[-0.5, 1.0 / (2.0 * _S3)], [0.0, -1.0 / _S3]],        # R2 <- R1, R3: c_12, c_32
    [[-0.5, _S3 / 2.0], [0.5, _S3 / 2.0]],                 # R3 <- R1, R4: c_13, c_43
    [[-0.5, -1.0 / (2.0 * _S3)]],                          # R4 <- R2: c_24
]


def finite_pose(pose) -> tuple[float, float, float] | None:
    """(x, y, theta) as floats if ``pose`` is three finite numbers, else None."""
    try:
        x, y, th = pose
        x, y, th = float(x), float(y), float(th)
    except (TypeError, ValueError):
        return None
    if math.isfinite(x) and math.isfinite(y) and math.isfinite(th):
        return x, y, th
    return None


def encode_pose(x: float, y: float, theta: float) -> bytes | None:
    """The 13-byte pose broadcast, or None when a value does not fit a float32."""
    if max(abs(x), abs(y), abs(theta)) > _F32_MAX:
        return None
    return _POSE.pack(POSE_TAG, x, y, theta)


def decode_pose(payload) -> tuple[float, float, float] | None:
    """(x, y, theta) from a pose broadcast, or None when malformed."""
    if not isinstance(payload, (bytes, bytearray)) or len(payload) != _POSE.size:
        return None
    tag, x, y, th = _POSE.unpack(payload)
    if tag != POSE_TAG:
        return None
    return finite_pose((x, y, th))


class Drive:
    """Body twist -> feasible twist for a differential drive: wheel cap, closing-speed
    governor, wheel slew limit (flores docstring 5.). One instance per robot (it remembers the
    last wheel set-points). Standard library only."""

    def __init__(self, geometry: Geometry, wheel_speed_frac: float = 1.0,
                 governor: bool = True, clearance_m: float = 0.04, share: float = 0.5,
                 brake_accel_mps2: float = 1.5, brake_lag_s: float = 0.15,
                 wheel_accel_rad_s2: float = 25.0) -> None:
        self.r_w = geometry.wheel_radius_m
        self.half_axle = 0.5 * geometry.axle_m
        self.wheel_max = wheel_speed_frac * geometry.max_wheel_speed_rad_s
        self.governor = governor
        self.contact = 2.0 * geometry.body_radius_m + clearance_m
        self.clearance = clearance_m
        self.share = share
        self.brake = max(brake_accel_mps2, 1e-9)
        self.brake_lag = max(brake_lag_s, 0.0)
        self.wheel_acc = wheel_accel_rad_s2
        self.wl = self.wr = 0.0                       # last commanded wheel set-points, rad/s
        self.v_fwd = self.v_back = math.inf           # this tick's governor caps, m/s
        self.lag = 0.0
        self.saturated = self.governed = False

    def begin(self, dt: float) -> None:
        """Start a tick: clear the governor caps."""
        self.v_fwd = self.v_back = math.inf
        self.lag = (dt if dt > 0.0 else 0.0) + self.brake_lag

    def constrain(self, cos_dir: float, gap_m: float) -> None:
        """Something lies in body direction with cosine ``cos_dir`` (to the heading) at ``gap_m``
        (the distance the robot may still close in): cap the speed toward it."""
        if not self.governor or abs(cos_dir) < 1e-9:
            return
        if gap_m <= 0.0:
            cap = 0.0
        else:
            a = self.brake
            lag = self.lag
            cap = a * (math.sqrt(lag * lag + 2.0 * self.share * gap_m / a) - lag) / abs(cos_dir)
        if cos_dir > 0.0:
            if cap < self.v_fwd:
                self.v_fwd = cap
        elif cap < self.v_back:
            self.v_back = cap

    def constrain_robot(self, range_m: float, cos_dir: float) -> None:
        """A robot body at centre distance range_m: gap = range - 2 body - clearance."""
        self.constrain(cos_dir, range_m - self.contact)

    def finish(self, v: float, w: float, dt: float) -> tuple[float, float]:
        """The twist (v m/s, w rad/s) to command: capped, governed, slewed."""
        r, h = self.r_w, self.half_axle
        top = max(abs(v - h * w), abs(v + h * w)) / r
        self.saturated = top > self.wheel_max
        if self.saturated:
            k = self.wheel_max / top
            v *= k
            w *= k
        self.governed = v > self.v_fwd or -v > self.v_back
        v = self._govern(v)
        if self.wheel_acc > 0.0:
            wl, wr = self._slew(v, w, dt)
            vs = 0.5 * r * (wl + wr)
            cap = self._govern(vs)
            if abs(cap) < abs(vs) - 1e-9:
                # The slew kept more speed toward something than the governor allows: spend
                # the whole budget on braking, hold the old turn rate.
                wl, wr = self._slew(cap, r * (self.wr - self.wl) / (2.0 * h), dt)
        else:
            wl, wr = (v - h * w) / r, (v + h * w) / r
        self.wl, self.wr = wl, wr
        return 0.5 * r * (wl + wr), r * (wr - wl) / (2.0 * h)

    def _govern(self, v: float) -> float:
        if v > self.v_fwd:
            return self.v_fwd
        if -v > self.v_back:
            return -self.v_back
        return v

    def _slew(self, v: float, w: float, dt: float) -> tuple[float, float]:
        """Wheel set-points for (v, w), moved from the last ones by at most wheel_acc * dt,
        both wheels by the same fraction (the body keeps the commanded curvature)."""
        wl = (v - self.half_axle * w) / self.r_w
        wr = (v + self.half_axle * w) / self.r_w
        dl, dr = wl - self.wl, wr - self.wr
        step = max(abs(dl), abs(dr))
        lim = self.wheel_acc * (dt if dt > 0.0 else 0.0)
        if step > lim:
            f = lim / step
            wl, wr = self.wl + f * dl, self.wr + f * dr
        return wl, wr


def drive_from_params(p: dict, geometry: Geometry) -> Drive:
    """A ``Drive`` configured from the drive parameters both apps share."""
    return Drive(geometry, float(p["wheel_speed_frac"]), bool(p["governor"]),
                 float(p["clearance_m"]), float(p["governor_share"]),
                 float(p["brake_accel_mps2"]), float(p["brake_lag_s"]),
                 float(p["wheel_accel_rad_s2"]))


DRIVE_ROBOT_PARAMS = {"wheel_accel_rad_s2": "max_wheel_accel_rad_s2"}   # the robot's own: App.ROBOT_PARAMS


DRIVE_RANGES = {"wheel_speed_frac": NON_NEGATIVE, "governor_share": UNIT}   # the drive's own rules

DRIVE_DEFAULTS: dict = {
    "wheel_speed_frac": 1.0,          # 1, wheel speed limit / geometry's maximum
    "governor": True,                 # cap the closing speed toward robots (5.)
    "clearance_m": 0.04,              # m, rim-to-rim gap the governor keeps
    "governor_share": 0.5,            # 1, fraction of a gap this robot may use up
    "brake_accel_mps2": 1.5,          # m/s^2, braking the governor assumes (hostsim's
                                      # wheels: 25 rad/s^2 * 0.06 m)
    "brake_lag_s": 0.15,              # s, added to the period before braking counts (motor
                                      # lag 0.05 s and margin; rf-polygon's value)
    "wheel_accel_rad_s2": 25.0,       # rad/s^2, slew limit of the wheel set-points (default:
                                      # the robot's Geometry.max_wheel_accel_rad_s2); 0: off
}


@register
class Flores(App):
    """Seed 002 saturated formation control with unstable-focus repulsion (module docstring)."""
    name = "flores"
    ROBOT_PARAMS = DRIVE_ROBOT_PARAMS                # the wheels' limit comes from the robot's Geometry

    DEFAULTS: dict = {
        # --- formation (2.) -------------------------------------------------------------
        "mu_mps": 0.5,                    # m/s, mu: bound of each component of gamma [SEED]
        "saturation": "tanh",             # phi: "tanh" [INF] | "sat" (clip)
        "saturation_scale_m": 1.0,        # m, s of phi((z - z*) / s): unity gain [SEED]
        "formation_scale_m": 1.5,         # m, the seed's ell of the formation vectors [SEED]
        "neighbours": SEED_NEIGHBOURS,    # N_i per robot, 0-based ids [SEED Fig. 5]
        "offsets": SEED_OFFSETS,          # c_ji per N_i entry, in formation_scale_m [SEED]
        # --- collision avoidance (3.) ---------------------------------------------------
        "d_m": 0.65,                      # m, d: minimum allowed distance [SEED]
        "epsilon_per_s": 2.5,             # 1/s, eps of the focus field [SEED]
        "enforce_epsilon_condition": True,  # refuse eps <= 2 mu / d [SEED Theorem 4]
        "guard_m": 0.1,                   # m, the field switches on at d + guard [OURS]
        "repulsion_radio_fallback": True,   # robots not seen by range and bearing: radio
        # --- unicycle (1.) --------------------------------------------------------------
        "ell_m": 0.15,                    # m, off-axis distance of the controlled point [SEED]
        # --- radio (4.) -----------------------------------------------------------------
        "radio_timeout_s": 1.0,           # s, broadcasts older than this are forgotten
        # --- drive (5., ours) -----------------------------------------------------------
        **DRIVE_DEFAULTS,
    }
    PARAMS = ParamSpec(name, DEFAULTS, choices=_CHOICES, ranges={
        "saturation_scale_m": POSITIVE, "formation_scale_m": POSITIVE, "d_m": POSITIVE,
        "ell_m": POSITIVE, **DRIVE_RANGES})

    @classmethod
    def check_params(cls, p: dict, n_robots: int) -> None:
        """Seed 002 Theorem 4 (eps > 2 mu / d, unless waived) and the graph: one neighbour list
        and one offset list per robot, of equal lengths, of other robots' ids and [x, y] offsets."""
        eps_min = 2.0 * p["mu_mps"] / p["d_m"]
        if p["enforce_epsilon_condition"] and not p["epsilon_per_s"] > eps_min:
            raise ParamError("flores", "epsilon_per_s",
                             f"epsilon_per_s = {p['epsilon_per_s']} violates eps > 2 mu / d = "
                             f"{eps_min:.4g} (seed 002 Theorem 4); set "
                             "enforce_epsilon_condition = False to run it anyway",
                             f"a number > {eps_min:.4g}")
        nbrs, offs, n = p["neighbours"], p["offsets"], n_robots
        if len(nbrs) != n or len(offs) != n:
            raise ParamError("flores", "neighbours",
                             f"neighbours and offsets need one entry per robot ({n}), "
                             f"got {len(nbrs)} and {len(offs)}", f"{n} lists")
        for i, (mine, my_off) in enumerate(zip(nbrs, offs)):
            if not isinstance(mine, list) or not isinstance(my_off, list) or len(mine) != len(my_off):
                raise ParamError("flores", "offsets", f"robot {i}: neighbours {mine!r} and offsets "
                                 f"{my_off!r} must be lists of the same length")
            seen = []
            for j, c in zip(mine, my_off):
                if not (isinstance(c, list) and len(c) == 2 and all(isinstance(x, (int, float)) for x in c)):
                    raise ParamError("flores", "offsets", f"robot {i}: bad offset {c!r}, expected [x, y]")
                if not (isinstance(j, int) and 0 <= j < n) or j == i or j in seen:
                    raise ParamError("flores", "neighbours", f"robot {i}: bad neighbour id {j!r}",
                                     f"other robots' ids 0..{n - 1}, each once")
                seen.append(j)

    def __init__(self, robot_id, n_robots, params, geometry, rng) -> None:
        super().__init__(robot_id, n_robots, params, geometry, rng)
        p = robot_defaults(self.validate_params(params, n_robots), params, geometry, self.ROBOT_PARAMS)
        self.cfg = p
        n = n_robots
        if n < 1 or not 0 <= robot_id < n:
            raise ValueError(f"flores: robot id {robot_id} outside 0..{n - 1}")
        self._mu = float(p["mu_mps"])
        self._tanh = p["saturation"] == "tanh"
        self._s = float(p["saturation_scale_m"])
        self._d = float(p["d_m"])
        self._eps = float(p["epsilon_per_s"])
        self._ell = float(p["ell_m"])
        guard = float(p["guard_m"])
        self.epsilon_min = 2.0 * self._mu / self._d       # seed Theorem 4: eps > 2 mu / d
        self._d_on2 = (self._d + guard) ** 2
        self._fallback = bool(p["repulsion_radio_fallback"])
        self._timeout = float(p["radio_timeout_s"])
        self.drive = drive_from_params(p, geometry)

        scale = float(p["formation_scale_m"])        # the graph is checked (check_params)
        self._nbrs: list[int] = list(p["neighbours"][robot_id])
        self._offs: list[tuple[float, float]] = [(scale * float(c[0]), scale * float(c[1]))
                                                 for c in p["offsets"][robot_id]]

        # Latest broadcast per source: pose and arrival time.
        self._rx_x = [0.0] * n
        self._rx_y = [0.0] * n
        self._rx_th = [0.0] * n
        self._rx_t = [-math.inf] * n
        self._seen = [-1] * n                          # tick stamp: first reading of an id wins
        self._tick = 0
        # Telemetry of the last step (world frame; the law does not read it).
        self.gamma = (0.0, 0.0)
        self.beta = (0.0, 0.0)
        self.z_star: tuple[float, float] | None = None
        self.n_close = 0

    # ------------------------------------------------------------------------------------
    def phi(self, x: float) -> float:
        """The componentwise saturation of 2. applied to x / s, |phi| <= 1."""
        x /= self._s
        if self._tanh:
            return math.tanh(x)
        return 1.0 if x > 1.0 else (-1.0 if x < -1.0 else x)

    def focus(self, rx: float, ry: float) -> tuple[float, float]:
        """One term of beta for r = z_i - z_j (any frame: the field is rotation-equivariant):
        eps [r_x - r_y, r_x + r_y] = eps sqrt2 R(pi/4) r if |r| <= d + guard, else (0, 0)."""
        if rx * rx + ry * ry > self._d_on2:
            return 0.0, 0.0
        return self._eps * (rx - ry), self._eps * (rx + ry)

    def step(self, obs: Observation) -> Command:
        self._tick += 1
        tick = self._tick
        self._ingest_radio(obs)
        pose = finite_pose(getattr(obs, "pose", None))
        fresh = obs.t_s - self._timeout
        rx_t, rx_x, rx_y, rx_th = self._rx_t, self._rx_x, self._rx_y, self._rx_th
        ell = self._ell
        dt = obs.dt_s if obs.dt_s > 0.0 else 0.0
        drive = self.drive
        drive.begin(dt)

        # --- formation term (2.), world frame ----------------------------------------------
        gx = gy = 0.0
        self.z_star = None
        th, c, s = 0.0, 1.0, 0.0
        if pose is not None:
            x, y, th = pose
            c, s = math.cos(th), math.sin(th)
            ax = ay = 0.0
            m = 0
            for j, (cx, cy) in zip(self._nbrs, self._offs):
                if rx_t[j] < fresh:
                    continue
                ax += rx_x[j] + ell * math.cos(rx_th[j]) + cx
                ay += rx_y[j] + ell * math.sin(rx_th[j]) + cy
                m += 1
            if m:
                ax /= m
                ay /= m
                self.z_star = (ax, ay)
                gx = -self._mu * self.phi(x + ell * c - ax)
                gy = -self._mu * self.phi(y + ell * s - ay)

        # --- collision avoidance (3.), body frame: own centre at 0, own point (ell, 0) ------
        bx = by = 0.0
        close = 0
        seen = self._seen
        n = self.n_robots
        for nb in obs.neighbours:
            r, ph = nb.range_m, nb.bearing_rad
            if not (r >= 0.0 and math.isfinite(r) and math.isfinite(ph)):
                continue
            cph = math.cos(ph)
            drive.constrain_robot(r, cph)
            px, py = r * cph, r * math.sin(ph)                   # p_j - p_i
            try:
                j = operator.index(nb.id)
            except TypeError:
                j = -1
            if 0 <= j < n:
                if seen[j] == tick:
                    continue
                seen[j] = tick
                if pose is not None and rx_t[j] >= fresh:
                    rel = rx_th[j] - th
                    px += ell * math.cos(rel)
                    py += ell * math.sin(rel)
            fx, fy = self.focus(ell - px, -py)
            if fx or fy:
                close += 1
                bx += fx
                by += fy
        if self._fallback and pose is not None:
            x, y, _ = pose
            for j in range(n):
                if j == self.robot_id or seen[j] == tick or rx_t[j] < fresh:
                    continue
                wx = rx_x[j] + ell * math.cos(rx_th[j]) - x     # z_j - p_i, world
                wy = rx_y[j] + ell * math.sin(rx_th[j]) - y
                fx, fy = self.focus(ell - (c * wx + s * wy), s * wx - c * wy)
                if fx or fy:
                    close += 1
                    bx += fx
                    by += fy

        # --- u = gamma + beta (body frame), off-axis inverse (1.), drive (5.) --------------
        ux = c * gx + s * gy + bx
        uy = -s * gx + c * gy + by
        v, w = drive.finish(ux, uy / ell, dt)

        self.gamma = (gx, gy)
        self.beta = (c * bx - s * by, s * bx + c * by)
        self.n_close = close
        payload = encode_pose(*pose) if pose is not None else None
        return Command(v_mps=v, omega_rad_s=w, radio=payload)

    def _ingest_radio(self, obs: Observation) -> None:
        """Keep the latest well-formed pose broadcast per source; ignore anything else."""
        n = self.n_robots
        me = self.robot_id
        for src, payload in radio_items(obs.radio, n, me):
            p = decode_pose(payload)
            if p is None:
                continue
            self._rx_x[src], self._rx_y[src], self._rx_th[src] = p
            self._rx_t[src] = obs.t_s

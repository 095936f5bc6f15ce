"""flores: seed 002's saturated formation control with unstable-focus collision avoidance.

Each robot steers an off-axis point toward the consensus of its graph neighbours' broadcast
points plus their offsets, saturated, and away from close robots with a rotating repulsion
field. The law, its equations (numbered as the comments cite them) and the choices behind
it: docs/flores.md.
"""
from __future__ import annotations

import math
import operator

from ..app import App, Command, Observation, radio_items, register
from ..control.drive import DRIVE_DEFAULTS, DRIVE_RANGES, DRIVE_ROBOT_PARAMS, drive_from_params
from ..control.radio import decode_pose, encode_pose, finite_pose
from ..params import POSITIVE, ParamError, ParamSpec

_S3 = math.sqrt(3.0)
_CHOICES = {"saturation": ("tanh", "sat")}

SEED_NEIGHBOURS = [[2], [0, 2], [0, 3], [1]]
SEED_OFFSETS = [
    [[0.5, -_S3 / 2.0]],                                   # R1 <- R3: c_31
    [[-0.5, 1.0 / (2.0 * _S3)], [0.0, -1.0 / _S3]],        # R2 <- R1, R3: c_12, c_32
    [[-0.5, _S3 / 2.0], [0.5, _S3 / 2.0]],                 # R3 <- R1, R4: c_13, c_43
    [[-0.5, -1.0 / (2.0 * _S3)]],                          # R4 <- R2: c_24
]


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
        p = self.configure(params)
        n = n_robots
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

"""rf-polygon: seed 000's Robot Frame (RF) algorithm as a differential-drive controller.

The robot forms the regular n-gon of seed 000 (``firmware_py.formation``) from range r_ij and
bearing phi_ij to its neighbours (in its own frame: 0 ahead, +pi/2 left) with their ids, a
proximity ring and a small radio broadcast. All vectors are in the robot's own frame,
e_ij = (cos phi_ij, sin phi_ij); the robot itself is the origin. Tags: [SEED] from the seed
text (ALGORITHMS.md "Seed 000"), [OURS] our choice, with the reason, [INF] inferred where the
seed's text is lost.

1. Edge tension [SEED eqs. 25-29, 56] over the formation graph (i±1 "adjacent", length d;
   i±2 "diagonal", length 2 d cos(pi/n)):

       E_ij = k (r_ij - d_ij)^2,        w_ij = 2 k (r_ij - d_ij) / r_ij
       u_adj = sum_{j adjacent} w_ij r_ij e_ij = sum 2 k (r_ij - d_ij) e_ij;  u_diag likewise

   (w r e is the pair of sums inside eq. 56's atan2: the negative gradient of the robot's edge
   energy with respect to its position; w > 0 attracts, w < 0 repels.)

2. False-formation links [SEED eq. 38, Table 1; the lost constants are OURS]: each pair NOT in
   the graph (only n >= 6 has such pairs) is a repulsive-only link while r_ij < d_a:

       E^a_ij = k_a (r_ij - d_a)^2,     u_tmp = sum_{r_ij < d_a} 2 k_a (r_ij - d_a) e_ij

   d_a = a / b adapts each tick from the total energy E_tot learned over the radio (6.):

       if some unconnected pair has r_ij < d_a and E_tot did not decrease:
           b += beta * dt;  c += dt
           if c > c_max:  b = 1;  c = 0;  a += a_step;  if a > a_max:  a = a_0
       d_a = max(a / b, d_floor)

   The seed counts iterations; we count seconds (beta per s, c_max in s) so the behaviour does
   not depend on the control rate. "Did not decrease" [OURS]: E_tot fell by less than
   avoid_min_decay_per_s * E_tot * dt this tick (a quadratic energy creeps, it never stops
   exactly). a_0 = 0.35 n d [OURS within the seed's "arbitrarily large, a function of n and
   d"]: about 1.1 times the polygon's diameter (n d / pi for large n), so at the start every
   unconnected pair repels; ALGORITHMS.md's reading a_0 = n d works as well but blows the swarm
   far apart first (measured, 100 random 8-robot starts: median convergence 23.6 s, not 9.7 s).
   d_floor [OURS]: ALGORITHMS.md's [SIM] (fixed links at 2 d cos(pi/8) + 0.2 d gave 20/20 true
   octagons) shows that links whose length lies between the diagonal and the shortest
   unconnected distance of the true polygon, d_3 = d sin(3 pi/n) / sin(pi/n) (i±3), leave the
   true polygon alone but keep pushing folded pairs apart, so d_a never shrinks below
   d_floor = d_diag + avoid_floor_frac * (d_3 - d_diag). Without it the adaptation can shrink
   d_a under a false formation's short pairs and make it an equilibrium again (measured, links
   alone, 100 random 8-robot starts, 120 s: 100 true octagons with the floor, some only after
   reset cycles, up to 91 s; 92 without it).

3. Chirality vote [OURS, part of the avoidance]. The temporary links cannot undo false
   formations in which the ring 0, 1, ..., n-1 crosses itself (a figure eight for n = 8;
   for n = 4 and 5, where the graph is complete and there are no unconnected pairs, the
   quadratic tension has a stable crossed minimum, e.g. four robots on a 0.79 d x 1.12 d
   rectangle in the order 0, 1, 3, 2). In the true polygon every robot turns the same way:
   with a = p_{i-1} and b = p_{i+1},

       turn_i = (b x a) / (|a| |b|) = +-sin(2 pi / n)   (+ for counter-clockwise)

   sigma_i = sign(turn_i) (0 when |turn_i| < chirality_min_frac * sin(2 pi / n) or when i-1 or
   i+1 is not seen) is broadcast; the majority M of the last broadcasts (ties: the lowest id
   that votes) is the swarm's chirality. A robot with sigma_i = -M is pulled to its mirror
   image q across the line through i-1 and i+1 (which keeps both adjacent lengths):

       u_chi = 2 k_c (q - 0),   q = 2 F,  F = foot of the perpendicular from 0 to line(a, b)

   Because the vote is a majority, a true polygon wound either way is left alone (the metric
   and the seed accept mirror images). The two mechanisms are complementary (measured, 100
   random 8-robot starts, no kick: vote alone 39, links alone 100 but up to 91 s, both 100
   within 18 s; the
   vote cannot see the "double cover", robots i and i+4 sharing the corners of a square, which
   turns consistently; the links cannot untwist a figure eight).

4. Obstacles [SEED eqs. 39-40, 58; R and k_o OURS]: beam k of K points at alpha_k = 2 pi k / K
   and reads rho_k, the distance from the body rim (proximity_max_m: no hit). A hit closer than
   R = obstacle_range_m repels:

       E_io = k_o (rho_k - R)^2,        u_obs = sum_{rho_k < R} 2 k_o (rho_k - R) e(alpha_k)

   R = 0.36 m from the rim is the seed's "three times the robot radius" (0.54 m from the
   centre of our 0.18 m body). [OURS] a hit point lying on a visible neighbour's body (within
   proximity_robot_tol_m) is that robot, not an obstacle: robots are handled by 1.-3. and 5.,
   and would otherwise switch their neighbours' diagonals off at every close pass.

   Input switching [SEED Table 2] (target: 9.; off unless target = True, the seed's move = 1):

       mode        adjacent  diagonal  links, vote  obstacle  target
       free           on        on         on          off      on
       obstacle       on        off        on          on       off   (an obstacle beam < R)
       collision      off       off        off         on       off   (a beam < obstacle_collision_m)

   (Links and vote follow the adjacent column [OURS]: they only sort robots among themselves.)

5. Robot safety [OURS]; the seed's robots are points and pass through each other, ours have
   0.18 m bodies. Always on, for every visible robot, in the graph or not:
   * repulsion inside safety_m (centre to centre): u_saf = sum 2 k_s (r - safety_m) e_ij;
   * jam resolution ("keep right"): inside safety_m the part a > 0 of u that drives toward
     robot j is removed in proportion lam = (safety_m - r) / (safety_m - r_c), r_c =
     2 body + clearance_m, and keep_right * lam * a is added to the right of e_j, so the two
     robots of a head-on pair sidestep and pass each other instead of deadlocking (a side
     effect, visible only without the avoidance: two robots the formation wants on the same
     spot, as in the double cover of 3., orbit each other);
   * speed governor: toward anything it moves to, the robot's closing speed w must let it
     stop within governor_share of the gap (r - r_c to a robot, rho - clearance_m to an
     obstacle hit) after one control period plus brake_lag_s (L), braking at
     a = wheel_accel_rad_s2 * wheel radius: w L + w^2 / (2 a) <= share * gap. With share 1/2
     two robots driving at each other each stop within their half;
   * wheel slew limit: the wheel set-points move by at most wheel_accel_rad_s2 * dt per tick,
     both wheels by the same fraction (so the body follows the commanded twist: a motor that
     clips only one wheel's acceleration turns a spin on the spot into a sideways drift).
     When the slewed speed still closes in faster than the governor allows, the whole budget
     goes to braking and the turn rate is held.
   Measured with hostsim's wheel motors (50 ms lag, 25 rad/s^2), 300 random 8-robot starts:
   closest approach 0.387 m (bodies touch at 0.36 m); without the slew limit and with a
   governor that assumed instant braking, 20 of 100 starts touched.

6. Radio [OURS format]: every tick the robot broadcasts struct.pack("<fb", E_local, sigma_i)
   (5 bytes; struct.pack("<f", E_local), 4 bytes, when the avoidance is off), with E_local the
   energy of its graph edges and active temporary links. Receivers keep the latest value per
   source with its receive time, forget values older than radio_timeout_s and use
   E_tot = (E_local + sum_j E_local_j) / 2 (each edge is seen from both ends). 4-byte payloads
   carry no vote. Payloads of another length, with a non-finite or negative energy or a vote
   outside {-1, 0, 1}, or from an id outside 0..n-1 or from itself, are ignored.

7. Stall kick [OURS, fallback, part of the avoidance]: if E_tot has not fallen by
   kick_progress_frac within kick_stall_s while it is above the energy of an RMS edge error of
   kick_error_frac * d and no obstacle is in view, the robot drives a random arc (v, omega
   drawn from self.rng) for kick_s. Everyone learns the same E_tot, so the swarm shakes
   together. With 2. and 3. it is rarely needed (2 kicks in 300 random 8-robot starts).

8. Heading and speed (differential drive) [SEED eq. 56, 57 + OURS]:

       u = sum of the active terms;   dtheta = atan2(u_y, u_x)                      ("vector")

   The seed (eq. 61) adds the *angles* of the robot and the obstacle terms; two terms pointing
   90 deg left then make 180 deg. By default we add the vectors (the gradient of the summed
   energy, as the seed's own AP law eq. 41 does); heading_mode = "angle_sum" keeps eq. 61:
   dtheta = atan2(u - u_obs) + atan2(u_obs). The seed turns instantly; a differential drive
   turns at a finite rate, and may drive backwards:

       s = +1 forward, or -1 when allow_reverse and the goal is behind (hysteresis
           reverse_hysteresis_rad around +-90 deg)
       e = wrap(dtheta) (s = +1)  or  wrap(dtheta - pi) (s = -1)
       omega = clip(turn_gain * e, +-omega_max) * min(1, |u| / turn_full_norm_m)
       v = s * min(v_max, g |u| max(cos e, 0))                                 ("gradient")
       v = s * min(g_E E_active, v_max) * max(cos e, 0)           ("energy", seed eq. 57/60)

   Default "gradient" [OURS]: v = g u . heading makes each robot descend its own gradient,
   dE/dt = -g sum_i (u_i . h_i)^2 <= 0, with an exponential tail; the seed's speed
   s = min(sum E, s_max) is quadratic in the error, so its tail is algebraic (the seed stops
   at an energy cut-off). g is bounded by the 10 Hz loop: g dt lambda_max < 2 with
   lambda_max ~ 8..11 k for this graph (measured: g = 3 limit-cycles); 1.5 leaves margin. The
   soft modes of the i±1, i±2 graph (Hessian eigenvalue 0.30 k for n = 8, 0.020 k for
   n = 12, 0.003 k for n = 16) set the tail time 1 / (g lambda_min): large polygons converge
   slowly in shape whatever the law. The turn scale-down below turn_full_norm_m stops the
   robot spinning on the noise of a vanishing u; u = 0 gives v = omega = 0.
   v_max = v_max_frac * geometry.max_speed_mps; then the governor and the slew limit of 5.
   (the runtime also saturates the wheels).

9. Target input [SEED eqs. 59-61, Table 2; E_t INF; the rest OURS], off by default
   (target = False: the seed's move = 0, every other behaviour bit-identical). The target is
   goal beacon 0: the first entry of obs.goals, (r_it, phi_it) in the robot's frame (hostsim
   lists the beacons in range by beacon index); none, or a malformed first entry, means no
   target this tick (a later beacon is not used instead). Only range and bearing: no positions.
   The seed (eq. 59) turns toward the target, Delta theta_tgt = phi_it, adds 0.5 move
   Delta theta_tgt to the heading (eq. 61) and 0.5 move E_t to the speed (eq. 60); its E_t
   (v_target in its code) is lost. [INF] E_t is the quadratic energy of the distance to go,
   saturated so a far target does not swamp the formation (the seed caps the sum at s_max):

       rho = clip(r_ref - r_0, 0, target_ramp_m),     E_t = k_t rho^2
       u_tgt = 0.5 move 2 k_t rho e_t = k_t rho e_t   (only in mode "free", Table 2)

   added to the robot terms before the keep-right of 5. ("vector"; "angle_sum" adds the seed's
   0.5 phi_t to the angle sum instead); the energy law adds 0.5 E_t to E_active. Choices:
   * e_t, target_heading [OURS default "centroid"]: the unit vector from the centroid of this
     robot and the robots it sees to the target (same direction for everybody who sees the
     whole swarm); "own" is the seed's e(phi_it). With "own" every robot aims at the same
     point, so the pulls converge and squeeze the polygon along its soft modes (measured in
     tests/rf_harness.py with motors, beacon ~8 m away, shape error from 2 s after forming:
     "own" 10 starts median 0.057, up to 0.15; "centroid" 20 starts median 0.000, at most
     0.041). The centroid falls back to phi_it when it is (nearly) on the target.
   * r_ref, target_ref [OURS default "front"]: the smallest range to the target of this robot
     and the robots it sees, r_0 = target_stop_m (0.6 m, centre to target): every robot gets
     the same pull and the formation stops, in shape, with its nearest robot r_0 from the
     target instead of running over it. "own" is the seed's per-robot r_it with r_0 =
     circumradius(n, d) + target_standoff_margin_m: the formation ends around the target,
     which it crosses on the way in (measured: a robot within 0.05 m of the beacon, final
     centroid 0.5 m from it, shape error up to 0.16 while moving, 10 starts).
   * Speed: the gradient law uses target_speed_gain_per_s (0.75) instead of speed_gain_per_s
     while the target term is on: a diff drive corrects sideways errors of a moving polygon by
     steering, a loop whose natural frequency grows with sqrt(g) and which limit-cycles with
     g = 1.5 and hostsim's 50 ms motor lag (measured: shape error up to 0.12 while moving,
     robots spinning at omega_max; 0.75 with k_t = 0.3 gives at most 0.041). Cruise speed
     target_speed_gain * k_t * target_ramp_m = 0.225 m/s (half of v_max). The stall kick,
     the d_a adaptation and the radio energy do not include E_t.
"""
from __future__ import annotations

import math
import operator
import struct

from .. import formation
from ..app import App, Command, Observation, radio_items, register, reverse_gear, wrap_angle
from ..params import ANY, NON_NEGATIVE, POSITIVE, UNIT, ParamSpec, between

_TWO_PI = 2.0 * math.pi
_PACK_E = struct.Struct("<f")      # energy only, 4 bytes
_PACK_EV = struct.Struct("<fb")    # energy and chirality vote, 5 bytes
_F32_MAX = 3.0e38                  # struct.pack("<f") raises OverflowError above float32 max
_TINY = 1e-12

_KIND_NONE, _KIND_ADJ, _KIND_DIAG = formation.KIND_NONE, formation.KIND_ADJ, formation.KIND_DIAG
MODE_FREE, MODE_OBSTACLE, MODE_COLLISION = "free", "obstacle", "collision"
_CHOICES = {"heading_mode": ("vector", "angle_sum"), "speed_law": ("gradient", "energy"),
            "target_ref": ("front", "own"), "target_heading": ("own", "centroid")}


@register
class RfPolygon(App):
    """Seed 000 Robot Frame formation control of a regular n-gon (see the module docstring)."""
    name = "rf-polygon"

    DEFAULTS: dict = {
        # --- formation (1.) ---------------------------------------------------------------
        "edge_m": 1.0,                  # m, adjacent edge length d (seed: 50 cells)
        "tension_k": 1.0,               # 1/m^2 (energy per m^2), k of E = k (r - d)^2; seed
                                        # k = 500 in cells: only k * speed_gain matters here
        # --- heading and speed (8.) -------------------------------------------------------
        "heading_mode": "vector",       # "vector" (ours: sum of vectors) | "angle_sum" (seed eq. 61)
        "speed_law": "gradient",        # "gradient" (ours: v = g |u| cos e) |
                                        # "energy" (seed eq. 57/60: v = min(g_E E, v_max) cos e)
        "speed_gain_per_s": 1.5,        # 1/s, g of the gradient law (u in m when k = 1)
        "energy_speed_gain": 2.0,       # 1/(m s), g_E of the energy law
        "v_max_frac": 0.6,              # 1, speed limit / geometry.max_speed_mps (the seed's
                                        # s_max; headroom for the wheels to turn)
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
        "governor_share": 0.5,          # 1, fraction of a gap this robot may use up (the other
                                        # robot has the other half)
        "wheel_accel_rad_s2": 25.0,     # rad/s^2, slew limit of the wheel set-points this app
                                        # commands; the governor brakes at this * wheel radius
        "brake_lag_s": 0.15,            # s, added to the control period before braking counts: the
                                        # motor lag (0.05) and margin for turning toward the gap
        # --- obstacles (4., seed eqs. 39-40, Table 2) ---------------------------------------
        "obstacle_range_m": 0.36,       # m from the rim, R (seed: 3 robot radii from the centre)
        "obstacle_collision_m": 0.10,   # m from the rim, Table 2 "collision" below this
        "obstacle_k": 5.0,              # 1/m^2, k_o (ours; the seed uses k, but its robots are
                                        # points and its obstacle term had its own angle)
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
        "target_ramp_m": 1.0,           # m, rho = clip(r_ref - r_0, 0, this): constant pull
                                        # k_t * this beyond r_0 + this [OURS]
        "target_speed_gain_per_s": 0.75,  # 1/s, g of the gradient law while the target is on
                                        # [OURS: 1.5 limit-cycles when moving, with motor lag]
        "target_heading": "centroid",   # pull direction: "centroid" = from the centroid of this
                                        # robot and those it sees [OURS] | "own" = phi_it [SEED]
        "target_ref": "front",          # r_ref: "front" = the smallest range to the target of
                                        # this robot and those it sees [OURS] | "own" = r_it [SEED]
        "target_stop_m": 0.6,           # m, r_0 of "front": the nearest robot centre stops this
                                        # far from the target [OURS]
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
        p = self.validate_params(params, n_robots)
        self.cfg = p                                   # merged parameters (read only)
        n = n_robots
        d = float(p["edge_m"])
        if n < 1 or not 0 <= robot_id < n:
            raise ValueError(f"rf-polygon: robot id {robot_id} outside 0..{n - 1}")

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

        # 2. temporary links and the seed's d_a adaptation.
        avoidance = bool(p["avoidance"])
        self._links = avoidance and n >= 6
        self._k_a = float(p["avoid_k"])
        self.avoid = formation.ActivationDistance(p, n, d)   # d_a and its adaptation

        # 3. chirality vote.
        self._chir = avoidance and bool(p["chirality"]) and n >= 4
        self._k_c = float(p["chirality_k"])
        self._chir_min = float(p["chirality_min_frac"]) * math.sin(_TWO_PI / n) if n >= 4 else 0.0
        self.sigma = 0                                 # this robot's vote, as last broadcast

        # 6. radio: latest energy and vote per source, and when they arrived.
        self._rx_e = [0.0] * n
        self._rx_s = [0] * n
        self._rx_t = [-math.inf] * n
        self._send_vote = self._chir

        # 7. stall kick.
        self._kick_on = avoidance and bool(p["stall_kick"]) and n >= 3
        self._kick_stall = float(p["kick_stall_s"])
        self._kick_frac = float(p["kick_progress_frac"])
        err = float(p["kick_error_frac"]) * d
        self._kick_e_min = self._k * len(formation.polygon_edges(n)) * err * err
        self._kick_len = float(p["kick_s"])
        self._kick_w = float(p["kick_omega_frac"]) * self._w_max
        self._e_ref = -1.0                             # E_tot at the last progress (< 0: none)
        self._t_ref = 0.0
        self._kick_until = -math.inf
        self._kick_v = 0.0
        self._kick_omega = 0.0
        self.kicks = 0                                 # kicks so far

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

    # ------------------------------------------------------------------------------------
    def step(self, obs: Observation) -> Command:
        self._tick += 1
        tick = self._tick
        t_s = obs.t_s
        dt = obs.dt_s if obs.dt_s > 0.0 else 0.0
        self._ingest_radio(obs)
        nbs = obs.neighbours
        prox = obs.proximity_m
        self._reserve(len(nbs), len(prox))
        nb_x = self._nb_x
        nb_y = self._nb_y
        gv_c = self._gv_c
        gv_gap = self._gv_gap

        # --- robots: tension (1.), temporary links (2.), safety repulsion (5.) -------------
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
        pv_x = pv_y = nx_x = nx_y = 0.0
        have_pv = have_nx = inside = False
        valid = 0
        cos, sin, isfinite, index = math.cos, math.sin, math.isfinite, operator.index
        for nb in nbs:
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
            if not 0 <= j < n or seen[j] == tick:
                continue
            seen[j] = tick
            if j == prev_id:
                pv_x, pv_y, have_pv = r * cx, r * cy, True
            if j == next_id:
                nx_x, nx_y, have_nx = r * cx, r * cy, True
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

        # --- obstacles (4.) ------------------------------------------------------------------
        obs_x, obs_y, e_obs, rho_min, n_gv = self._obstacles(obs, valid)

        # --- input switching (Table 2) -------------------------------------------------------
        if rho_min == math.inf:
            mode = MODE_FREE
            rx = adj_x + diag_x + tmp_x
            ry = adj_y + diag_y + tmp_y
            e_act = e_adj + e_diag + e_tmp
        elif rho_min >= self._collide:
            mode = MODE_OBSTACLE
            rx = adj_x + tmp_x
            ry = adj_y + tmp_y
            e_act = e_adj + e_tmp + e_obs
        else:
            mode = MODE_COLLISION
            rx = ry = 0.0
            e_act = e_obs

        # --- target input (9.): on only when no obstacle is detected (Table 2) ----------------
        tgt_x = tgt_y = 0.0
        tgt_phi = 0.0
        tgt_on = False
        if self._target and mode == MODE_FREE:
            goal = self._goal0(obs)
            if goal is not None:
                r_ref = goal[0]
                tgt_phi = goal[1]
                if self._t_front or self._t_centroid:
                    gx = r_ref * math.cos(tgt_phi)     # the target in this robot's frame
                    gy = r_ref * math.sin(tgt_phi)
                    if self._t_front:                  # the nearest robot's range to the target
                        for q in range(valid):
                            rq = math.hypot(nb_x[q] - gx, nb_y[q] - gy)
                            if rq < r_ref:
                                r_ref = rq
                    if self._t_centroid and valid:     # bearing of the target from the centroid
                        cx = cy = 0.0
                        for q in range(valid):
                            cx += nb_x[q]
                            cy += nb_y[q]
                        cx /= valid + 1
                        cy /= valid + 1
                        if math.hypot(gx - cx, gy - cy) > _TINY:
                            tgt_phi = math.atan2(gy - cy, gx - cx)
                rho = r_ref - self._t_r0
                if rho > 0.0:
                    if rho > self._t_ramp:
                        rho = self._t_ramp
                    pull = self._k_t * rho             # 0.5 move |grad E_t| = 0.5 * 2 k_t rho
                    tgt_x = pull * math.cos(tgt_phi)
                    tgt_y = pull * math.sin(tgt_phi)
                    e_act += 0.5 * self._k_t * rho * rho   # 0.5 move E_t (seed eq. 60)
                    tgt_on = True
                    if not self._angle_sum:            # one vector with the robot terms
                        rx += tgt_x
                        ry += tgt_y

        # --- chirality vote (3.) ---------------------------------------------------------------
        sigma = 0
        if self._chir:
            if have_pv and have_nx:
                den = math.hypot(pv_x, pv_y) * math.hypot(nx_x, nx_y)
                turn = (nx_x * pv_y - nx_y * pv_x) / den
                if turn > self._chir_min:
                    sigma = 1
                elif turn < -self._chir_min:
                    sigma = -1
            self.majority = major = self._vote(t_s)
            if mode != MODE_COLLISION and sigma != 0 and major != 0 and sigma != major:
                ex = nx_x - pv_x
                ey = nx_y - pv_y
                ee = ex * ex + ey * ey
                if ee > _TINY:                         # F: foot of the perpendicular from 0
                    t = -(pv_x * ex + pv_y * ey) / ee
                    rx += 4.0 * self._k_c * (pv_x + t * ex)    # 2 k_c (q - 0), q = 2 F
                    ry += 4.0 * self._k_c * (pv_y + t * ey)

        # --- safety: keep right, repulsion (5.) ------------------------------------------------
        if valid:
            rx, ry = self._keep_right_of(rx, ry, valid)
        rx += saf_x
        ry += saf_y
        ux = rx + obs_x
        uy = ry + obs_y
        if tgt_on and self._angle_sum:
            ux += tgt_x
            uy += tgt_y

        # --- energies, the seed's d_a adaptation (2.), stall kick (7.) -------------------------
        e_local = e_adj + e_diag + e_tmp
        e_tot = self._total_energy(t_s, e_local)
        self.avoid.update(e_tot, inside, dt, adapt=links)
        if self._kick_on and self._stalled(t_s, e_tot, mode):
            self._start_kick(t_s)

        # --- heading and speed (8.) ---------------------------------------------------------------
        v = w = 0.0
        norm = math.hypot(ux, uy)
        if t_s < self._kick_until:
            v = self._kick_v
            w = self._kick_omega
        elif norm > _TINY:
            if self._angle_sum:
                dth = wrap_angle((math.atan2(ry, rx) if (rx or ry) else 0.0)
                            + (math.atan2(obs_y, obs_x) if (obs_x or obs_y) else 0.0)
                            + (0.5 * tgt_phi if tgt_on else 0.0))   # seed eq. 61
            else:
                dth = math.atan2(uy, ux)
            if self._reverse:
                self._dir, err = reverse_gear(self._dir, dth, self._rev_thr)
            else:
                self._dir, err = 1, dth
            w = min(self._w_max, max(-self._w_max, self._k_turn * err))
            if norm < self._u_turn:
                w *= norm / self._u_turn
            align = math.cos(err)
            if align > 0.0:
                if self._energy_law:
                    speed = min(self._g_e * e_act, self._v_max) * align
                else:
                    speed = min((self._g_t if tgt_on else self._g) * norm * align, self._v_max)
                v = self._dir * speed
        if v != 0.0 and n_gv:
            v = self._govern(v, n_gv, dt)
        wl, wr = self._slew(v, w, dt)
        v = 0.5 * self._r_w * (wl + wr)
        if v != 0.0 and n_gv:
            cap = self._govern(v, n_gv, dt)
            if abs(cap) < abs(v) - 1e-9:
                # Still closing in faster than the braking curve allows (the slew kept the
                # old speed): spend the whole slew budget on braking, keep the old turn rate.
                w_old = self._r_w * (self._wr - self._wl) / (2.0 * self._half_axle)
                wl, wr = self._slew(cap, w_old, dt)
        self._wl = wl
        self._wr = wr
        v = 0.5 * self._r_w * (wl + wr)
        w = self._r_w * (wr - wl) / (2.0 * self._half_axle)

        self.mode = mode
        self.u = (ux, uy)
        self.target_active = tgt_on
        self.u_target = (tgt_x, tgt_y)
        self.e_local = e_local
        self.e_total = e_tot
        self.sigma = sigma
        e_send = e_local if e_local < _F32_MAX else _F32_MAX
        payload = _PACK_EV.pack(e_send, sigma) if self._send_vote else _PACK_E.pack(e_send)
        return Command(v_mps=v, omega_rad_s=w, radio=payload)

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
            self._beam_c = [math.cos(_TWO_PI * i / kb) for i in range(kb)]
            self._beam_s = [math.sin(_TWO_PI * i / kb) for i in range(kb)]

    def _obstacles(self, obs: Observation, valid: int) -> tuple[float, float, float, float, int]:
        """Obstacle term of 4.: (u_obs x, u_obs y, E_obs, closest obstacle rim distance or inf,
        number of governor constraints). Appends obstacle hits to the governor buffers after
        the ``valid`` robot entries."""
        prox = obs.proximity_m
        n_gv = valid
        ox = oy = e_obs = 0.0
        rho_min = math.inf
        if not prox:
            return ox, oy, e_obs, rho_min, n_gv
        lim = self._R
        pmax = obs.proximity_max_m
        if 0.0 < pmax < lim:
            lim = pmax
        bc = self._beam_c
        bs = self._beam_s
        body = self._body
        reach2 = self._rob_reach * self._rob_reach
        nb_x = self._nb_x
        nb_y = self._nb_y
        k_o = self._k_o
        R = self._R
        for b, rho in enumerate(prox):
            if not rho < lim:                          # no hit (also rejects NaN)
                continue
            if rho < 0.0:
                rho = 0.0
            if self._ignore_robots and valid:
                hx = (body + rho) * bc[b]
                hy = (body + rho) * bs[b]
                robot = False
                for q in range(valid):
                    dx = hx - nb_x[q]
                    dy = hy - nb_y[q]
                    if dx * dx + dy * dy < reach2:
                        robot = True
                        break
                if robot:
                    continue
            err = rho - R
            ox += 2.0 * k_o * err * bc[b]
            oy += 2.0 * k_o * err * bs[b]
            e_obs += k_o * err * err
            if rho < rho_min:
                rho_min = rho
            self._gv_c[n_gv] = bc[b]
            self._gv_gap[n_gv] = rho - self._clear
            n_gv += 1
        return ox, oy, e_obs, rho_min, n_gv

    @staticmethod
    def _goal0(obs: Observation) -> tuple[float, float] | None:
        """Goal beacon 0, the first entry of obs.goals, as (range m, bearing rad); None when
        there is none or it is malformed (a later beacon is not used instead)."""
        goals = obs.goals
        if not goals:
            return None
        try:
            r = float(goals[0][0])
            a = float(goals[0][1])
        except (TypeError, ValueError, IndexError):
            return None
        if not (r >= 0.0 and math.isfinite(r) and math.isfinite(a)):
            return None
        return r, a

    def _keep_right_of(self, ux: float, uy: float, count: int) -> tuple[float, float]:
        """Jam resolution of 5.: inside safety_m, turn the approach part of u sideways."""
        safety = self._safety
        span = safety - self._contact
        bias = self._keep_right
        nb_x = self._nb_x
        nb_y = self._nb_y
        for q in range(count):
            x = nb_x[q]
            y = nb_y[q]
            r = math.hypot(x, y)
            if r >= safety:
                continue
            lam = (safety - r) / span if span > 0.0 else 1.0
            if lam > 1.0:
                lam = 1.0
            cx = x / r
            cy = y / r
            a = ux * cx + uy * cy
            if a > 0.0:                                # remove lam * a along e_j, add it to the right
                la = lam * a
                ux += la * (bias * cy - cx)
                uy -= la * (bias * cx + cy)
        return ux, uy

    def _govern(self, v: float, count: int, dt: float) -> float:
        """Speed governor of 5.: the closing speed w toward any gap must allow a stop within
        governor_share of it, after driving one period plus the motor lag L at w:
        w L + w^2 / (2 a) <= share * gap, i.e. w <= a (sqrt(L^2 + 2 share gap / a) - L)."""
        sgn = 1.0 if v > 0.0 else -1.0
        lim = abs(v)
        cs = self._gv_c
        gaps = self._gv_gap
        share = self._share
        a = self._brake
        lag = dt + self._brake_lag
        for q in range(count):
            c = cs[q] * sgn                            # closing speed per unit |v|
            if c > 1e-9:
                gap = gaps[q]
                if gap > 0.0:
                    w_ok = a * (math.sqrt(lag * lag + 2.0 * share * gap / a) - lag)
                    allowed = w_ok / c
                else:
                    allowed = 0.0
                if allowed < lim:
                    lim = allowed
        return sgn * lim

    def _slew(self, v: float, w: float, dt: float) -> tuple[float, float]:
        """Wheel set-points (left, right) rad/s for the twist (v, w): saturated at the top
        wheel speed keeping the curvature, then moved from the last ones by at most
        wheel_accel_rad_s2 * dt, both wheels by the same fraction, so the body follows the
        commanded twist instead of leaking translation when a motor's acceleration limit
        clips one wheel (e.g. when spinning on the spot). Does not store them."""
        r = self._r_w
        wl = (v - self._half_axle * w) / r
        wr = (v + self._half_axle * w) / r
        top = max(abs(wl), abs(wr))
        if top > self._w_wheel_max:
            wl *= self._w_wheel_max / top
            wr *= self._w_wheel_max / top
        dl = wl - self._wl
        dr = wr - self._wr
        step = max(abs(dl), abs(dr))
        lim = self._wheel_acc * dt
        if step > lim and dt > 0.0:
            f = lim / step
            wl = self._wl + f * dl
            wr = self._wr + f * dr
        return wl, wr

    def _ingest_radio(self, obs: Observation) -> None:
        """Store the latest (energy, vote) per source; ignore anything malformed (6.)."""
        n = self.n_robots
        me = self.robot_id
        for src, payload in radio_items(obs.radio, n, me):
            if len(payload) == 5:
                val, sig = _PACK_EV.unpack(payload)
                if sig not in (-1, 0, 1):
                    continue
            elif len(payload) == 4:
                val = _PACK_E.unpack(payload)[0]
                sig = 0
            else:
                continue
            if not (val >= 0.0 and math.isfinite(val)):
                continue
            self._rx_e[src] = val
            self._rx_s[src] = sig
            self._rx_t[src] = obs.t_s

    def _total_energy(self, t_s: float, e_local: float) -> float:
        """E_tot = (own E_local + fresh received E_local) / 2."""
        total = e_local
        cutoff = t_s - self._timeout
        rx_t = self._rx_t
        rx_e = self._rx_e
        for j in range(self.n_robots):
            if rx_t[j] >= cutoff:
                total += rx_e[j]
        return 0.5 * total

    def _vote(self, t_s: float) -> int:
        """Majority of this robot's last broadcast vote and the fresh received votes; a tie
        goes to the vote of the lowest id that has one; 0 if nobody votes."""
        cutoff = t_s - self._timeout
        me = self.robot_id
        rx_s = self._rx_s
        rx_t = self._rx_t
        total = 0
        first = 0
        for j in range(self.n_robots):
            sj = self.sigma if j == me else (rx_s[j] if rx_t[j] >= cutoff else 0)
            if sj:
                total += sj
                if not first:
                    first = sj
        return 1 if total > 0 else (-1 if total < 0 else first)

    def _stalled(self, t_s: float, e_tot: float, mode: str) -> bool:
        """True when a kick should start (7.)."""
        if t_s < self._kick_until:
            return False
        ref = self._e_ref
        if ref < 0.0 or e_tot > ref or e_tot < (1.0 - self._kick_frac) * ref:
            self._e_ref = e_tot                        # progress (or a rise): restart the window
            self._t_ref = t_s
            return False
        if t_s - self._t_ref >= self._kick_stall and e_tot > self._kick_e_min and mode == MODE_FREE:
            self._e_ref = -1.0                         # the window restarts after the kick
            return True
        return False

    def _start_kick(self, t_s: float) -> None:
        rng = self.rng
        sign = 1.0 if rng.random() < 0.5 else -1.0
        self._kick_v = sign * self._v_max * (0.5 + 0.5 * rng.random())
        self._kick_omega = (2.0 * rng.random() - 1.0) * self._kick_w
        self._kick_until = t_s + self._kick_len
        self.kicks += 1

"""Paths and formation slots: pure pursuit of a waypoint polyline by a robot's off-axis point,
and the default wedge of slots behind a leader (metres, world frame unless said)."""
from __future__ import annotations

import math

_TINY = 1e-9


def wedge_slots(n: int, side_m: float) -> list[tuple[float, float]]:
    """Default slots (ahead, left) in m: robot 0 the leader at the apex, robot k in row
    (k + 1) // 2, left for odd k, right for even k; n = 3 is the equilateral triangle."""
    out = [(0.0, 0.0)]
    for k in range(1, n):
        row = (k + 1) // 2
        side = 1.0 if k % 2 else -1.0
        out.append((-row * side_m * math.cos(math.pi / 6.0), side * row * side_m * 0.5))
    return out


class WaypointPath:
    """Pure pursuit of a polyline by a robot's off-axis point P = p + l h (7.): the carrot is
    lookahead_m ahead of the centre's projection on the current segment (the next one becomes
    current when the projection passes the end or the robot is nearer to it); P moves toward it at
    the given speed. Without ``loop`` the speed falls to 1/s times the path left and the robot
    stops for good once P is within stop_radius_m of the last waypoint (``arrived``)."""

    def __init__(self, waypoints, loop: bool, lookahead_m: float, stop_radius_m: float) -> None:
        self.wps = [(float(w[0]), float(w[1])) for w in waypoints]
        self.loop = bool(loop) and len(self.wps) >= 2
        self.look = max(float(lookahead_m), 1e-3)
        self.stop_r = float(stop_radius_m)
        self.seg = 0
        self.arrived = False

    def reference(self, pose, speed: float, l: float) -> tuple[float, float]:
        """Body-frame velocity (u_x, u_y) of P; (0, 0) without a valid pose or waypoints."""
        if pose is None or not self.wps or self.arrived:
            return 0.0, 0.0
        try:
            x, y, th = float(pose[0]), float(pose[1]), float(pose[2])
        except (TypeError, ValueError, IndexError):
            return 0.0, 0.0
        if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(th)):
            return 0.0, 0.0
        cx, cy, remaining = self.carrot(x, y)
        dx = cx - (x + l * math.cos(th))
        dy = cy - (y + l * math.sin(th))
        d = math.hypot(dx, dy)
        if not self.loop:
            if remaining < self.look and d < self.stop_r:
                self.arrived = True
                return 0.0, 0.0
            speed = min(speed, remaining, d)
        if d < _TINY:
            return 0.0, 0.0
        c, s = math.cos(th), math.sin(th)
        return speed * (c * dx + s * dy) / d, speed * (-s * dx + c * dy) / d

    def carrot(self, x: float, y: float) -> tuple[float, float, float]:
        """The carrot (x, y) and the path length left from the projection (inf with loop)."""
        wps = self.wps
        m = len(wps)
        if m == 1:
            return wps[0][0], wps[0][1], math.hypot(wps[0][0] - x, wps[0][1] - y)
        nseg = m if self.loop else m - 1

        def proj(k):
            ax, ay = wps[k % m]
            bx, by = wps[(k + 1) % m]
            ex, ey = bx - ax, by - ay
            ee = ex * ex + ey * ey
            t = ((x - ax) * ex + (y - ay) * ey) / ee if ee > _TINY else 1.0
            return ax, ay, ex, ey, t

        def dist(k):
            ax, ay, ex, ey, t = proj(k)
            t = min(max(t, 0.0), 1.0)
            return math.hypot(ax + t * ex - x, ay + t * ey - y)

        for _ in range(nseg):                          # advance past finished segments
            if not self.loop and self.seg >= nseg - 1:
                break
            # Done when the projection passed its end, or when the robot is nearer to the next
            # segment (it cut the corner, the projection never reaches the end).
            if proj(self.seg)[4] < 1.0 and dist(self.seg + 1) >= dist(self.seg):
                break
            self.seg = (self.seg + 1) % m if self.loop else self.seg + 1
        ax, ay, ex, ey, t = proj(self.seg)
        t = min(max(t, 0.0), 1.0)
        cx, cy = ax + t * ex, ay + t * ey
        left = self.look
        k = self.seg
        walked = rest = 0.0
        while True:
            nx, ny = wps[(k + 1) % m]
            dseg = math.hypot(nx - cx, ny - cy)
            if dseg >= left:
                f = left / dseg if dseg > _TINY else 0.0
                cx, cy = cx + (nx - cx) * f, cy + (ny - cy) * f
                walked += left
                rest = dseg - left
                break
            left -= dseg
            walked += dseg
            cx, cy = nx, ny
            k += 1
            rest = 0.0
            if (not self.loop and k >= nseg) or k - self.seg >= nseg:
                break
        if self.loop:
            return cx, cy, math.inf
        remaining = walked + rest
        for q in range(k + 2, m):
            remaining += math.hypot(wps[q][0] - wps[q - 1][0], wps[q][1] - wps[q - 1][1])
        return cx, cy, remaining

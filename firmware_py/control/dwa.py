"""Dynamic-window helpers: where a robot driving a circular arc first touches a point, and the
safety margin and free path of one candidate twist among points near it (the robot at the
origin of its own frame, x ahead; metres, m/s, rad/s)."""
from __future__ import annotations

import math

from .angles import HALF_PI as _HALF_PI, TWO_PI as _TWO_PI

_INF = math.inf
_TINY = 1e-9


def arc_contact(v: float, w: float, qx: float, qy: float, rc: float) -> float:
    """Arc length the centre of a robot at the origin heading +x travels on the twist (v, w)
    until it comes within rc of the point q: inf if never, 0 if it already is and is closing
    in. Pure rotation (v = 0) never hits (the body is round)."""
    if abs(v) < 1e-6:
        return math.inf
    if v < 0.0:                       # reversing = driving forward in the mirror x -> -x
        v, w, qx = -v, -w, -qx
    if w < 0.0:                       # right turn = left turn in the mirror y -> -y
        w, qy = -w, -qy
    inside = qx * qx + qy * qy < rc * rc
    if w < 1e-4 * v:                  # straight
        if inside:
            return 0.0 if qx > 0.0 else math.inf
        if abs(qy) < rc and qx > 0.0:
            return qx - math.sqrt(rc * rc - qy * qy)
        return math.inf
    r = v / w                         # centre of the turn at (0, r)
    dx, dy = qx, qy - r
    dd = math.hypot(dx, dy)
    delta = math.atan2(dy, dx) + 0.5 * math.pi      # travel angle of the closest approach
    if delta < 0.0:
        delta += _TWO_PI
    elif delta >= _TWO_PI:
        delta -= _TWO_PI
    if inside:
        return 0.0 if math.sin(delta) > 0.0 else math.inf
    if abs(dd - r) >= rc or dd <= 0.0:
        return math.inf
    c = (r * r + dd * dd - rc * rc) / (2.0 * r * dd)
    beta = math.acos(max(-1.0, min(1.0, c)))
    return r * max(delta - beta, 0.0)


def margin_and_free(v: float, w: float, near: list, s_stop: float, soft: float,
                     fb_margin: float) -> tuple[float, float]:
    """The DWA's per-candidate loop over the points near: margin = min_q arc_contact(v, w, q, rc)
    - s_stop and free = min over obstacle points of arc_contact(v, w, q, rc + soft) (updated
    while free > 0), both from inf, with arc_contact inlined: its mirror steps and turn radius
    once per twist, the turn geometry of a point once for both radii (the same value when soft
    is 0). The loop stops once the candidate can neither be admissible (margin < 0) nor the
    fallback (margin <= fb_margin): the caller then skips it, as with the whole loop."""
    margin = _INF
    free = _INF
    if abs(v) < 1e-6:                 # arc_contact is inf for every point: margin and free stay inf
        return margin, free
    neg_x = v < 0.0                   # reversing = driving forward in the mirror x -> -x
    if neg_x:
        v, w = -v, -w
    neg_y = w < 0.0                   # right turn = left turn in the mirror y -> -y
    if neg_y:
        w = -w
    straight = w < 1e-4 * v
    if not straight:
        r = v / w                     # centre of the turn at (0, r)
        rr = r * r
        r2 = 2.0 * r
    sqrt, hypot, atan2, acos, sin = math.sqrt, math.hypot, math.atan2, math.acos, math.sin
    for qx, qy, rc, obstacle in near:
        if neg_x:
            qx = -qx
        if neg_y:
            qy = -qy
        q2 = qx * qx + qy * qy
        rc_f = rc + soft if obstacle and free > 0.0 else None    # the second radius, if wanted
        if straight:
            if q2 < rc * rc:
                s_c = 0.0 if qx > 0.0 else _INF
            elif abs(qy) < rc and qx > 0.0:
                s_c = qx - sqrt(rc * rc - qy * qy)
            else:
                s_c = _INF
            if rc_f is not None and rc_f != rc:
                if q2 < rc_f * rc_f:
                    s_f = 0.0 if qx > 0.0 else _INF
                elif abs(qy) < rc_f and qx > 0.0:
                    s_f = qx - sqrt(rc_f * rc_f - qy * qy)
                else:
                    s_f = _INF
            else:
                s_f = s_c
        else:
            dy = qy - r
            dd = hypot(qx, dy)
            delta = atan2(dy, qx) + _HALF_PI               # travel angle of the closest approach
            if delta < 0.0:
                delta += _TWO_PI
            elif delta >= _TWO_PI:
                delta -= _TWO_PI
            if q2 < rc * rc:
                s_c = 0.0 if sin(delta) > 0.0 else _INF
            elif abs(dd - r) >= rc or dd <= 0.0:
                s_c = _INF
            else:
                c = (rr + dd * dd - rc * rc) / (r2 * dd)
                s_c = r * max(delta - acos(max(-1.0, min(1.0, c))), 0.0)
            if rc_f is not None and rc_f != rc:
                if q2 < rc_f * rc_f:
                    s_f = 0.0 if sin(delta) > 0.0 else _INF
                elif abs(dd - r) >= rc_f or dd <= 0.0:
                    s_f = _INF
                else:
                    c = (rr + dd * dd - rc_f * rc_f) / (r2 * dd)
                    s_f = r * max(delta - acos(max(-1.0, min(1.0, c))), 0.0)
            else:
                s_f = s_c
        d = s_c - s_stop
        if d < margin:
            margin = d
        if rc_f is not None and s_f < free:
            free = s_f
        if margin < 0.0 and margin <= fb_margin:
            break                     # dead: the rest can only lower the margin
    return margin, free

"""Other apps' fast paths against the code they replace (the method as it was on main at
de534a1, verbatim, as a subclass): the same results and state on random input."""
from __future__ import annotations

import math
import random

from hypothesis import given, settings, strategies as st

from firmware_py.app import Geometry
from firmware_py.apps.lft import Lft, arc_contact


def outcome(fn, *args):
    """repr of the result, or the exception's type: without allow_reverse, a state in which every
    candidate reverses leaves no fallback and _commit(None) raises TypeError, in both."""
    try:
        return repr(fn(*args))
    except Exception as exc:  # noqa: BLE001
        return type(exc)


class RefLft(Lft):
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
            margin = math.inf
            free = math.inf
            for qx, qy, rc, obstacle in near:
                s_c = arc_contact(v, w, qx, qy, rc)
                if s_c - s_stop < margin:
                    margin = s_c - s_stop
                if obstacle and free > 0.0:
                    s_f = arc_contact(v, w, qx, qy, rc + soft)
                    if s_f < free:
                        free = s_f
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


point = st.tuples(st.floats(-2.5, 2.5), st.floats(-2.5, 2.5), st.sampled_from([0.21, 0.39, 0.4]), st.booleans())


@settings(max_examples=300, deadline=None)
@given(st.lists(point, max_size=14), st.floats(-0.6, 0.8), st.floats(-2.5, 2.5),
       st.tuples(st.floats(-12.0, 12.0), st.floats(-12.0, 12.0)), st.sampled_from([0.1, 0.0]),
       st.sampled_from([{}, {"dwa_soft_margin_m": 0.2}, {"allow_reverse": False}, {"dwa_grid": 3},
                        {"dwa_brake_mps2": 0.2, "dwa_free_path_m": 0.3}]))
def test_lft_dwa_choice_equals_the_reference(pts, v_ref, w_ref, wheels, dt, params):
    geo = Geometry()
    fast = Lft(1, 3, dict(params), geo, random.Random(0))
    ref = RefLft(1, 3, dict(params), geo, random.Random(0))
    for app in (fast, ref):
        app._wl, app._wr = wheels
    got = outcome(fast._choose, v_ref, w_ref, list(pts), dt)
    want = outcome(ref._choose, v_ref, w_ref, list(pts), dt)
    assert got == want
    assert (fast._wl, fast._wr, fast.dwa_active, fast.dwa_admissible) == \
        (ref._wl, ref._wr, ref.dwa_active, ref.dwa_admissible)


close_point = st.tuples(st.floats(-0.7, 0.7), st.floats(-0.7, 0.7), st.sampled_from([0.21, 0.39]), st.booleans())


@settings(max_examples=300, deadline=None)
@given(st.lists(close_point, min_size=1, max_size=8), st.floats(-0.6, 0.8), st.floats(-2.5, 2.5),
       st.tuples(st.floats(-12.0, 12.0), st.floats(-12.0, 12.0)))
def test_lft_dwa_fallback_equals_the_reference(pts, v_ref, w_ref, wheels):
    """Crowded: often no candidate is admissible and the fallback (largest margin) is driven."""
    geo = Geometry()
    fast = Lft(1, 3, {}, geo, random.Random(0))
    ref = RefLft(1, 3, {}, geo, random.Random(0))
    for app in (fast, ref):
        app._wl, app._wr = wheels
    assert outcome(fast._choose, v_ref, w_ref, list(pts), 0.1) == outcome(ref._choose, v_ref, w_ref, list(pts), 0.1)
    assert fast.dwa_admissible == ref.dwa_admissible

"""The second pass of the fish-school fast paths against what they replace, on random inputs:
control.lattice.unification (the cone first, then the group search only over the robots that
can still be in UA) against the rule written on outside_group, as it was."""
from __future__ import annotations

import math
import random

from hypothesis import given, settings, strategies as st

from firmware_py.control.angles import TWO_PI, wrap_angle
from firmware_py.control.lattice import dist, outside_group, second, sweep_from, unification
from firmware_py.control.sensing import Pt


def ref_unification(pts, g, gr, half, sweep, margin):
    """control.lattice.unification before this pass (verbatim)."""
    du, others = outside_group(pts, g, gr, half)
    if not others:
        return None
    if not du:
        return others[0], second(others[0], pts)
    if g is None:
        ref = du[0]
    else:
        ref = min(du, key=lambda p: (abs(wrap_angle(p.a - g)), p.r, p.a))
    cw, rn = sweep_from(du, ref, -1.0, sweep)
    ccw, ln = sweep_from(du, ref, 1.0, sweep)
    span = cw + ccw
    if span >= TWO_PI - sweep:
        return None
    lo = rn.a - margin
    width = span + 2.0 * margin
    ua = [p for p in others if math.fmod(p.a - lo + 4.0 * math.pi, TWO_PI) > width]
    if not ua:
        return None
    s1 = ua[0]
    s2 = rn if dist(s1, rn) + rn.r <= dist(s1, ln) + ln.r else ln
    return s1, s2


def school(rng: random.Random, n: int, spread: float) -> list[tuple[float, float]]:
    """(range, bearing) of n robots in a few lattice-like clusters around the robot."""
    out = []
    centres = [(rng.uniform(-spread, spread), rng.uniform(-spread, spread)) for _ in range(rng.randint(1, 4))]
    centres[0] = (0.0, 0.0)
    for _ in range(n):
        cx, cy = rng.choice(centres)
        x = cx + 0.6 * rng.randint(-4, 4) + rng.gauss(0.0, 0.05)
        y = cy + 0.52 * rng.randint(-4, 4) + rng.gauss(0.0, 0.05)
        r = math.hypot(x, y)
        if r > 1e-3:
            out.append((r, math.atan2(y, x)))
    return sorted(out)


def as_pts(readings):
    return [Pt(r, a) for r, a in readings]


@settings(max_examples=400, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(0, 90), st.sampled_from([0.5, 2.0, 4.0, 40.0]),
       st.one_of(st.none(), st.floats(-4.0, 4.0)), st.sampled_from([0.72, 0.9, 0.05, 5.0]),
       st.sampled_from([math.pi / 2, 0.5, 3.2]), st.sampled_from([math.radians(75.0), 0.3, 2.0]),
       st.sampled_from([math.radians(20.0), 0.0, 1.0]))
def test_unification_equals_the_rule_on_outside_group(seed, n, spread, g, gr, half, sweep, margin):
    readings = school(random.Random(seed), n, spread)
    a, b = as_pts(readings), as_pts(readings)
    got = unification(a, g, gr, half, sweep, margin)
    want = ref_unification(b, g, gr, half, sweep, margin)
    if want is None:
        assert got is None
    else:
        ia = {id(p): k for k, p in enumerate(a)}
        ib = {id(p): k for k, p in enumerate(b)}
        assert got is not None
        assert [None if p is None else ia[id(p)] for p in got] == \
               [None if p is None else ib[id(p)] for p in want]


def test_unification_on_exact_links():
    """Links exactly at the range (the sure_bounds band): both decide with the ``**`` form."""
    for k in range(200):
        rng = random.Random(k)
        readings = [(0.3, 0.0)] + [(0.3 + 0.72 * j, rng.choice([0.0, 1e-17, -1e-17])) for j in range(1, 6)]
        readings += [(2.0, math.pi / 2), (2.5, -math.pi / 2)]
        readings.sort()
        for g in (None, 0.0, math.pi):
            want = ref_unification(as_pts(readings), g, 0.72, math.pi / 2, 1.3, 0.35)
            a = as_pts(readings)
            got = unification(a, g, 0.72, math.pi / 2, 1.3, 0.35)
            assert (got is None) == (want is None)
            if got is not None:
                assert [p and (p.r, p.a) for p in got] == [p and (p.r, p.a) for p in want]

"""Artificial potential fields (seed 003's, docs/observer-lf.md 3. and 4.): the gradient
coefficient of the barrier between a collision range r and a detection range R, and the
turn-rate factor of the tracking controller."""
from __future__ import annotations

import math


def apf_coefficient(delta: float, r: float, big_r: float) -> float:
    """g of 3. and 5.: dV/dp_i = vs * g * (p_i - p_j); 0 for delta >= R; at or below r the
    value at r + 1 mm (the seed: 0, see 3.)."""
    if delta >= big_r:
        return 0.0
    d2 = max(delta, r + 1e-3) ** 2
    return 4.0 * (big_r * big_r - r * r) * (d2 - big_r * big_r) / (d2 - r * r) ** 3


def omega_factor(th: float, form: str) -> float:
    """f(theta_E) of eq. 30: tanh(th)/th or sin(th)/th, 1 at 0."""
    if abs(th) < 1e-6:
        return 1.0
    return (math.tanh(th) if form == "tanh" else math.sin(th)) / th

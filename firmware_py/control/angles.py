"""Angles: the one TWO_PI, wrapping to (-pi, pi], the forward/reverse gear choice."""
from __future__ import annotations

import math

PI = math.pi
TWO_PI = 2.0 * math.pi
HALF_PI = 0.5 * math.pi


def wrap_angle(a: float) -> float:
    """An angle in rad wrapped to (-pi, pi]."""
    a = math.fmod(a + math.pi, TWO_PI)
    if a <= 0.0:
        a += TWO_PI
    return a - math.pi


def reverse_gear(direction: int, heading: float, threshold: float) -> tuple[int, float]:
    """Forward (+1) or reverse (-1) gear toward a goal at ``heading`` (rad, robot frame), with
    hysteresis: switch to reverse once the goal is more than ``threshold`` (the sine of the
    hysteresis angle) behind the 90-degree line, back to forward once it is that far ahead.
    Returns the gear and the heading error to turn by (toward the goal, or away in reverse)."""
    fwd = math.cos(heading)
    if direction > 0 and fwd < -threshold:
        direction = -1
    elif direction < 0 and fwd > threshold:
        direction = 1
    return direction, heading if direction > 0 else wrap_angle(heading - math.pi)


def beam_trig(k: int) -> tuple[list[float], list[float]]:
    """Cosines and sines of the K proximity beams' directions 2 pi b / K (CCW from ahead)."""
    return ([math.cos(TWO_PI * i / k) for i in range(k)],
            [math.sin(TWO_PI * i / k) for i in range(k)])

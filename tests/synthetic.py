"""Apps stepped on synthetic inputs (no simulator): unit tests of a control law."""
from __future__ import annotations

import math

import numpy as np

from firmware_py.app import Neighbour, Observation


def still(apps, poses, ticks, pose_ids=None, beams=36, prox_max_m=3.0):
    """Step every app ``ticks`` times on fixed poses (nobody moves): the exact range and bearing
    of every other robot, a clear proximity ring, the localisation for ``pose_ids`` (None: every
    robot), each tick's broadcasts delivered at the next. Returns the last tick's observations
    and commands."""
    p = np.asarray(poses, dtype=float)
    inbox: list[list] = [[] for _ in apps]
    for k in range(ticks):
        obs, cmds = [], []
        for i, app in enumerate(apps):
            nbs = [Neighbour(j, math.hypot(p[j, 0] - p[i, 0], p[j, 1] - p[i, 1]),
                             math.remainder(math.atan2(p[j, 1] - p[i, 1], p[j, 0] - p[i, 0]) - p[i, 2], 2.0 * math.pi))
                   for j in range(len(apps)) if j != i]
            o = Observation(tick=k, t_s=0.1 * k, dt_s=0.1, neighbours=nbs, proximity_m=[prox_max_m] * beams,
                            proximity_max_m=prox_max_m, radio=inbox[i],
                            pose=tuple(p[i]) if pose_ids is None or i in pose_ids else None)
            obs.append(o)
            cmds.append(app.step(o))
        inbox = [[(j, c.radio) for j, c in enumerate(cmds) if j != i and c.radio is not None]
                 for i in range(len(apps))]
    return obs, cmds

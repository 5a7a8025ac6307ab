"""A pure-pursuit driver on the observation's course path (docs/INTERFACES.md): no map, no model.

For benchmarks and tests that need the vehicle to follow the course while something else (a cost
map, the adaptation worker) is measured, so that every map sees the same drive.
"""
from __future__ import annotations

import math
from typing import Mapping

import numpy as np

from traversability.pure_pursuit import pure_pursuit_steer


def pure_pursuit_action(observation: Mapping, lookahead: float = 8.0, wheelbase: float = 2.9,
                        max_steer: float = 0.6, longitudinal: float = -0.1) -> np.ndarray:
    """``[steer, longitudinal]`` (float32, in [-1, 1]) towards the first path point at least
    ``lookahead`` m away: the pure-pursuit angle (:func:`traversability.pure_pursuit.pure_pursuit_steer`)
    for a wheelbase [m], divided by ``max_steer`` [rad]; ``longitudinal`` is the env's speed command
    (-0.1: 45 % of the vehicle's top speed)."""
    path = np.asarray(observation["path"], np.float64)
    gx, gy = (float(v) for v in path[int(np.argmax(np.hypot(path[:, 0], path[:, 1]) > lookahead))])
    steer = pure_pursuit_steer(math.atan2(gy, gx), math.hypot(gx, gy), wheelbase) / max_steer
    return np.array([min(max(steer, -1.0), 1.0), longitudinal], np.float32)

"""A pure-pursuit driver on the observation's course path (docs/INTERFACES.md): no map, no model.

For benchmarks and tests that need the vehicle to follow the course while something else (a cost
map, the adaptation worker) is measured, so that every map sees the same drive.
"""
from __future__ import annotations

from typing import Mapping

import numpy as np


def pure_pursuit_action(observation: Mapping, lookahead: float = 8.0, wheelbase: float = 2.9,
                        max_steer: float = 0.6, longitudinal: float = -0.1) -> np.ndarray:
    """``[steer, longitudinal]`` (float32, in [-1, 1]) towards the first path point at least
    ``lookahead`` m away: steering angle ``atan2(2 L sin(alpha), d)`` for a goal at bearing
    ``alpha`` and distance ``d`` [m], divided by ``max_steer`` [rad]; ``longitudinal`` is the
    env's speed command (-0.1: 45 % of the vehicle's top speed)."""
    path = np.asarray(observation["path"], np.float64)
    goal = path[int(np.argmax(np.hypot(path[:, 0], path[:, 1]) > lookahead))]
    alpha = np.arctan2(goal[1], goal[0])
    steer = np.arctan2(2 * wheelbase * np.sin(alpha), max(np.hypot(goal[0], goal[1]), 1e-3)) / max_steer
    return np.array([np.clip(steer, -1.0, 1.0), longitudinal], np.float32)

"""The pure-pursuit steering law (Coulter 1992), shared by every driver of the package.

The arc from the rear axle through a goal point at bearing ``alpha`` [rad, from the heading,
positive to the left] and distance ``d`` [m] has curvature ``2 sin(alpha) / d``; a kinematic
bicycle of wheelbase ``L`` [m] follows it with the steering angle ``atan2(2 L sin(alpha), d)``.

Like :mod:`traversability.atomic` this module imports nothing of the project, so the data
collector's driver (``offroad_env.collect.driver``), the SMPPI controller's ancillary plans and the
observation-following driver of ``controllers.pure_pursuit`` all use this one law. The callers pick
the goal point (lookahead rules differ by purpose) and clip the angle to their vehicle's limit.
"""
from __future__ import annotations

import math

__all__ = ["pure_pursuit_steer"]

MIN_DISTANCE = 1e-3  # m: a goal closer than this is taken at this distance (no division by ~0)


def pure_pursuit_steer(bearing: float, distance: float, wheelbase: float) -> float:
    """Steering angle [rad] towards a goal at ``bearing`` [rad] and ``distance`` [m] (floored at
    :data:`MIN_DISTANCE`) for a wheelbase [m]; unclipped, positive to the left."""
    return math.atan2(2.0 * wheelbase * math.sin(bearing), max(distance, MIN_DISTANCE))

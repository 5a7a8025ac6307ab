"""The one pure-pursuit law (``traversability.pure_pursuit``) and the drivers that use it."""
from __future__ import annotations

import math

import numpy as np
import pytest

from controllers.pure_pursuit import pure_pursuit_action
from traversability.pure_pursuit import MIN_DISTANCE, pure_pursuit_steer


@pytest.mark.parametrize("radius,theta", [(5.0, 0.3), (12.0, 1.0), (-8.0, 0.6), (40.0, 2.5)])
def test_a_goal_on_a_circle_gives_the_circles_steering_angle(radius: float, theta: float) -> None:
    """A goal at angle ``theta`` along a circle of radius R through the rear axle (tangent to the
    heading) lies at bearing theta / 2 and distance 2 |R| sin(theta / 2): the law steers atan(L / R)."""
    L = 2.9
    gx, gy = abs(radius) * math.sin(theta), radius * (1.0 - math.cos(theta))
    steer = pure_pursuit_steer(math.atan2(gy, gx), math.hypot(gx, gy), L)
    assert steer == pytest.approx(math.atan(L / radius), rel=1e-12)


def test_straight_ahead_and_a_goal_at_the_axle() -> None:
    assert pure_pursuit_steer(0.0, 10.0, 2.9) == 0.0
    # a goal on the axle (distance 0): floored, so a finite full turn towards its side
    assert pure_pursuit_steer(0.5, 0.0, 2.9) == pytest.approx(math.atan2(5.8 * math.sin(0.5), MIN_DISTANCE))


def test_the_observation_driver_uses_the_law_and_clips() -> None:
    path = np.array([[2.0, 0.0], [6.0, 1.0], [9.0, 3.0], [12.0, 6.0]])
    a = pure_pursuit_action({"path": path}, lookahead=8.0, wheelbase=2.9, max_steer=0.6, longitudinal=-0.25)
    expected = pure_pursuit_steer(math.atan2(3.0, 9.0), math.hypot(9.0, 3.0), 2.9) / 0.6
    assert a.dtype == np.float32 and a[0] == pytest.approx(expected, rel=1e-6) and a[1] == -0.25
    sharp = pure_pursuit_action({"path": np.array([[0.0, 9.0]])}, lookahead=8.0, max_steer=0.1)
    assert sharp[0] == 1.0  # clipped to the action range

"""Batched kinematic bicycle model (torch) with a first-order speed response.

Equations (Euler at ``dt``, reference point midway between the axles as in docs/INTERFACES.md,
so the usual rear-axle form is used with a slip angle ``beta``; units in the config):

    delta   = a0 * delta_max                                   (front-wheel angle, rad, + left)
    v*      = (a1 + 1) / 2 * v_max                             (target speed, m/s)
    vdot    = clip((v* - v) / tau_v, -brake_max, accel_max)    (first-order speed response
                                                                with accel / brake limits)
    v'      = max(v + vdot * dt, 0)
    v_m     = (v + v') / 2                                     (speed used over the step)
    beta    = atan(lr / L * tan(delta)),  lr = L / 2
    yaw'    = yaw + v_m / L * cos(beta) * tan(delta) * dt
    x'      = x + v_m * cos(yaw + beta + dyaw / 2) * dt   (and y with sin)

The speed controller of the env is modelled as the first-order lag above; ``tau_v``,
``accel_max`` and ``brake_max`` are its parameters (identify them on the env if needed).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Optional

import torch

from controllers.dynamics.base import PastContext


@dataclass(frozen=True)
class BicycleConfig:
    wheelbase: float = 2.9  # m, L
    delta_max: float = 0.6  # rad, steering angle at |action[0]| = 1
    v_max: float = 15.0  # m/s, target speed at action[1] = +1
    dt: float = 0.1  # s, integration / control period
    speed_time_constant: float = 0.8  # s, tau_v of the first-order speed response
    accel_max: float = 3.0  # m/s^2, largest forward acceleration
    brake_max: float = 6.0  # m/s^2, largest deceleration (positive number)

    def __post_init__(self) -> None:
        for name in ("wheelbase", "v_max", "dt", "speed_time_constant", "accel_max", "brake_max"):
            val = getattr(self, name)
            if not (isinstance(val, (int, float)) and math.isfinite(val) and val > 0):
                raise ValueError(f"BicycleConfig.{name} must be a finite number > 0, got {val!r}")
        if not (math.isfinite(self.delta_max) and 0 < self.delta_max < math.pi / 2):
            raise ValueError(f"BicycleConfig.delta_max must be in (0, pi/2) rad, got {self.delta_max!r}")


class KinematicBicycle:
    """Kinematic bicycle, batched over any leading dims; no memory (history is None)."""

    def __init__(self, config: BicycleConfig = BicycleConfig()) -> None:
        self.config = config
        self.dt = config.dt
        c = config
        self._tan_scale = c.delta_max
        self._half_vmax = 0.5 * c.v_max
        self._inv_tau = 1.0 / c.speed_time_constant
        self._inv_L = 1.0 / c.wheelbase

    def init_history(self, batch: int, past: Optional[PastContext], device: torch.device,
                     generator: Optional[torch.Generator] = None) -> Any:
        return None

    def step(self, state: torch.Tensor, action: torch.Tensor, history: Any = None) -> tuple[torch.Tensor, Any]:
        """state (..., 4) [x, y, yaw, v], action (..., 2) in [-1, 1] -> (next state (..., 4), None)."""
        c = self.config
        x, y, yaw, v = state.unbind(-1)
        a = action.clamp(-1.0, 1.0)
        tan_d = torch.tan(a[..., 0] * c.delta_max)
        v_target = (a[..., 1] + 1.0) * self._half_vmax
        vdot = ((v_target - v) * self._inv_tau).clamp(-c.brake_max, c.accel_max)
        v_next = (v + vdot * c.dt).clamp_min(0.0)
        v_m = 0.5 * (v + v_next)
        # slip angle at the mid-axle reference point (lr = L/2): tan(beta) = tan(delta)/2
        tan_b = 0.5 * tan_d
        cos_b = torch.rsqrt(1.0 + tan_b * tan_b)
        dyaw = v_m * self._inv_L * cos_b * tan_d * c.dt
        heading = yaw + torch.atan(tan_b) + 0.5 * dyaw
        ds = v_m * c.dt
        nxt = torch.stack((x + ds * torch.cos(heading), y + ds * torch.sin(heading), yaw + dyaw, v_next), dim=-1)
        return nxt, None

    def rollout(self, state0: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """Vectorised rollout, identical to repeated ``step``: state0 (4,) or (K, 4),
        actions (T, K, 2) -> states x_1..x_T (T, K, 4).  Only the speed lag is a loop."""
        c = self.config
        T, K = actions.shape[:2]
        s0 = state0.reshape(-1, 4).expand(K, 4)
        a = actions.clamp(-1.0, 1.0)
        vts = (a[..., 1] + 1.0) * (self._half_vmax * self._inv_tau)  # v* / tau
        v = torch.empty(T + 1, K, device=actions.device, dtype=actions.dtype)
        v[0] = s0[:, 3]
        for t in range(T):
            d = torch.sub(vts[t], v[t], alpha=self._inv_tau).clamp_(-c.brake_max, c.accel_max)
            torch.add(v[t], d, alpha=c.dt, out=v[t + 1]).clamp_min_(0.0)
        v_m = 0.5 * (v[:-1] + v[1:])
        tan_d = torch.tan(a[..., 0] * c.delta_max)
        tan_b = 0.5 * tan_d
        dyaw = v_m * torch.rsqrt(1.0 + tan_b * tan_b) * tan_d * (self._inv_L * c.dt)
        yaw = torch.cumsum(dyaw, 0).add_(s0[:, 2])
        heading = (yaw - 0.5 * dyaw).add_(torch.atan(tan_b))
        ds = v_m * c.dt
        x = torch.cumsum(ds * torch.cos(heading), 0).add_(s0[:, 0])
        y = torch.cumsum(ds * torch.sin(heading), 0).add_(s0[:, 1])
        return torch.stack((x, y, yaw, v[1:]), dim=-1)

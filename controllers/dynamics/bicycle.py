"""Batched kinematic bicycle model (torch) with a first-order speed response.

Equations (Euler at ``dt``, reference point midway between the axles as in docs/INTERFACES.md,
so the usual rear-axle form is used with a slip angle ``beta``; units in the config):

    delta   = a0 * delta_max                                   (front-wheel angle, rad, + left)
    v*      = (a1 + 1) / 2 * v_max                             (target speed, m/s)
    vdot    = clip((v* - v) / tau_v, -brake_max, accel_max)    (first-order speed response
                                                                with accel / brake limits)
    v'      = v + vdot * dt                                   (>= 0 for v >= 0: dt < tau_v)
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
from controllers.scratch import ScratchBuffers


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
        if self.dt >= self.speed_time_constant:
            raise ValueError(f"BicycleConfig.dt ({self.dt}) must be < speed_time_constant ({self.speed_time_constant}) s")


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
        self.scratch = ScratchBuffers()  # intermediates of rollout()

    def init_history(self, batch: int, past: Optional[PastContext], device: torch.device,
                     generator: Optional[torch.Generator] = None) -> Any:
        return None

    def step(self, state: torch.Tensor, action: torch.Tensor, history: Any = None) -> tuple[torch.Tensor, Any]:
        """state (..., 4) [x, y, yaw, v], action (..., 2) in [-1, 1] -> (next state (..., 4), None)."""
        c = self.config
        x, y, yaw, v = state.unbind(-1)
        v = v.clamp_min(0.0)  # no reversing: a negative speed estimate counts as standstill
        a = action.clamp(-1.0, 1.0)
        tan_d = torch.tan(a[..., 0] * c.delta_max)
        v_target = (a[..., 1] + 1.0) * self._half_vmax
        vdot = ((v_target - v) * self._inv_tau).clamp(-c.brake_max, c.accel_max)
        v_next = v + vdot * c.dt  # stays >= 0: dt / tau < 1 and v* >= 0
        v_m = 0.5 * (v + v_next)
        # slip angle at the mid-axle reference point (lr = L/2): tan(beta) = tan(delta)/2
        tan_b = 0.5 * tan_d
        cos_b = torch.rsqrt(1.0 + tan_b * tan_b)
        dyaw = v_m * self._inv_L * cos_b * tan_d * c.dt
        heading = yaw + torch.atan(tan_b) + 0.5 * dyaw
        ds = v_m * c.dt
        nxt = torch.stack((x + ds * torch.cos(heading), y + ds * torch.sin(heading), yaw + dyaw, v_next), dim=-1)
        return nxt, None

    def rollout(self, state0: torch.Tensor, actions: torch.Tensor, past: Any = None,
                generator: Optional[torch.Generator] = None) -> torch.Tensor:
        """Vectorised rollout, identical to repeated ``step`` (to float rounding): state0 (4,)
        or (K, 4), actions (T, K, 2) -> states x_1..x_T (T, K, 4), a view of a (T, 4, K) tensor.
        ``past`` / ``generator`` are unused (no memory, deterministic).  Only the speed lag is a
        loop over T.

        With ``tan(beta) = tan(delta) / 2`` the yaw rate factor ``cos(beta) tan(delta)`` equals
        ``2 sin(beta)``; ``cos(beta) = 1 / sqrt(1 + tan(beta)^2)``, and the heading's cosine and
        sine come from those of the mid-step yaw by the angle-addition formulas (no ``atan``).
        The speed never goes below 0 once ``v_0 >= 0``: the lag moves v towards ``v* >= 0`` by
        at most ``(v - v*) dt / tau`` with ``dt / tau < 1`` (hence no clamp in the loop; ``v_0``
        is clamped once).
        """
        c = self.config
        T, K = actions.shape[:2]
        s0 = state0.reshape(-1, 4).expand(K, 4)
        out = torch.empty(T, 4, K, device=actions.device, dtype=actions.dtype)
        # Every (T, K) intermediate goes into a scratch row kept between calls (hence one rollout
        # at a time per model instance): on CPU a fresh 0.8 MB tensor per formula costs more in
        # page faults than its arithmetic (docs/PERFORMANCE.md).  The operations, their order
        # and their operands' layouts are those of the allocating form, so the result is
        # bit-identical to it (closed-loop runs stay reproducible seed by seed).
        w = self.scratch.get("rollout", (9, T, K), actions.device, actions.dtype)
        steer = torch.clamp(actions[..., 0], -1.0, 1.0, out=w[1])
        vts = torch.clamp(actions[..., 1], -1.0, 1.0, out=w[0]).add_(1.0).mul_(self._half_vmax * self._inv_tau)  # v*/tau
        v = out[:, 3]
        v0 = s0[:, 3].clamp_min(0.0)
        v_prev, k = v0, self._inv_tau
        for t in range(T):
            d = torch.sub(vts[t], v_prev, alpha=k).clamp_(-c.brake_max, c.accel_max)
            v_prev = torch.add(v_prev, d, alpha=c.dt, out=v[t])
        ds = vts  # v_m dt, over the v* / tau rows (no longer needed)
        torch.add(v0, v[0], out=ds[0])
        torch.add(v[:-1], v[1:], out=ds[1:])
        ds.mul_(0.5 * c.dt)
        tan_b = torch.tan(steer.mul_(c.delta_max), out=steer).mul_(0.5)
        cos_b = torch.addcmul(w[2].fill_(1.0), tan_b, tan_b, out=w[2]).rsqrt_()
        sin_b = tan_b.mul_(cos_b)
        dyaw = torch.mul(sin_b, ds, out=w[3]).mul_(2.0 * self._inv_L)  # v_m / L cos(b) tan(d) dt = 2 sin(b) v_m dt / L
        yaw = torch.cumsum(dyaw, 0, out=w[4]).add_(s0[:, 2])
        out[:, 2] = yaw  # (cumsum into a strided out= is slower than this copy)
        psi = torch.add(yaw, dyaw, alpha=-0.5, out=w[5])  # mid-step yaw; heading = psi + beta
        cp, sp = torch.cos(psi, out=w[6]), torch.sin(psi, out=w[7])
        dx = torch.mul(cp, cos_b, out=w[8]).addcmul_(sp, sin_b, value=-1.0).mul_(ds)  # ds cos(psi + beta)
        dy = (sp.mul_(cos_b)).addcmul_(cp, sin_b).mul_(ds)  # ds sin(psi + beta)
        out[:, 0] = torch.cumsum(dx, 0, out=w[4]).add_(s0[:, 0])
        out[:, 1] = torch.cumsum(dy, 0, out=w[3]).add_(s0[:, 1])
        # returned as a transposed view of (T, 4, K): an interleaving stack(dim=-1) costs ~10x
        # more, and the consumers here read the components (states[..., i])
        return out.transpose(1, 2)

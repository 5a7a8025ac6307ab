"""Shared interface of the rollout dynamics used by the sampling controllers.

Planar state convention (all models): ``state[..., :] = [x m, y m, yaw rad, v m/s]`` in the
vehicle frame at the start of a rollout (so a rollout starts at ``[0, 0, 0, v0]``).
Action convention (docs/INTERFACES.md): ``action[..., 0]`` steering in [-1, 1]
(``delta = a0 * delta_max``), ``action[..., 1]`` longitudinal in [-1, 1]
(target speed ``v* = (a1 + 1) / 2 * v_max``).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Optional, Protocol, runtime_checkable

import torch

STATE_DIM = 4
ACTION_DIM = 2


@dataclass
class PastContext:
    """What the vehicle did just before the rollout starts (most recent last).

    speeds: (H,) m/s, yaw_rates: (H,) rad/s, actions: (H, 2) in [-1, 1]; entry ``-1`` is the
    current time step (its action is the previously applied action).
    """

    speeds: torch.Tensor
    yaw_rates: torch.Tensor
    actions: torch.Tensor


@runtime_checkable
class RolloutDynamics(Protocol):
    """A batched one-step model ``x_{t+1} = f(x_t, a_t, history_t)`` at a fixed ``dt``.

    ``init_history`` builds the per-particle context for a batch of ``batch`` rollouts that all
    start from the same past; ``step`` returns the next state and the updated context.
    Models without memory return ``None`` as history.
    """

    dt: float

    def init_history(self, batch: int, past: Optional[PastContext], device: torch.device,
                     generator: Optional[torch.Generator] = None) -> Any: ...

    def step(self, state: torch.Tensor, action: torch.Tensor,
             history: Any) -> tuple[torch.Tensor, Any]: ...


def rollout_by_steps(model: RolloutDynamics, state0: torch.Tensor, actions: torch.Tensor,
                     past: Optional[PastContext] = None,
                     generator: Optional[torch.Generator] = None) -> torch.Tensor:
    """Reference rollout by repeated ``model.step``: state0 (4,) or (K, 4), actions (T, K, 2)
    -> states x_1..x_T (T, K, 4)."""
    T, K = actions.shape[:2]
    x = state0.reshape(-1, STATE_DIM).expand(K, STATE_DIM).contiguous()
    h = model.init_history(K, past, actions.device, generator)
    states = torch.empty(T, K, STATE_DIM, device=actions.device, dtype=actions.dtype)
    for t in range(T):
        x, h = model.step(x, actions[t], h)
        states[t] = x
    return states


def wrap_angle(a: torch.Tensor) -> torch.Tensor:
    """Wrap radians to [-pi, pi)."""
    return torch.remainder(a + torch.pi, 2.0 * torch.pi) - torch.pi

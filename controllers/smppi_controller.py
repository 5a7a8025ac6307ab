"""SMPPI controller driven by the env observation (docs/INTERFACES.md).

``act(observation)`` converts the observation to tensors once, binds the METAVerse running
cost (controllers/costs.py) to its cost map / path / course half-width / target speed, runs
one SMPPI step over the dynamics from ``[0, 0, 0, speed]`` (the vehicle frame of the
observation) and returns the first action, ``float32 (2,)`` in [-1, 1].  The previous action
that SMPPI integrates from is ``state[6:8]`` of the observation (the action the env applied).
Models with memory (the ensemble) get the last ``H`` (speed, yaw rate, action) triples the
controller has seen since ``reset``.

A loop that plans while the vehicle moves (one control period of latency: the plan made on the
observation at step k is applied from step k + 1) passes the action the vehicle applies meanwhile,
``act(observation, committed_action=a_k)``.  The plan then starts where the vehicle will be when
it takes effect: the dynamics' mean state one period ahead under ``a_k``, with ``a_k`` as the
action SMPPI integrates from and as the current entry's action of the history, and the returned
action is the one for step k + 1.  Without it, a plan's first action would be for a period whose
action is already fixed, and every sample would be scored as if it could still change it.
"""
from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field
from typing import Mapping, Optional

import numpy as np
import torch

from controllers.costs import CostConfig, RunningCost
from controllers.dynamics.base import PastContext, RolloutDynamics
from controllers.scratch import ScratchBuffers
from controllers.smppi import MPPI, SMPPI, SMPPIConfig
from traversability.pure_pursuit import pure_pursuit_steer

STATE_LEN = 10  # docs/INTERFACES.md observation "state"


@dataclass(frozen=True)
class ControllerConfig:
    smppi: SMPPIConfig = field(default_factory=SMPPIConfig)
    cost: CostConfig = field(default_factory=CostConfig)
    history: int = 4  # (speed, yaw rate, action) triples kept for models with memory
    use_observed_prev_action: bool = True  # integrate from state[6:8] rather than the last output
    # Ancillary candidates: pure-pursuit plans along the observed path at these fractions of the
    # target speed, evaluated beside the noisy samples (an addition to the paper: without them the
    # sampler often finds only "stop" feasible on tight courses, see docs/CONTROLLER.md).
    # Empty = plain SMPPI.
    ancillary_speeds: tuple[float, ...] = (1.0, 0.7, 0.4)
    ancillary_lookahead: float = 1.0  # s, pure-pursuit lookahead time (at least 4 m)

    def __post_init__(self) -> None:
        if not (isinstance(self.history, int) and self.history >= 1):
            raise ValueError(f"ControllerConfig.history must be an int >= 1, got {self.history!r}")
        if math.isfinite(self.cost.lateral_accel_limit) and abs(self.cost.control_period - self.smppi.dt) > 1e-9:
            raise ValueError(f"ControllerConfig: cost.control_period ({self.cost.control_period} s) must equal "
                             f"smppi.dt ({self.smppi.dt} s) when cost.lateral_accel_limit is set")


def _as_tensor(name: str, v, device: torch.device) -> torch.Tensor:
    if isinstance(v, torch.Tensor):
        t = v.detach()
    else:
        t = torch.from_numpy(np.ascontiguousarray(v))
    if t.dtype == torch.uint8:
        t = t.to(device).float().div_(255.0)
    else:
        t = t.to(device=device, dtype=torch.float32)
        if not torch.isfinite(t).all():
            raise ValueError(f"observation[{name!r}] contains non-finite values")
    return t


class SMPPIController:
    """``SMPPIController(config, dynamics)``; ``reset()``; ``act(observation) -> (2,) float32``."""

    def __init__(self, config: ControllerConfig = ControllerConfig(), dynamics: Optional[RolloutDynamics] = None,
                 device: str | torch.device = "cpu", generator: Optional[torch.Generator] = None) -> None:
        if dynamics is None:
            from controllers.dynamics.bicycle import KinematicBicycle
            dynamics = KinematicBicycle()
        self.config = config
        self.device = torch.device(device)
        cls = SMPPI if config.smppi.lifted else MPPI
        self.optimizer = cls(config.smppi, dynamics, device=self.device, generator=generator)
        self.dynamics = dynamics
        self.last_cost: Optional[RunningCost] = None
        # the last plan's start: the state (4,) it was rolled out from and the history it read
        self.last_start: Optional[tuple[torch.Tensor, PastContext]] = None
        self._cost_scratch = ScratchBuffers()  # the running cost's buffers, reused every act()
        self.reset()

    @property
    def fallback_count(self) -> int:
        return self.optimizer.fallback_count

    def reset(self, seed: Optional[int] = None) -> None:
        """Start an episode: zero plan, empty history; ``seed`` reseeds the sampler's generator
        (the one passed in, or the default one), so that ``reset(seed)`` then the same
        observations give the same actions."""
        if seed is not None:
            self.optimizer.generator.manual_seed(int(seed))
        self.optimizer.reset()
        self._speeds: deque[float] = deque(maxlen=self.config.history)
        self._yaw_rates: deque[float] = deque(maxlen=self.config.history)
        self._actions: deque[tuple[float, float]] = deque(maxlen=self.config.history)
        self._last_action = np.zeros(2, dtype=np.float32)

    def parse(self, observation: Mapping) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Validate and convert: cost_map (C, H, W) in [0, 1], state (10,), path (P, 2)."""
        for key in ("cost_map", "state", "path"):
            if key not in observation:
                raise ValueError(f"observation lacks {key!r}")
        cm = _as_tensor("cost_map", observation["cost_map"], self.device)
        st = _as_tensor("state", observation["state"], self.device)
        path = _as_tensor("path", observation["path"], self.device)
        if cm.ndim != 3 or cm.shape[0] < 2:
            raise ValueError(f"observation['cost_map'] must be (C>=2, H, W), got {tuple(cm.shape)}")
        if st.shape != (STATE_LEN,):
            raise ValueError(f"observation['state'] must be ({STATE_LEN},), got {tuple(st.shape)}")
        if path.ndim != 2 or path.shape[1] != 2 or path.shape[0] < 1:
            raise ValueError(f"observation['path'] must be (P>=1, 2), got {tuple(path.shape)}")
        return cm, st, path

    def ancillary_plans(self, path: torch.Tensor, speed: float, v_target: float,
                        pose: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> torch.Tensor:
        """Pure-pursuit action plans (T, M, 2) along ``path`` (P, 2, vehicle frame), one per
        fraction in ``ancillary_speeds`` of the target speed, on a kinematic bicycle with the
        optimiser's wheelbase, steering and speed limits, from ``pose`` (x m, y m,
        yaw rad in the same frame) at ``speed`` m/s.

        The goal point is the first path point at least ``max(v * lookahead, 4 m)`` from the
        vehicle, searched forward from the nearest point (both indices only move forward).
        A few plans of T steps: plain Python floats are far cheaper here than array ops.
        """
        from controllers.dynamics.bicycle import BicycleConfig

        c = self.config.smppi
        bc = getattr(self.dynamics, "config", None)
        bc = bc if isinstance(bc, BicycleConfig) else BicycleConfig(dt=c.dt)
        v_ref = v_target if v_target > 0 else self.config.cost.default_target_speed
        pts = path.detach().cpu().tolist()
        n = len(pts)
        x0, y0, yaw0 = (float(v) for v in pose)
        d0 = [(px - x0) ** 2 + (py - y0) ** 2 for px, py in pts]
        start = min(range(n), key=d0.__getitem__)
        dt, L, la = c.dt, bc.wheelbase, self.config.ancillary_lookahead
        plans = []
        for frac in self.config.ancillary_speeds:
            v_cmd = min(max(frac * v_ref, 0.0), bc.v_max)
            lon = min(max(2.0 * v_cmd / bc.v_max - 1.0, -1.0), 1.0)
            x, y, yaw = x0, y0, yaw0
            v = float(speed)
            near = goal = start
            plan = []
            for t in range(c.horizon):
                dn = (pts[near][0] - x) ** 2 + (pts[near][1] - y) ** 2
                while near + 1 < n:
                    dnext = (pts[near + 1][0] - x) ** 2 + (pts[near + 1][1] - y) ** 2
                    if dnext > dn:
                        break
                    near, dn = near + 1, dnext
                look2 = max(v * la, 4.0) ** 2
                goal = max(goal, near)
                while goal + 1 < n and (pts[goal][0] - x) ** 2 + (pts[goal][1] - y) ** 2 < look2:
                    goal += 1
                gx, gy = pts[goal][0] - x, pts[goal][1] - y
                alpha = math.atan2(gy, gx) - yaw
                delta = pure_pursuit_steer(alpha, math.hypot(gx, gy), L)
                steer = min(max(delta / bc.delta_max, -1.0), 1.0)
                plan.append((steer, lon))
                dv = min(max((v_cmd - v) / bc.speed_time_constant, -bc.brake_max), bc.accel_max) * dt
                yaw += v * math.tan(steer * bc.delta_max) / L * dt
                x += v * math.cos(yaw) * dt
                y += v * math.sin(yaw) * dt
                v += dv
            plans.append(plan)
        return torch.tensor(plans, dtype=torch.float32).transpose(0, 1).to(self.device)

    @torch.no_grad()
    def state_ahead(self, state0: torch.Tensor, past: PastContext,
                    action: torch.Tensor) -> tuple[torch.Tensor, PastContext]:
        """The state one period after ``state0`` (4,) under ``action`` (2,): the mean over the
        dynamics' members (an ensemble's means, no sampling; a model without members: its one
        prediction), and the history as it will be then (``past``'s current entry with ``action``
        as its action, the predicted speed and yaw rate appended)."""
        model = self.dynamics
        n = int(getattr(getattr(model, "config", None), "n_members", 1))
        x = state0.reshape(1, 4).expand(n, 4).contiguous()
        a = action.reshape(1, 2).expand(n, 2).contiguous()
        h = model.init_history(n, past, self.device)
        if hasattr(model, "step_with"):  # the members' means, whatever the model's propagation setting
            nxt, _ = model.step_with(x, a, h, False, False)
        else:
            nxt, _ = model.step(x, a, h)
        s1 = nxt.mean(0)
        omega = (s1[2] - state0[2]) / self.optimizer.config.dt
        H = self.config.history
        acts = past.actions.clone()
        acts[-1] = action
        ahead = PastContext(torch.cat((past.speeds, s1[3:4].cpu()))[-H:],
                            torch.cat((past.yaw_rates, omega.reshape(1).cpu()))[-H:],
                            torch.cat((acts, action.reshape(1, 2).cpu()))[-H:])
        return s1, ahead

    def act(self, observation: Mapping, committed_action=None) -> np.ndarray:
        """One control step from the env observation Dict (numpy) or a dict of torch tensors.
        ``committed_action`` (2,): the action applied during the period this observation starts
        (the loop plans while it is applied); the answer is then the action for the period after
        it (see the module docstring)."""
        cm, st, path = self.parse(observation)
        committed = None
        if committed_action is not None:
            committed = _as_tensor("committed_action", committed_action, torch.device("cpu"))
            if committed.shape != (2,):
                raise ValueError(f"committed_action must be (2,), got {tuple(committed.shape)}")
            committed = committed.clamp(-1.0, 1.0)
        s = st.tolist()
        speed, yaw_rate, prev_a, half_width, v_target = s[0], s[1], s[6:8], s[8], s[9]
        speed_maps = None
        if self.config.cost.map_speeds:
            if "cost_map_speeds" not in observation:
                raise ValueError("observation lacks 'cost_map_speeds' (CostConfig.map_speeds is set: "
                                 "build the env with the same EnvConfig.map_speeds)")
            speed_maps = _as_tensor("cost_map_speeds", observation["cost_map_speeds"], self.device)
        cost = RunningCost(self.config.cost, cm, path, half_width, v_target, scratch=self._cost_scratch,
                           speed_maps=speed_maps)
        self.last_cost = cost
        # history for models with memory: entry -1 is now (its action slot is a placeholder)
        self._actions.append((prev_a[0], prev_a[1]))
        self._speeds.append(speed)
        self._yaw_rates.append(yaw_rate)
        # the action of past entry j is the prev_action observed one call later
        acts = list(self._actions)[1:] + [tuple(prev_a)]
        past = PastContext(torch.tensor(list(self._speeds)), torch.tensor(list(self._yaw_rates)),
                           torch.tensor(acts, dtype=torch.float32))
        state0 = torch.tensor([0.0, 0.0, 0.0, speed], device=self.device)
        a_prev = torch.tensor(prev_a) if self.config.use_observed_prev_action else None
        if committed is not None:  # plan from where the vehicle will be when the answer takes effect
            state0, past = self.state_ahead(state0, past, committed.to(self.device))
            a_prev = committed
        s0 = state0.tolist()
        cands = (self.ancillary_plans(path, s0[3], v_target, pose=(s0[0], s0[1], s0[2]))
                 if self.config.ancillary_speeds else None)
        self.last_start = (state0, past)
        action = self.optimizer.command(state0, cost.total, past=past, a_prev=a_prev, candidates=cands)
        out = action.detach().cpu().numpy().astype(np.float32)
        if not np.isfinite(out).all():  # defensive: the optimiser never returns NaN
            out = np.zeros(2, dtype=np.float32)
        self._last_action = out
        return out

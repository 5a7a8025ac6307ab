"""A small synthetic course that produces observations in the docs/INTERFACES.md format.

A public test helper: it exercises a controller without the simulator (no pybullet, no LiDAR),
and the package's controller tests and speed benchmarks use it. A world-frame centreline with a
half-width, high-cost blobs (mean-cost channel), optional obstacle discs (unknown /
maximal-uncertainty cells), and a kinematic-bicycle plant.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from controllers.dynamics.bicycle import BicycleConfig, KinematicBicycle


@dataclass(frozen=True)
class ToyCourse:
    centreline: np.ndarray  # (N, 2) world points, m, spaced path_spacing
    half_width: float = 6.0  # m
    blobs: tuple = ()  # ((cx, cy, radius m, mean cost in [0, 1]), ...) world frame
    obstacles: tuple = ()  # ((cx, cy, radius m), ...): cells of maximal uncertainty
    map_shape: tuple[int, int] = (160, 160)  # (H, W) cells
    map_resolution: float = 0.5  # m per cell
    path_points: int = 60  # P
    path_spacing: float = 1.0  # m
    target_speed: float = 30.0 / 3.6  # m/s

    def __post_init__(self) -> None:
        c = np.asarray(self.centreline)
        if c.ndim != 2 or c.shape[1] != 2 or c.shape[0] < 2 or not np.isfinite(c).all():
            raise ValueError("ToyCourse.centreline must be a finite (N>=2, 2) array")

    @staticmethod
    def straight_with_blob(length: float = 200.0, blob_x: float = 25.0, blob_radius: float = 2.5,
                           blob_cost: float = 0.9, **kw) -> "ToyCourse":
        xs = np.arange(0.0, length, 1.0)
        return ToyCourse(np.stack((xs, np.zeros_like(xs)), 1), blobs=((blob_x, 0.0, blob_radius, blob_cost),), **kw)

    @staticmethod
    def s_curve(length: float = 200.0, amplitude: float = 8.0, wavelength: float = 60.0, **kw) -> "ToyCourse":
        xs = np.arange(0.0, length, 0.25)
        ys = amplitude * np.sin(2 * np.pi * xs / wavelength)
        pts = np.stack((xs, ys), 1)
        seg = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))]
        s = np.arange(0.0, seg[-1], 1.0)
        return ToyCourse(np.stack((np.interp(s, seg, xs), np.interp(s, seg, ys)), 1), **kw)

    def _world_mean_std(self, wx: np.ndarray, wy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        mean = np.zeros_like(wx)
        for cx, cy, r, cost in self.blobs:
            d = np.hypot(wx - cx, wy - cy)
            mean = np.maximum(mean, cost * np.clip((r + 0.5 - d) / 1.0, 0.0, 1.0))
        std = np.zeros_like(wx)
        for cx, cy, r in self.obstacles:
            std = np.where(np.hypot(wx - cx, wy - cy) <= r, 1.0, std)
        return mean, std

    def observe(self, pose: np.ndarray, speed: float, yaw_rate: float, prev_action: np.ndarray) -> dict:
        """Observation dict (uint8 cost map, cost_scale = std_scale = 1) at pose [x, y, yaw]."""
        x, y, yaw = (float(v) for v in pose)
        H, W = self.map_shape
        res = self.map_resolution
        cxv = (H / 2 - np.arange(H) - 0.5) * res
        cyv = (W / 2 - np.arange(W) - 0.5) * res
        gx, gy = np.meshgrid(cxv, cyv, indexing="ij")
        c, s = math.cos(yaw), math.sin(yaw)
        mean, std = self._world_mean_std(x + c * gx - s * gy, y + s * gx + c * gy)
        cm = np.stack((np.round(255 * np.clip(mean, 0, 1)), np.round(255 * np.clip(std, 0, 1)),
                       np.full_like(mean, 255.0))).astype(np.uint8)
        cl = np.asarray(self.centreline, dtype=np.float64)
        i0 = int(np.argmin(np.hypot(cl[:, 0] - x, cl[:, 1] - y)))
        idx = np.minimum(np.arange(i0, i0 + self.path_points), len(cl) - 1)
        rel = cl[idx] - (x, y)
        path = np.stack((c * rel[:, 0] + s * rel[:, 1], -s * rel[:, 0] + c * rel[:, 1]), 1)
        j = min(i0 + 1, len(cl) - 1)
        tang = math.atan2(cl[j, 1] - cl[j - 1, 1], cl[j, 0] - cl[j - 1, 0]) if j > 0 else 0.0
        lat = path[0, 1] * -1.0  # vehicle left of centreline -> centreline is to its right (y < 0)
        head_err = (yaw - tang + math.pi) % (2 * math.pi) - math.pi
        state = np.array([speed, yaw_rate, 0.0, 0.0, lat, head_err, prev_action[0], prev_action[1],
                          self.half_width, self.target_speed], dtype=np.float32)
        return {"cost_map": cm, "state": state, "path": path.astype(np.float32)}


@dataclass
class ClosedLoopResult:
    poses: np.ndarray  # (N+1, 3) world [x, y, yaw]
    speeds: np.ndarray  # (N+1,)
    actions: np.ndarray  # (N, 2)
    stage_costs: np.ndarray  # (N,) q at the vehicle after each step (observation's cost)
    max_blob_cost: float  # largest mean cost driven over


def run_closed_loop(controller, course: ToyCourse, steps: int, v0: float = 8.0,
                    plant: KinematicBicycle | None = None, latency: str = "none") -> ClosedLoopResult:
    """Drive ``controller.act`` on ``course`` with a kinematic-bicycle plant for ``steps`` steps.

    ``latency``: ``"none"`` (the action planned on an observation is applied at once),
    ``"compensated"`` (one control period of latency: the action planned on the observation at
    step k is applied from step k + 1, and the controller is told the action applied meanwhile,
    ``committed_action``) or ``"ignored"`` (the same latency, the controller not told)."""
    if latency not in ("none", "compensated", "ignored"):
        raise ValueError(f"latency must be 'none', 'compensated' or 'ignored', got {latency!r}")
    from controllers.costs import CostConfig, RunningCost
    plant = plant or KinematicBicycle(BicycleConfig())
    st = torch.tensor([float(course.centreline[0, 0]), float(course.centreline[0, 1]), 0.0, v0])
    a_prev = np.zeros(2, dtype=np.float32)
    yaw_rate = 0.0
    pending = None
    poses, speeds, actions, costs, worst = [st[:3].numpy().copy()], [v0], [], [], 0.0
    ccfg = CostConfig(map_resolution=course.map_resolution)
    for _ in range(steps):
        obs = course.observe(st[:3].numpy(), float(st[3]), yaw_rate, a_prev)
        if latency == "none":
            a = controller.act(obs)
        else:  # apply the action planned one step earlier (at first: the plan on this observation)
            a = pending if pending is not None else controller.act(obs)
            pending = controller.act(obs, committed_action=a) if latency == "compensated" else controller.act(obs)
        nxt, _ = plant.step(st.unsqueeze(0), torch.as_tensor(a).unsqueeze(0))
        nxt = nxt[0]
        yaw_rate = float(nxt[2] - st[2]) / plant.dt
        st, a_prev = nxt, a
        obs2 = course.observe(st[:3].numpy(), float(st[3]), yaw_rate, a_prev)
        cm = torch.from_numpy(obs2["cost_map"]).float() / 255.0
        rc = RunningCost(ccfg, cm, torch.from_numpy(obs2["path"]), course.half_width, course.target_speed)
        costs.append(float(rc(torch.tensor([[0.0, 0.0, 0.0, float(st[3])]]))[0]))
        worst = max(worst, float(course._world_mean_std(np.array([float(st[0])]), np.array([float(st[1])]))[0][0]))
        poses.append(st[:3].numpy().copy())
        speeds.append(float(st[3]))
        actions.append(a)
    return ClosedLoopResult(np.array(poses), np.array(speeds), np.array(actions), np.array(costs), worst)

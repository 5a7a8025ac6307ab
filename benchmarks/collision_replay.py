"""Replay one navigation trial in process and follow the obstacle it ends against: where the car
is, where it thinks it is, and whether the observation the controller reads marks the obstacle.

    .venv/bin/python benchmarks/collision_replay.py --provider privileged --seed 1014 [--steps 400] [--last 25]
                                                   [--provider-options '{"online": {"mode": "sync"}}']
                                                   [--preset default] [--controller-seed N] [--cost-options JSON]

The trial is the Table III one (evaluation preset, K = 5000, the shipped ensemble) driven with
``--overlap --planner inline`` (the real-time loop's actions when no plan is late). For the last
``--last`` steps, for the obstacle nearest the car at the end: the true distance from the chassis
centre to it [m], its bearing from the true heading [deg], the car's speed [m/s], the EKF's
position and heading errors [m, deg], and the observation's reading of the obstacle's centre as
the controller sees it (placed in the vehicle frame by the *estimated* pose): its std channel in
[0, 1] and whether the cell is known, and the number of lethal cells (std >= the map's
``lethal_std``, else the controller's default 0.5) within the obstacle's radius + 1 m of that
centre: a narrow obstacle's flag often sits in a neighbouring cell, and the estimated pose may be
a metre off; "-" where the obstacle lies outside the observation.
"""
from __future__ import annotations

import argparse
import math

import gymnasium as gym
import numpy as np

from _replay import add_replay_arguments, in_vehicle_frame, replay_options, replay_trial, wrap_angle


class PoseAndObstacle(gym.Wrapper):
    """Records, after each step, the true and estimated poses, the speed and the cost map."""

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        self.log: list[tuple[np.ndarray, np.ndarray, float, np.ndarray]] = []
        self.obstacles: list = []
        self.resolution = math.nan
        self.lethal_std = 0.5  # std channel in [0, 1] from which a cell is lethal

    def step(self, action):
        obs, r, term, trunc, info = self.env.step(action)
        if not self.obstacles:  # the world is gone once the attempt closes the env
            u = self.env.unwrapped
            self.obstacles = [f for f in u.world.plan.features if f.role == "obstacle"]
            self.resolution = u.cost_map_contract.resolution
            lethal = getattr(u.cost_map_contract, "lethal_std", None)
            self.lethal_std = 0.5 if lethal is None else float(lethal) / float(u.cost_map_contract.std_scale)
        self.log.append((np.asarray(info["true_pose"], float), np.asarray(info["estimated_pose"], float),
                         float(np.asarray(obs["state"]).reshape(-1)[0]),
                         np.asarray(obs["cost_map"])))
        return obs, r, term, trunc, info


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_replay_arguments(ap, provider="privileged", seed=1014, steps=400)
    ap.add_argument("--last", type=int, default=25)
    a = ap.parse_args()
    s, env = replay_trial(a.provider, a.seed, PoseAndObstacle, **replay_options(a))
    res, log = env.resolution, env.log
    end = log[-1][0]
    f = min(env.obstacles, key=lambda o: math.hypot(o.x - end[0], o.y - end[1]))
    dims = " x ".join(f"{d:.2f}" for d in f.dims)  # a cap's half-axes and height, a cylinder's radius and height
    print(f"ended by {s['ended_by']} at {s['progress_m']:.1f} m after {s['steps']} steps; nearest obstacle: "
          f"{f.kind} at ({f.x:.2f}, {f.y:.2f}), dims {dims} m")
    print("| step | distance [m] | bearing [deg] | speed [m/s] | EKF position error [m] | EKF heading error [deg] "
          "| std at the obstacle (estimated frame) | known | lethal cells within radius + 1 m |\n"
          "|---|---|---|---|---|---|---|---|---|")
    H, W = log[-1][3].shape[1:]
    ii, jj = np.meshgrid(np.arange(H), np.arange(W), indexing="ij")
    cx, cy = (H / 2 - ii - 0.5) * res, (W / 2 - jj - 0.5) * res  # cell centres, vehicle frame
    for k in range(max(0, len(log) - a.last), len(log)):
        true, est, v, cm = log[k]
        d = math.hypot(f.x - true[0], f.y - true[1])
        bearing = math.degrees(wrap_angle(math.atan2(f.y - true[1], f.x - true[0]) - true[2]))
        x, y = in_vehicle_frame(est, f.x, f.y)  # the obstacle in the estimated vehicle frame
        H, W = cm.shape[1:]
        i, j = int(math.floor(H / 2 - x / res)), int(math.floor(W / 2 - y / res))
        if 0 <= i < H and 0 <= j < W:
            scale = 255.0 if cm.dtype == np.uint8 else 1.0
            std, known = f"{cm[1, i, j] / scale:.2f}", "yes" if cm[2, i, j] / scale > 0.5 else "no"
            near = np.hypot(cx - x, cy - y) <= f.dims[0] + 1.0
            flagged = str(int((cm[1][near] / scale >= env.lethal_std - 1e-6).sum()))
        else:
            std, known, flagged = "-", "-", "-"
        err = math.hypot(est[0] - true[0], est[1] - true[1])
        print(f"| {k} | {d:.2f} | {bearing:.0f} | {v:.1f} | {err:.2f} | {math.degrees(wrap_angle(est[2] - true[2])):.1f} "
              f"| {std} | {known} | {flagged} |")


if __name__ == "__main__":
    main()

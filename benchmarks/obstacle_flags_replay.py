"""Replay one navigation trial in process and follow what the learned map's non-traversability
layer held over the obstacles near the car, step by step.

    .venv/bin/python benchmarks/obstacle_flags_replay.py --provider metaverse_static --seed 1010 [--steps 140]
                                                         [--provider-options '{"nontrav_hold": 0.9}']

The trial is the Table III one (evaluation preset, K = 5000, the shipped ensemble) driven with
``--overlap --planner inline``, which applies what the real-time loop applies when no plan is late,
so its trace digest equals the real-time trial's then (printed). After every step, for each obstacle
within ``--radius`` m of the car: its distance and the highest fused non-traversability probability
over the known raster cells whose centre lies within its footprint + 0.3 m (``-``: no cell of it
known yet; the reading of ``benchmarks/metaverse_obstacles.py``). Printed every
``--every`` steps and for the last ten, for the obstacle nearest the car at the end (or all of them
with ``--all``).
"""
from __future__ import annotations

import argparse

import gymnasium as gym
import numpy as np

from _fused_raster import footprint_peak, raster_cell_centres
from _replay import add_replay_arguments, replay_options, replay_trial

MARGIN = 0.3  # m around the footprint, as benchmarks/metaverse_obstacles.py (the privileged raster's margin)


class ObstacleFlags(gym.Wrapper):
    """Records, after each step, (car x, y, [(kind, x, y, distance, fused max probability)])."""

    def __init__(self, env: gym.Env, radius: float) -> None:
        super().__init__(env)
        self.radius, self.log = radius, []

    def step(self, action):
        out = self.env.step(action)
        u = self.env.unwrapped
        p = np.asarray(u.world.vehicle_state().position)[:2]
        centres = raster_cell_centres(u.provider)
        rows = [(f.kind, f.x, f.y, float(np.hypot(f.x - p[0], f.y - p[1])), footprint_peak(u.provider, f, MARGIN, centres))
                for f in u.world.plan.features
                if f.role == "obstacle" and np.hypot(f.x - p[0], f.y - p[1]) <= self.radius]
        self.log.append((float(p[0]), float(p[1]), rows))
        return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_replay_arguments(ap, provider="metaverse_static", seed=1010, steps=140)
    ap.add_argument("--radius", type=float, default=30.0, help="m, obstacles followed around the car")
    ap.add_argument("--every", type=int, default=5)
    ap.add_argument("--all", action="store_true", help="every obstacle followed, not only the nearest at the end")
    a = ap.parse_args()
    s, probe = replay_trial(a.provider, a.seed, lambda env: ObstacleFlags(env, a.radius), **replay_options(a))
    print(f"ended by {s['ended_by']} at {s['progress_m']:.1f} m after {s['steps']} steps; trace {s['trace_sha256']}")
    log = probe.log
    end = log[-1][2]
    keep = {(k, x, y) for k, x, y, _, _ in end} if a.all or not end else {min(end, key=lambda r: r[3])[:3]}
    print("| step | car x, y [m] | obstacle | distance [m] | fused max probability |\n|---|---|---|---|---|")
    for k, (x, y, rows) in enumerate(log):
        if k % a.every and k < len(log) - 10:
            continue
        for kind, fx, fy, d, peak in rows:
            if (kind, fx, fy) in keep:
                ps = "-" if peak is None else f"{peak:.2f}"
                print(f"| {k} | {x:.1f}, {y:.1f} | {kind} at {fx:.1f}, {fy:.1f} | {d:.1f} | {ps} |")


if __name__ == "__main__":
    main()

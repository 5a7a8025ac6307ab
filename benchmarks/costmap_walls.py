"""Does a cost map wall the course off?  Drive ``--steps`` steps of a lap attempt, then inspect
the controller's view of the last observation.

    .venv/bin/python benchmarks/costmap_walls.py --provider slope --seed 1 --steps 70

Replays ``examples/smppi_offroad.py``'s attempt (same controller and seeds, so the same
trajectory) for ``--steps`` steps, printing every 10th step: progress, speed, the lowest sample
cost S_min and, in the 20 m x 8 m box ahead of the vehicle, the share of known cells that are
lethal by their std (>= 0.5 of std_scale) or by a saturated mean.  At the end it reads the
running cost's signed safety field (docs/CONTROLLER.md: <= 0 where lethal after inflation or
off the course) and reports the map rows ahead (0-32 m forward; each row spans the map's
width) in which no cell is safe — a row like that is a wall no sample can pass — and the
number of saturated known cells in the whole map.
"""
from __future__ import annotations

import argparse

import numpy as np
import torch

from experiments import AttemptSpec, controller_for, make_env


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--provider", default="slope")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--controller-seed", type=int, default=None, help="default: --seed (as the example)")
    ap.add_argument("--steps", type=int, default=70)
    args = ap.parse_args()
    torch.set_num_threads(1)
    attempt = AttemptSpec(provider=args.provider, seed=args.seed, controller_seed=args.controller_seed, dynamics="ensemble")
    env = make_env(attempt)
    spec = env.unwrapped.config.cost_map
    ctl = controller_for(env, attempt)
    obs, info = env.reset(seed=args.seed)
    ctl.reset()
    xs = (spec.size / 2 - np.arange(spec.size) - 0.5) * spec.resolution  # row (and column) centres, m
    box = (xs[:, None] > 0) & (xs[:, None] < 20) & (np.abs(xs[None, :]) < 4)
    last_obs = obs
    for k in range(args.steps):
        cm = obs["cost_map"].astype(np.float32) / 255.0
        known_box = (cm[2] > 0.5) & box
        n = max(int(known_box.sum()), 1)
        by_std = float(((cm[1] >= 0.5) & known_box).sum()) / n
        by_mean = float(((cm[0] >= 0.999) & known_box).sum()) / n
        last_obs = obs
        action = ctl.act(obs)
        obs, _, terminated, truncated, info = env.step(action)
        if k % 10 == 0 or terminated or truncated:
            print(f"step {k:4d}  progress {info['progress']:6.1f} m  speed {obs['state'][0]:4.1f} m/s  "
                  f"S_min {float(ctl.optimizer.last_costs.min()):9.0f}  lethal ahead: by std {by_std:.2f}, "
                  f"by mean {by_mean:.2f}")
        if terminated or truncated:
            break
    safe = ctl.last_cost.maps[0, 1].T.numpy()  # stored transposed (W, H): back to rows = x forward
    rows = [(float(x), float(safe[i].max())) for i, x in enumerate(xs) if 0 < x < 32]
    walls = [x for x, m in rows if m <= 0]
    cm = last_obs["cost_map"].astype(np.float32) / 255.0
    known = cm[2] > 0.5
    print(f"rows 0-32 m ahead with no safe cell: {len(walls)} of {len(rows)}"
          + (f", from {min(walls):.1f} to {max(walls):.1f} m" if walls else ""))
    print(f"saturated known cells in the map: {int(((cm[0] >= 0.999) & known).sum())} of {int(known.sum())}")


if __name__ == "__main__":
    main()

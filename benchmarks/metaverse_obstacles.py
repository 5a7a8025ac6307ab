"""Which non-traversability threshold the ``metaverse`` map needs: per-obstacle detection and the
share of drivable course cells it flags, on the fused world raster along a pure-pursuit drive.

    .venv/bin/python benchmarks/metaverse_obstacles.py --seeds 0 1 3 [--steps 450] [--provider metaverse_static]
                                                       [--provider-options '{"nontrav_reduce": "max"}']

Every 10 steps the provider's fused raster (known cells only) is compared with the world's truth:
an obstacle counts as detected at threshold ``p`` if some known cell within its footprint (+0.3 m,
the privileged raster's margin) reached a fused probability >= ``p`` at some time; "near course"
obstacles are those within the half-width + 2 m of the centreline. False flags: on-course cells
(within the half-width) farther than 1.5 m beyond every obstacle's footprint, split into
vegetation and other ground. The driver follows the observed path, so the map does not steer it.
"""
from __future__ import annotations

import argparse
import json

import gymnasium as gym
import numpy as np
import torch

import offroad_env  # noqa: F401
from controllers.pure_pursuit import pure_pursuit_action
from offroad_env import env_preset

from _fused_raster import footprint_peak, footprint_radius, raster_cell_centres


def survey(seed: int, steps: int, provider: str, options: dict | None = None) -> dict:
    env = gym.make("OffRoad-v0", config=env_preset("default").with_overrides(provider=provider,
                                                                             provider_options=options or {}))
    obs, _ = env.reset(seed=seed)
    prov, world = env.unwrapped.provider, env.unwrapped.world
    course = world.course
    obst = [f for f in world.plan.features if f.role == "obstacle"]
    best, seen, veg_vals, ground_vals = np.zeros(len(obst)), np.zeros(len(obst), bool), [], []
    for k in range(steps):
        obs, _, term, trunc, _ = env.step(pure_pursuit_action(obs))
        if k % 10 == 0:
            wx, wy = centres = raster_cell_centres(prov)
            kn = prov.known
            for i, f in enumerate(obst):
                peak = footprint_peak(prov, f, 0.3, centres)
                if peak is not None:
                    seen[i], best[i] = True, max(best[i], peak)
            xy = np.stack([wx[kn], wy[kn]], 1)
            free = course.distance_to_centreline(xy) <= course.half_width
            for f in obst:
                free &= (xy[:, 0] - f.x) ** 2 + (xy[:, 1] - f.y) ** 2 > footprint_radius(f, 1.5) ** 2
            veg = np.array([world.plan.in_vegetation(x, y) for x, y in xy[free]], bool)
            nt = prov.nontrav_layer()[kn][free]
            veg_vals.append(nt[veg]), ground_vals.append(nt[~veg])
        if term or trunc:
            break
    near = np.array([course.distance_to_centreline(np.array([[f.x, f.y]]))[0] <= course.half_width + 2 for f in obst])
    env.close()
    return {"best": best[seen], "near": near[seen], "veg": np.concatenate(veg_vals), "ground": np.concatenate(ground_vals)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 3])
    ap.add_argument("--steps", type=int, default=450)
    ap.add_argument("--provider", default="metaverse_static")
    ap.add_argument("--thresholds", type=float, nargs="+", default=[0.2, 0.3, 0.4, 0.5, 0.6, 0.7])
    ap.add_argument("--provider-options", type=json.loads, default={}, help="the provider's keyword arguments, JSON")
    args = ap.parse_args()
    torch.set_num_threads(1)
    runs = [survey(s, args.steps, args.provider, args.provider_options) for s in args.seeds]
    best = np.concatenate([r["best"] for r in runs])
    near = np.concatenate([r["near"] for r in runs])
    veg, ground = np.concatenate([r["veg"] for r in runs]), np.concatenate([r["ground"] for r in runs])
    print(f"worlds {args.seeds}: {len(best)} obstacles observed ({near.sum()} near the course); "
          f"{len(veg)} vegetation and {len(ground)} other on-course cell observations\n")
    print("| threshold | obstacles detected | near-course obstacles detected | on-course vegetation flagged | "
          "on-course ground flagged |\n|---|---|---|---|---|")
    for p in args.thresholds:
        print(f"| {p:.1f} | {np.mean(best >= p):.2f} | {np.mean(best[near] >= p):.2f} | {np.mean(veg >= p):.3f} | "
              f"{np.mean(ground >= p):.4f} |")


if __name__ == "__main__":
    main()

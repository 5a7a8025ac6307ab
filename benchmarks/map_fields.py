"""What SMPPI's running cost reads from each map along the same drive: the Stable field ahead of
the car and the share of lethal cells, per cost-map provider, side by side.

    .venv/bin/python benchmarks/map_fields.py [--preset evaluation] [--seed 1000] [--steps 80]
                                              [--skip 20] [--providers metaverse_static baseline pointwise]

Each provider drives the same world with the same pure-pursuit driver on the observed path (the
map does not steer it). For every step after ``--skip``, on the observed cells of the half of the
map ahead of the car, with the controller's own reading of the observation (uint8 / 255 and the
map's contract, ``CostConfig.for_map``, and the running cost's own rule,
``controllers.costs.stable_and_lethal``): the mean of the Stable field (mean cost / cost_scale, in
[0, 1]; eq. 4's Stable term before its weight) and the share of lethal cells before inflation
(uncertain, or costly enough to be an obstacle, as the learned maps mark non-traversable cells).
Printed as a markdown table, means over the steps.
"""
from __future__ import annotations

import argparse

import gymnasium as gym
import numpy as np
import torch

import offroad_env  # noqa: F401
from controllers.costs import CostConfig, stable_and_lethal
from controllers.pure_pursuit import pure_pursuit_action
from offroad_env import env_preset


def fields(provider: str, preset: str, seed: int, steps: int, skip: int) -> dict[str, float]:
    env = gym.make("OffRoad-v0", config=env_preset(preset).with_overrides(provider=provider))
    obs, _ = env.reset(seed=seed)
    cc = CostConfig.for_map(env.unwrapped.cost_map_contract)
    wheelbase = env.unwrapped.world.config.vehicle.wheelbase
    rows = []
    for k in range(steps):
        obs, _, term, trunc, _ = env.step(pure_pursuit_action(obs, wheelbase=wheelbase, longitudinal=-0.4))
        if term or trunc:
            break
        if k < skip:
            continue
        cm = torch.from_numpy(obs["cost_map"]).float()  # as the controller reads it: uint8 / 255
        if obs["cost_map"].dtype == np.uint8:
            cm.div_(255.0)
        stable, lethal, known = stable_and_lethal(cc, cm)
        sel = torch.zeros_like(lethal)
        sel[: cm.shape[1] // 2] = True  # rows ahead of the car (docs/INTERFACES.md)
        if known is not None:
            sel &= known
        rows.append((float(stable[sel].mean()), float(lethal[sel].float().mean())))
    env.close()
    r = np.asarray(rows, np.float64).mean(axis=0)
    return {"stable": float(r[0]), "lethal": float(r[1]), "steps": len(rows)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--preset", default="evaluation")
    ap.add_argument("--seed", type=int, default=1000)
    ap.add_argument("--steps", type=int, default=80)
    ap.add_argument("--skip", type=int, default=20, help="first steps left out (the map fills)")
    ap.add_argument("--providers", nargs="+", default=["metaverse_static", "baseline", "pointwise"])
    a = ap.parse_args()
    torch.set_num_threads(1)
    print("| provider | steps | Stable field ahead (mean) | lethal cells ahead |\n|---|---|---|---|")
    for p in a.providers:
        f = fields(p, a.preset, a.seed, a.steps, a.skip)
        print(f"| {p} | {f['steps']} | {f['stable']:.3f} | {f['lethal']:.4f} |")


if __name__ == "__main__":
    main()

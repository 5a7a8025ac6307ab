"""The eq. 1 cost of the adaptation scene's three bump types, driven at fixed speeds.

    python benchmarks/adaptation_bump_costs.py --speeds 4 7 --seed 0

Drives one lap attempt of ``OffRoad-adaptation-v0`` (privileged map, pure pursuit at a constant speed
command) and prints, per wavelet, the mean eq. 1 cost of the IMU samples taken in the regions of each
bump type (hard, soft, springy: ``offroad_env.sim.terrain.ADAPTATION_BUMP_PARAMS``) and the soft /
hard and springy / hard ratios. The adaptation benchmark needs the types to differ at equal speed.
"""
from __future__ import annotations

import argparse
from typing import Sequence

import gymnasium as gym
import numpy as np

import offroad_env  # noqa: F401  (registers the ids)
from controllers.pure_pursuit import pure_pursuit_action
from traversability.labels import CostConfig, cost_from_imu


def bump_type_costs(speed: float, seed: int, wavelets: Sequence[str], lead_s: float = 5.0) -> dict[str, list[float]]:
    """Mean cost per bump type (hard, soft, springy) [label units] for each wavelet."""
    env = gym.make("OffRoad-adaptation-v0", provider="privileged")
    try:
        obs, _ = env.reset(seed=seed)
        world, records = env.unwrapped.world, []
        advance = world.advance

        def recording(*args, **kwargs):
            rec = advance(*args, **kwargs)
            records.append(rec)
            return rec
        world.advance = recording
        command = 2 * speed / world.config.vehicle.max_speed - 1
        for _ in range(int(300 / speed / 0.1)):
            obs, _, term, trunc, _ = env.step(pure_pursuit_action(obs, longitudinal=command))
            if term or trunc:
                break
        imu = np.concatenate([r.imu for r in records])
        poses = np.concatenate([r.poses for r in records])
        kind = np.array([world.plan.region_at(x, y).index % 3 for x, y in poses[:, 1:3]])
        skip = int(lead_s * world.config.imu.rate)
        out = {}
        for w in wavelets:
            _, c = cost_from_imu(imu, CostConfig(wavelet=w))
            out[w] = [float(c[skip:][kind[skip:] == i].mean()) for i in range(3)]
        return out
    finally:
        env.close()


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--speeds", type=float, nargs="+", default=[4.0, 7.0], help="m/s")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--wavelets", nargs="+", default=["cmor0.5-1.0", "morl"])
    a = ap.parse_args(argv)
    print("| speed [m/s] | wavelet | hard | soft / hard | springy / hard |\n|---|---|---|---|---|")
    for v in a.speeds:
        for w, (hard, soft, springy) in bump_type_costs(v, a.seed, a.wavelets).items():
            print(f"| {v:g} | {w} | {hard:.2f} | {soft / hard:.2f} | {springy / hard:.2f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""A rock and a grass tuft of the same height, cast by the simulator's LiDAR, through a checkpoint's
non-traversability output.

    .venv/bin/python benchmarks/nontrav_rock_tuft.py [--weights traversability/weights/metaverse_cpu.pt]
                                                     [--height 1.0] [--distances 6 10 15 20]

Each scene is a flat Bullet world with one body group straight ahead (1 m to the left of the
axis): a rock (the world's cap, radii 0.7 x 0.6 m, sunk 0.1 m) or a tuft (seven vertical stems of
5-8 cm radius around the spot, 0.5 m spread). The LiDAR is the env's default (32 beams, 0.9 deg of
azimuth), mounted as on the vehicle, whose frame origin stands 0.65 m above the ground. Printed per
distance: the highest probability on the observed cells within 1.6 m of the spot and how many of
those cells reach the map's threshold.
"""
from __future__ import annotations

import argparse

import numpy as np
import pybullet as pb
import torch

from offroad_env.sim.bodies import feature_shape
from offroad_env.sim.config import LidarConfig
from offroad_env.sim.sensors import Lidar
from offroad_env.sim.terrain_types import FeatureSpec
from traversability.model.checkpoint import load_checkpoint
from traversability.model.config import NONTRAV_THRESHOLD

VEHICLE_Z = 0.65  # m, the vehicle frame's origin above flat ground (the collected clouds' ground at z = -0.65)


def bodies(kind: str, x: float, y: float, height: float, rng: np.random.Generator) -> list[FeatureSpec]:
    if kind == "rock":
        return [FeatureSpec("cap", x, y, 0.0, 0.3, (0.7, 0.6, height), 0, "obstacle", 0.1)]
    return [FeatureSpec("cylinder", x + rng.normal(0, 0.5), y + rng.normal(0, 0.5), 0.0, 0.0,
                        (rng.uniform(0.05, 0.08), height), 0, "vegetation") for _ in range(7)]


def scene_cloud(kind: str, x: float, y: float, height: float, seed: int) -> np.ndarray:
    """One LiDAR sweep (vehicle frame) of a flat world holding a rock or a tuft at (x, y)."""
    client = pb.connect(pb.DIRECT)
    try:
        pb.createMultiBody(0, pb.createCollisionShape(pb.GEOM_PLANE, physicsClientId=client), physicsClientId=client)
        rng = np.random.default_rng(seed)
        for f in bodies(kind, x, y, height, rng):
            shape, dz = feature_shape(client, f)
            pb.createMultiBody(0, shape, basePosition=[f.x, f.y, dz],
                               baseOrientation=pb.getQuaternionFromEuler([0, 0, f.yaw]), physicsClientId=client)
        return Lidar(client, LidarConfig()).scan(np.array([0.0, 0.0, VEHICLE_Z]), np.eye(3), rng)
    finally:
        pb.disconnect(client)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--weights", default="traversability/weights/metaverse_cpu.pt")
    ap.add_argument("--height", type=float, default=1.0, help="m, of the rock and of the stems")
    ap.add_argument("--distances", type=float, nargs="+", default=[6.0, 10.0, 15.0, 20.0], help="m ahead")
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()
    torch.set_num_threads(1)
    model, _ = load_checkpoint(a.weights)
    xc, yc = model.cfg.grid.cell_centres()
    X, Y = np.meshgrid(xc, yc, indexing="ij")
    print(f"| distance [m] | rock: max prob | rock: cells >= {NONTRAV_THRESHOLD} | tuft: max prob | tuft: cells >= {NONTRAV_THRESHOLD} |")
    print("|---|---|---|---|---|")
    for d in a.distances:
        row = [f"{d:.0f}"]
        for kind in ("rock", "tuft"):
            pred = model.predict([scene_cloud(kind, d, 1.0, a.height, a.seed)], [5.0])
            prob = pred.nontrav_prob[0].numpy()
            near = (np.hypot(X - d, Y - 1.0) < 1.6) & pred.occupied[0].numpy()
            row += [f"{prob[near].max():.2f}", str(int((prob[near] >= NONTRAV_THRESHOLD).sum()))]
        print("| " + " | ".join(row) + " |")


if __name__ == "__main__":
    main()

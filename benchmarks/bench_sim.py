"""Simulator speed: world build, physics, LiDAR (vs a plain rayTestBatch of the same rays).

    python benchmarks/bench_sim.py [--repeats 7]

Goals: world build <= 5 s; default scan <= 40 ms; 0.1 s of simulated time <= 5 ms of
physics. Figures go into docs/PERFORMANCE.md.
"""

from __future__ import annotations

import argparse

import numpy as np
import pybullet as pb

from _timing import median_seconds

from offroad_env.sim.config import SimConfig
from offroad_env.sim.sensors import MAX_RAYS_PER_CALL
from offroad_env.sim.vehicle import VehicleCommand
from offroad_env.sim.world import World


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--repeats", type=int, default=7)
    args = parser.parse_args()
    cfg = SimConfig()
    worlds: list[World] = []
    build = median_seconds(lambda: worlds.append(World(cfg, seed=len(worlds))), repeats=3, warmup=0)
    for w in worlds[1:]:
        w.close()
    world = worlds[0]
    rng = np.random.default_rng(0)
    for _ in range(20):
        world.advance(VehicleCommand(0.0, 8.0), 0.1, rng)

    physics = median_seconds(lambda: world.advance(VehicleCommand(0.05, 8.0), 0.1, rng), args.repeats * 3)
    steps_per_call = int(round(0.1 * cfg.physics_rate))
    bare = median_seconds(lambda: [pb.stepSimulation(physicsClientId=world.client) for _ in range(steps_per_call)],
                          args.repeats * 3)

    scan = median_seconds(lambda: world.scan(rng), args.repeats)
    state = world.vehicle_state()
    origin = state.position + state.rotation @ world.lidar.mount
    ends = origin + (world.lidar.directions @ state.rotation.T) * cfg.lidar.max_range
    origins = np.broadcast_to(origin, ends.shape).copy()

    def plain() -> None:
        for s in range(0, len(ends), MAX_RAYS_PER_CALL):
            pb.rayTestBatch(origins[s:s + MAX_RAYS_PER_CALL], ends[s:s + MAX_RAYS_PER_CALL],
                            numThreads=cfg.num_threads, physicsClientId=world.client)

    plain_t = median_seconds(plain, args.repeats)
    n = cfg.lidar.n_rays
    lidar = world.lidar
    if lidar.ground is not None:  # the scan's two parts: the base ground in numpy, the rest in Bullet
        dirs = lidar.directions @ state.rotation.T
        ground_t = median_seconds(lambda: lidar.ground.fractions(origin, dirs, cfg.lidar.max_range), args.repeats)
        rays, short, _ = lidar.bullet_rays(origin, dirs, lidar.ground.fractions(origin, dirs, cfg.lidar.max_range))
        rest_t = median_seconds(lambda: lidar.cast(rays, short, client=lidar.sweep_client), args.repeats)
        print(f"lidar parts: base ground in numpy {ground_t * 1e3:.1f} ms, features in Bullet (rays ending at the "
              f"ground) {rest_t * 1e3:.1f} ms")
    print(f"world build (default, {cfg.terrain.size:.0f} m, {len(world.plan.features)} bodies): {build:.2f} s")
    print(f"physics: {physics * 1e3:.2f} ms per 0.1 s simulated ({steps_per_call} steps, "
          f"{steps_per_call / physics:.0f} steps/s incl. vehicle, sensors, bookkeeping); "
          f"bare stepSimulation {bare * 1e3:.2f} ms ({steps_per_call / bare:.0f} steps/s); ratio {physics / bare:.2f}")
    print(f"lidar: {scan * 1e3:.1f} ms per default scan of {n} rays ({n / scan / 1e6:.3f} M rays/s); "
          f"plain rayTestBatch of the same rays {plain_t * 1e3:.1f} ms ({n / plain_t / 1e6:.3f} M rays/s); "
          f"ratio {scan / plain_t:.2f}")
    world.close()


if __name__ == "__main__":
    main()

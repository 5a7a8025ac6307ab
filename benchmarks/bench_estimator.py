"""State-estimator accuracy on rough and unpaved ground, driven by the data-collection driver.

    python benchmarks/bench_estimator.py [--seeds 1 2] [--steps 600]

Prints the median / 99th percentile / max of the EKF's position [m], yaw [rad] and speed [m/s]
errors against ground truth and its time per control period, fed as OffRoad-v0 feeds it (the IMU integrated sample by sample with
the AHRS attitude, wheel odometry, the gated no-slide pseudo-measurement, GNSS position and
velocity), and, as baselines in the same run, with the body rates and forces unlevelled, without
the no-slide pseudo-measurement and without the GNSS velocity. ``--lateral-accel 4`` drives the
curves twice as hard as the collection does (the car slides, as SMPPI's does at 8-10 m/s).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from offroad_env.sim.config import SimConfig, TerrainConfig
from offroad_env.sim.estimator import PlanarEkf
from offroad_env.sim.world import World
from offroad_env.collect.driver import CollectionDriver, DriverConfig


def run(seed: int, steps: int, use_velocity: bool, attitude: bool = True, lateral_accel: float = 2.0,
        no_slide: bool = True) -> np.ndarray:
    cfg = SimConfig(terrain=TerrainConfig(classes=("rough", "unpaved")))
    errors = []
    with World(cfg, seed) as world:
        rng = np.random.default_rng(seed)
        driver = CollectionDriver(world, np.random.default_rng(seed), DriverConfig(max_lateral_accel=lateral_accel))
        s = world.vehicle_state()
        ekf = PlanarEkf(lever_arm=cfg.vehicle.wheelbase / 2)
        ekf.reset(np.array([s.position[0], s.position[1], s.yaw, 0.0, 0.0]))
        for _ in range(steps):
            rec = world.advance(driver.command(0.1), 0.1, rng)
            gnss, gnss_velocity = world.read_gnss(rng), world.read_gnss_velocity(rng)
            t0 = time.perf_counter()
            ekf.propagate_imu(rec.imu, rec.poses, 0.01, attitude=attitude)
            ekf.correct(rec.wheel_speed, gnss, gnss_velocity if use_velocity else None, no_slide=no_slide)
            e = ekf.state
            elapsed = time.perf_counter() - t0
            s = world.vehicle_state()
            errors.append([np.hypot(*(e[:2] - s.position[:2])), abs((e[2] - s.yaw + np.pi) % (2 * np.pi) - np.pi),
                           abs(e[3] - s.forward_speed), elapsed * 1e3])
            if driver.check(rec, s):
                break
    return np.asarray(errors)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--seeds", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--steps", type=int, default=600)
    parser.add_argument("--lateral-accel", type=float, default=2.0,
                        help="m/s^2, the driver's curve-speed cap (the collection's 2; higher drives harder and slides)")
    args = parser.parse_args()
    variants = (("EKF as in OffRoad-v0", True, True, True), ("the same, IMU unlevelled", True, False, True),
                ("the same, without the no-slide update", True, True, False),
                ("the same, without GNSS velocity", False, True, True))
    for name, use_velocity, attitude, no_slide in variants:
        err = np.concatenate([run(s, args.steps, use_velocity, attitude, args.lateral_accel, no_slide)
                              for s in args.seeds])
        p50, p99 = np.percentile(err, [50, 99], axis=0)
        print(f"{name:40s} n={len(err)}  position p50 {p50[0]:.2f} p99 {p99[0]:.2f} max {err[:, 0].max():.2f} m | "
              f"yaw p50 {p50[1]:.3f} p99 {p99[1]:.3f} rad | speed p50 {p50[2]:.2f} p99 {p99[2]:.2f} "
              f"max {err[:, 2].max():.2f} m/s | filter {np.median(err[:, 3]):.2f} ms a period (median)")


if __name__ == "__main__":
    main()

"""Environment speed: env steps/s of each registered id, reset times.

    python benchmarks/bench_env.py [--steps 100]

Goals: OffRoad-fast-v0 >= 200 steps/s; OffRoad-learned-fast-v0 >= 30 steps/s on one core (pin it: taskset -c 0);
OffRoad-v0 (elevation provider) >= 15 steps/s;
a reset that reuses the built world <= 0.5 s. Baseline in the same process: the bare
``World.advance`` of one control period (physics only), so the ratio shows what the env adds.
"""

from __future__ import annotations

import argparse
import statistics
import time

import gymnasium as gym
import numpy as np

from _timing import drive_step_seconds, median_seconds

import offroad_env  # noqa: F401
from offroad_env.sim.vehicle import VehicleCommand


def steps_per_second(env: gym.Env, steps: int, rng: np.random.Generator) -> float:
    """Median over 3 drives of ``steps`` random-steering steps of steps / (sum of step times)."""
    def action(_obs) -> np.ndarray:
        return np.array([rng.uniform(-0.2, 0.2), 0.0], np.float32)

    return statistics.median(steps / sum(drive_step_seconds(env, action, steps).times) for _ in range(3))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--steps", type=int, default=100)
    args = parser.parse_args()
    rng = np.random.default_rng(0)
    for env_id in ("OffRoad-fast-v0", "OffRoad-learned-fast-v0", "OffRoad-v0", "OffRoad-adaptation-v0"):
        env = gym.make(env_id)
        t0 = time.perf_counter()
        env.reset(seed=0)
        first = time.perf_counter() - t0
        reuse = median_seconds(lambda: env.reset(), repeats=5)
        rate = steps_per_second(env, args.steps, rng)
        world = env.unwrapped.world
        period = 1.0 / env.unwrapped.config.control_rate
        bare = median_seconds(lambda: world.advance(VehicleCommand(0.0, 5.0), period, rng), repeats=20)
        print(f"{env_id:24s} {rate:7.1f} steps/s  (bare physics {1 / bare:7.1f} periods/s, ratio {1 / bare / rate:.2f}x)"
              f"  first reset {first:.2f} s  reuse reset {reuse * 1e3:.0f} ms")
        env.close()
    env = gym.make("OffRoad-v0", world_mode="new")
    env.reset(seed=0)
    new = median_seconds(lambda: env.reset(), repeats=3, warmup=0)
    print(f"OffRoad-v0 world_mode='new': {new:.2f} s per reset (a new world each time)")
    env.close()


if __name__ == "__main__":
    main()

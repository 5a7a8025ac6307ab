"""How often the simulated drive spins a wheel: the wheels' surface speed against the chassis.

The vehicle applies one drive torque to all four wheels (a PI speed controller on the chassis
speed, torque-limited; ``offroad_env/sim/vehicle.py``); without traction control
(``--vehicle-options '{"traction_control": false}'``) a wheel that is unloaded, airborne or on
low-friction ground spins up. Two measurements:

* ``--launch``: from each world's reset, a straight full-throttle command (``a = (0, 1)``) for 2 s,
  no controller: the yaw the car picks up with no steering, its direction of motion, its speed
  and the largest wheel surface speed [m/s] (wheel rate x radius) seen.
* the default: one navigation trial per world in process (``_replay.replay_trial``: SMPPI, K =
  5000, the shipped ensemble, ``--overlap --planner inline``), and the share of its control steps
  at which some wheel's surface speed exceeds the chassis's forward speed by more than 2 and 5 m/s.

    .venv/bin/python benchmarks/wheel_slip.py --launch --preset default --seeds 0 2 4 9 [--vehicle-options JSON]
    .venv/bin/python benchmarks/wheel_slip.py --provider metaverse --preset default --seeds 0 4 --steps 400
"""
from __future__ import annotations

import argparse
import math

import gymnasium as gym
import numpy as np

import offroad_env  # noqa: F401  (registers the envs)
from _replay import add_replay_arguments, replay_options, replay_trial, wrap_angle


def wheel_surface_speeds(env: gym.Env) -> tuple[float, np.ndarray]:
    """(chassis forward speed [m/s], the four wheels' rate x radius [m/s]) of an OffRoad env."""
    world = env.unwrapped.world
    rates = np.asarray(world.vehicle.wheel_rates())
    return world.vehicle_state().forward_speed, rates * world.config.vehicle.wheel_radius


class SlipRecorder(gym.Wrapper):
    """Records (forward speed, largest wheel surface speed - forward speed) after each step."""

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        self.rows: list[tuple[float, float]] = []

    def step(self, action):
        out = self.env.step(action)
        v, wheels = wheel_surface_speeds(self.env)
        self.rows.append((v, float(np.max(wheels) - v)))
        return out


def launch(preset: str, seed: int, vehicle_options: dict, seconds: float = 2.0) -> dict[str, float]:
    """A straight full-throttle command from ``seed``'s reset (``vehicle_options``: VehicleConfig
    fields over the preset's) for ``seconds`` s, no controller."""
    env = gym.make("OffRoad-v0", preset=preset)
    try:
        env.reset(seed=seed, options={"vehicle": vehicle_options} if vehicle_options else None)
        world = env.unwrapped.world
        s0 = world.vehicle_state()
        p0, yaw0, spin = s0.position[:2].copy(), s0.yaw, 0.0
        for _ in range(int(round(seconds / 0.1))):
            env.step(np.array([0.0, 1.0], dtype=np.float32))
            spin = max(spin, float(np.max(wheel_surface_speeds(env)[1])))
        s = world.vehicle_state()
        d = s.position[:2] - p0
        return {"yaw": wrap_angle(s.yaw - yaw0), "direction": wrap_angle(math.atan2(d[1], d[0]) - yaw0),
                "speed": s.forward_speed, "distance": float(np.hypot(*d)), "wheel_max": spin}
    finally:
        env.close()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--launch", action="store_true", help="open-loop straight launches instead of trials")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 4])
    add_replay_arguments(ap, provider="metaverse", steps=400)
    ap.set_defaults(preset="default")
    a = ap.parse_args()
    if a.launch:
        print("| world | yaw after 2 s [rad] | direction of motion [rad] | speed [m/s] | distance [m] | largest wheel surface speed [m/s] |\n"
              "|---|---|---|---|---|---|")
        for seed in a.seeds:
            r = launch(a.preset, seed, a.vehicle_options)
            print(f"| {seed} | {r['yaw']:+.3f} | {r['direction']:+.3f} | {r['speed']:.2f} | {r['distance']:.2f} | {r['wheel_max']:.1f} |")
        return
    print("| world | ended by | progress [m] | steps | steps with a wheel > 2 m/s faster than the chassis | > 5 m/s | in the first 30 steps > 5 m/s |\n"
          "|---|---|---|---|---|---|---|")
    for seed in a.seeds:
        s, rec = replay_trial(a.provider, seed, SlipRecorder, **replay_options(a))
        slip = np.asarray(rec.rows, dtype=float).reshape(-1, 2)[:, 1]
        if slip.size == 0:
            print(f"| {seed} | {s['ended_by']} | {s['progress_m']:.1f} | 0 | - | - | - |")
            continue
        print(f"| {seed} | {s['ended_by']} | {s['progress_m']:.1f} | {len(slip)} | {np.mean(slip > 2):.3f} | "
              f"{np.mean(slip > 5):.3f} | {int(np.sum(slip[:30] > 5))} |")


if __name__ == "__main__":
    main()

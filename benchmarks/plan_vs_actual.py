"""Closed-loop check of the dynamics model: what the chosen plan predicted against what the car did.

    .venv/bin/python benchmarks/plan_vs_actual.py --provider privileged --seed 9 --controller-seed 100
                                                  [--steps 70] [--lookahead 5] [--print-from 0]
                                                  [--preset evaluation] [--samples 5000]

Replays one lap attempt of ``examples/smppi_offroad.py`` (same controller, same seeds, so the
same trajectory) and, for every step k, compares the softmax-weighted mean of the sampled
rollouts ``lookahead`` steps ahead (vehicle frame of step k: forward x, left y, yaw change,
speed) with the true motion over the same time (true poses of the simulator, expressed in the
true frame of step k).  Large gaps show where the model mispredicts in closed loop, e.g. when
the car slides.  Prints one row per step and the median / max absolute gaps.
"""
from __future__ import annotations

import argparse
import math

import gymnasium as gym
import numpy as np
import torch

from experiments import AttemptSpec, controller_for, make_env


def true_pose(env: gym.Env) -> np.ndarray:
    vs = env.unwrapped.world.vehicle_state()
    return np.array([vs.position[0], vs.position[1], vs.yaw], dtype=np.float64)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--provider", default="privileged")
    ap.add_argument("--preset", default=None, help="env preset (e.g. evaluation: the navigation table's scene)")
    ap.add_argument("--samples", type=int, default=5000, help="SMPPI samples K")
    ap.add_argument("--dynamics", choices=("ensemble", "bicycle"), default="ensemble")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--controller-seed", type=int, default=None, help="default: --seed (as the example)")
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--lookahead", type=int, default=5, help="control steps ahead to compare")
    ap.add_argument("--print-from", type=int, default=0, help="first step whose row is printed")
    args = ap.parse_args()
    torch.set_num_threads(1)
    attempt = AttemptSpec(preset=args.preset, provider=args.provider, seed=args.seed,
                          controller_seed=args.controller_seed, dynamics=args.dynamics, samples=args.samples)
    env = make_env(attempt)
    try:
        ctl = controller_for(env, attempt)
        obs, info = env.reset(seed=args.seed)
        ctl.reset()
        poses, preds, actions = [true_pose(env)], [], []
        h = args.lookahead
        for _ in range(args.steps):
            a = ctl.act(obs)
            w, states = ctl.optimizer.last_weights, ctl.optimizer.last_states
            if w is None:  # fallback step: no weighted plan
                preds.append(np.full(4, np.nan))
            else:
                preds.append((w[None, :, None] * states[h - 1:h]).sum(1)[0].numpy())
            actions.append(a)
            obs, _, terminated, truncated, info = env.step(a)
            poses.append(true_pose(env))
            if terminated or truncated:
                break
    finally:
        env.close()  # the world and, with the learned map, its adaptation worker
    ended = [k for k in ("lap_complete", "off_course", "rollover", "collision") if info.get(k)] or ["running"]
    print(f"{len(actions)} steps, ended by {ended}; gaps of the plan's {h * 0.1:.1f} s prediction")
    print("step | action steer, speed | predicted x, y, dyaw, v | actual x, y, dyaw, v")
    gaps = []
    for k in range(len(actions) - h):
        p0, ph = poses[k], poses[k + h]
        c, s = math.cos(p0[2]), math.sin(p0[2])
        d = ph[:2] - p0[:2]
        actual = np.array([c * d[0] + s * d[1], -s * d[0] + c * d[1],
                           (ph[2] - p0[2] + math.pi) % (2 * math.pi) - math.pi,
                           float(np.linalg.norm(poses[k + h][:2] - poses[k + h - 1][:2])) / 0.1])
        gaps.append(np.abs(preds[k] - actual))
        if k >= args.print_from:
            pr = preds[k]
            print(f"{k:4d} | {actions[k][0]:+.2f} {actions[k][1]:+.2f} | {pr[0]:5.2f} {pr[1]:+5.2f} {pr[2]:+.3f} "
                  f"{pr[3]:5.2f} | {actual[0]:5.2f} {actual[1]:+5.2f} {actual[2]:+.3f} {actual[3]:5.2f}")
    g = np.array(gaps)
    print("median |gap| x, y, dyaw, v:", np.round(np.nanmedian(g, 0), 3), " max:", np.round(np.nanmax(g, 0), 3))


if __name__ == "__main__":
    main()

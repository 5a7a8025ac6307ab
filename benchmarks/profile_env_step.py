"""Where one OffRoad-v0 step spends its time, per piece, before and after a change.

    .venv/bin/python benchmarks/profile_env_step.py [--steps 150] [--cpu 1] [--rows bullet numpy ...]

Each row drives OffRoad-v0 (the online-adapted METAVerse map, seed 0) for ``--steps`` steps with
the same pure-pursuit driver on the observed path, pinned to one CPU (``--cpu``; the adaptation
worker thread shares it), and times the pieces of ``env.step`` by wrapping them: the LiDAR sweep,
the physics of one control period, the map network (pillars, U-Net, heads), the fusion into the
rolling raster, the reward's streaming wavelet cost, and the rest.  Rows (all in one process):

- ``bullet``: the LiDAR cast entirely by Bullet (``SimConfig.numpy_ground_rays=False``), 10 Hz
- ``numpy``: the base ground intersected in numpy (the default), 10 Hz
- ``numpy-5hz``: the same with one sweep every 2 steps
- ``learned-fast``: OffRoad-learned-fast-v0's settings (2.5 Hz sweeps, 100 Hz physics, rms cost)

``--keep-freed-memory off`` builds the maps without :mod:`traversability.process_memory`'s
allocator setting (on by default); the setting is process-wide once made, so compare the two in
separate runs, one after the other.

Reported: mean ms per step of each piece (over the steps after ``--warmup``), the whole step's
median and mean, steps/s, and each row's mean step time as a ratio of the first row's.
"""
from __future__ import annotations

import argparse
import time
from collections import defaultdict
from dataclasses import replace

import gymnasium as gym
import numpy as np
import torch

from _process import add_process_options, apply_process_options
from _timing import drive_step_seconds

import offroad_env  # noqa: F401
from controllers.pure_pursuit import pure_pursuit_action
from offroad_env import env_preset

ROWS = ("bullet", "numpy", "numpy-5hz", "learned-fast")


def config_for(row: str, keep_freed_memory: bool = True):
    if row == "learned-fast":
        cfg = env_preset("learned-fast").with_overrides(world_mode="reuse")
    else:
        base = env_preset("default")
        sim = replace(base.sim, numpy_ground_rays=row != "bullet")
        if row == "numpy-5hz":
            sim = replace(sim, lidar=replace(sim.lidar, rate=5.0))
        cfg = base.with_overrides(sim=sim)
    return cfg.with_overrides(provider_options={**dict(cfg.provider_options or {}), "keep_freed_memory": keep_freed_memory})


def timed(obj, name: str, bucket: dict, key: str) -> None:
    fn = getattr(obj, name)

    def wrapper(*a, **k):
        t0 = time.perf_counter()
        try:
            return fn(*a, **k)
        finally:
            bucket[key] += time.perf_counter() - t0

    setattr(obj, name, wrapper)


def run(row: str, steps: int, warmup: int, seed: int, keep_freed_memory: bool = True) -> dict:
    env = gym.make("OffRoad-v0", config=config_for(row, keep_freed_memory))
    obs, _ = env.reset(seed=seed)
    u = env.unwrapped
    acc: dict = defaultdict(float)
    timed(u.world, "scan", acc, "LiDAR sweep")
    timed(u.world, "advance", acc, "physics (one control period)")
    timed(u.provider.adapter, "predict", acc, "map network (pillars, U-Net, heads)")
    timed(u.provider, "_fuse", acc, "fusion into the raster")
    timed(u, "_experienced_cost", acc, "reward cost (wavelet / rms)")
    obs = drive_step_seconds(env, pure_pursuit_action, warmup, obs=obs).obs
    acc.clear()
    times = drive_step_seconds(env, pure_pursuit_action, steps - warmup, obs=obs).times
    env.close()
    n = len(times)
    t = np.asarray(times) * 1e3
    pieces = {key: 1e3 * v / n for key, v in acc.items()}
    pieces["rest (EKF, course, observation, adaptation bookkeeping)"] = float(t.mean()) - sum(pieces.values())
    return {"row": row, "median_ms": float(np.median(t)), "mean_ms": float(t.mean()), "pieces": pieces}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--steps", type=int, default=150)
    ap.add_argument("--warmup", type=int, default=10)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--rows", nargs="+", default=list(ROWS), choices=ROWS)
    add_process_options(ap, "the map, MetaverseMapConfig.keep_freed_memory", threads=None)
    args = ap.parse_args()
    apply_process_options(args, keep_memory_here=False)  # the map makes it, as configured
    results = [run(r, args.steps, args.warmup, args.seed, args.keep_freed_memory == "on") for r in args.rows]
    keys = list(dict.fromkeys(k for r in results for k in r["pieces"]))
    print("| piece (mean ms / step) | " + " | ".join(r["row"] for r in results) + " |")
    print("|---|" + "---|" * len(results))
    for k in keys:
        print(f"| {k} | " + " | ".join(f"{r['pieces'].get(k, 0.0):.1f}" for r in results) + " |")
    print("| **whole step, median** | " + " | ".join(f"{r['median_ms']:.1f}" for r in results) + " |")
    print("| **whole step, mean** | " + " | ".join(f"{r['mean_ms']:.1f}" for r in results) + " |")
    print("| steps/s (1 / mean) | " + " | ".join(f"{1e3 / r['mean_ms']:.1f}" for r in results) + " |")
    base = results[0]["mean_ms"]
    print(f"| x {results[0]['row']} | " + " | ".join(f"{r['mean_ms'] / base:.2f}" for r in results) + " |")


if __name__ == "__main__":
    main()

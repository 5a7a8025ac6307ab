"""One lap attempt of a trained Stable-Baselines3 policy, scored as :func:`experiments.run_attempt`
scores SMPPI: the same world for the same reset seed and preset, the same physics, a lap without
leaving the course, colliding or rolling over, the env's stall rule; on the cost map the policy
was trained on (64 x 64 at 0.5 m, the training envs' map).
"""
from __future__ import annotations

import time
from pathlib import Path

import gymnasium as gym
import numpy as np

import offroad_env
from traversability.atomic import atomic_path, atomic_write_json

from .attempt import file_digests, sim_config_digest


def load_policy(path: str | Path):
    """A saved PPO or SAC policy (told apart by the file name), on the CPU."""
    from stable_baselines3 import PPO, SAC

    return (SAC if "sac" in Path(path).name else PPO).load(path, device="cpu")


def drive_policy(model, env: gym.Env, seed: int) -> tuple[dict, list[np.ndarray], list[float]]:
    """One episode of the deterministic policy from ``reset(seed=seed)``: the last ``info``, the
    true (x, y) [m] after each step and each step's max |vertical acceleration| [m/s^2]."""
    obs, info = env.reset(seed=seed)
    trail, accel, done = [], [], False
    while not done:
        action, _ = model.predict(obs, deterministic=True)
        obs, _, term, trunc, info = env.step(action)
        done = term or trunc
        trail.append(info["true_pose"][:2])
        acc = info["motion_step"]["vertical_acc_max"]
        accel.append(acc if np.isfinite(acc) else 0.0)
    return info, trail, accel


def policy_attempt(model_path: str | Path, seed: int, out: str | Path, preset: str = "evaluation",
                   max_steps: int = 1200, stall_seconds: float = 30.0, provider: str = "fast") -> dict:
    """One attempt of the policy at ``model_path`` on world ``seed`` of ``preset`` with the cost map
    ``provider``; writes ``summary.json`` and ``trail.npz`` into ``out`` and returns the summary."""
    import torch

    torch.set_num_threads(1)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    model = load_policy(model_path)
    config = offroad_env.env_preset(preset).with_overrides(
        provider=provider, use_lidar=provider not in ("fast", "privileged"), max_episode_steps=max_steps,
        stall_seconds=stall_seconds, world_mode="reuse")
    env = gym.make("OffRoad-v0", config=config, max_episode_steps=config.max_episode_steps)
    try:
        t0 = time.perf_counter()
        info, trail, accel = drive_policy(model, env, seed)
        wall = time.perf_counter() - t0
        summary = {"success": bool(info.get("success")), "progress_m": float(info["progress"]),
                   "course_length_m": float(info["course_length"]), "steps": len(trail), "wall_s": wall,
                   "ended_by": info["ended_by"], "motion": info["motion_episode"], "provider": provider,
                   "controller": f"sb3:{Path(model_path).name}", "seed": seed, "controller_seed": seed,
                   "preset": preset, "world_seed": env.unwrapped.world.seed,
                   "simulated_s": len(trail) / config.control_rate,
                   "weights": file_digests((str(model_path), *env.unwrapped.provider.weights_files)),
                   "sim_config_sha256": sim_config_digest(config.sim)}
    finally:
        env.close()
    with atomic_path(out / "trail.npz") as tmp:
        np.savez(tmp, xy=np.asarray(trail, np.float32), vertical_acc=np.asarray(accel, np.float32),
                 updates=np.zeros(0, int))
    atomic_write_json(out / "summary.json", summary)
    return summary

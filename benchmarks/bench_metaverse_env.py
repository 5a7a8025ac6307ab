"""OffRoad-v0's step rate per cost-map provider, side by side in one process, and the online
adaptation worker's update rate and delay (docs/PERFORMANCE.md, "The learned map in the env").

    .venv/bin/python benchmarks/bench_metaverse_env.py [--steps 200] [--threads 1] [--seed 0]
                                                       [--providers elevation metaverse_static metaverse metaverse:sync]

Every provider drives the same world (``--seed``) with the same pure-pursuit driver on the
observed path (the map does not steer it, so all providers see the same drive). ``metaverse:sync``
is the online-adapted map with the inner loop inline (``OnlineConfig.mode="sync"``). Reported:
median and mean ms per ``env.step`` (after ``--warmup`` steps), steps/s, the ratio of each
provider's mean step time to the first one's, and for the adapted maps the updates published per
simulated second, the mean delay (s of driving from the newest label an update used to its
publication) and the online MSE against the static map's on the same drive.
"""
from __future__ import annotations

import argparse

import gymnasium as gym
import numpy as np
import torch

from _timing import drive_step_seconds

import offroad_env  # noqa: F401
from controllers.pure_pursuit import pure_pursuit_action
from offroad_env import env_preset


def run(spec: str, steps: int, warmup: int, seed: int) -> dict:
    name, _, mode = spec.partition(":")
    opts = {"online": {"mode": mode}} if mode else {}
    env = gym.make("OffRoad-v0", config=env_preset("default").with_overrides(provider=name, provider_options=opts))
    obs, _ = env.reset(seed=seed)
    times, _, info = drive_step_seconds(env, pure_pursuit_action, steps, obs=obs, on_end="stop")
    env.close()
    t = np.asarray(times[warmup:]) * 1e3
    out = {"provider": spec, "steps": len(times), "median_ms": float(np.median(t)), "mean_ms": float(t.mean()),
           "progress_m": float(info.get("progress", 0.0))}
    ci = info.get("cost_map_info")
    if ci:
        out["online_mse"] = ci["online_mse"]
        a = ci["adaptation"]
        if a:
            ut = np.asarray(a["update_times"])
            span = (ut[-1] - ut[0]) if len(ut) > 1 else float("nan")
            out.update(updates=a["updates_applied"], rejected=a["updates_rejected"], errors=a["worker_errors"],
                       updates_per_sim_s=(len(ut) - 1) / span if len(ut) > 1 else float("nan"),
                       delay_s=a["last_delay_s"], compute_s=a["last_compute_s"])
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--providers", nargs="+", default=["elevation", "metaverse_static", "metaverse", "metaverse:sync"])
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--warmup", type=int, default=10)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    rows = [run(p, args.steps, args.warmup, args.seed) for p in args.providers]
    base = rows[0]["mean_ms"]
    print(f"torch threads {torch.get_num_threads()}, {args.steps} steps, seed {args.seed}\n")
    print("| provider | steps | median ms / step | mean ms / step | steps/s | x first row | online MSE | "
          "updates (rejected) | updates / sim s | delay s | update compute s |\n|---|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        mse = r.get("online_mse")
        print(f"| {r['provider']} | {r['steps']} | {r['median_ms']:.1f} | {r['mean_ms']:.1f} | {1e3 / r['mean_ms']:.1f} | "
              f"{r['mean_ms'] / base:.2f} | {'' if mse is None else f'{mse:.1f}'} | "
              + (f"{r['updates']} ({r['rejected']}) | {r['updates_per_sim_s']:.2f} | {r['delay_s']:.2f} | "
                 f"{r['compute_s']:.2f} |" if "updates" in r else " | | | |"))


if __name__ == "__main__":
    main()

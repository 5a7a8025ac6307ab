"""Aggregate steps/s of N OffRoad envs on the learned map: one process with the maps' network
batched (OffRoadVectorEnv), the same process with each env's network alone, and N SB3
``SubprocVecEnv`` workers each with its own network, measured one after the other in one run.

    .venv/bin/python benchmarks/bench_vector_env.py [--env OffRoad-v0] [--envs 8] [--steps 20] [--repeats 3]

Every form steps the same envs (``--env``'s preset, the online-adapted METAVerse map) with the
same random actions (steering in [-0.3, 0.3], target speed 40-80 % of the maximum); finished envs
reset automatically (time outside the timed steps is not counted: after ``--warmup`` vector
steps, ``--steps`` vector steps are timed, ``--repeats`` times, median reported). Threads follow
docs/PERFORMANCE.md: a worker process has 1 torch and 1 Bullet ray thread; the single process
has 1 Bullet ray thread and ``--torch-threads`` torch threads (default: torch's, one per core).
Run it on an otherwise idle machine: torch's OpenMP threads beside other busy processes slow the
single process down many times.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import time
from dataclasses import replace

import numpy as np

from _timing import sample_seconds

import offroad_env
from offroad_env.vector import OffRoadVectorEnv


def actions(rng: np.random.Generator, n: int) -> np.ndarray:
    return np.column_stack([rng.uniform(-0.3, 0.3, n), rng.uniform(-0.2, 0.6, n)]).astype(np.float32)


def time_steps(step, n: int, warmup: int, steps: int, repeats: int, seed: int) -> list[float]:
    """Aggregate env steps/s of each repeat: ``n * steps`` env steps over their wall time."""
    rng = np.random.default_rng(seed)
    for _ in range(warmup):
        step(actions(rng, n))
    block = lambda: [step(actions(rng, n)) for _ in range(steps)]  # noqa: E731
    return [n * steps / t for t in sample_seconds(block, repeats, warmup=0)]


def in_process(cfg, n: int, batch: bool, a) -> list[float]:
    envs = OffRoadVectorEnv(n, config=cfg.with_overrides(sim=replace(cfg.sim, num_threads=1)), batch_maps=batch,
                            torch_threads=a.torch_threads)
    assert envs.batch_maps == batch, "the maps cannot share a pass (not the learned map?)"
    envs.reset(seed=a.seed)
    try:
        return time_steps(envs.step, n, a.warmup, a.steps, a.repeats, a.seed)
    finally:
        envs.close()


def subprocesses(cfg, n: int, a) -> list[float]:
    from stable_baselines3.common.vec_env import SubprocVecEnv

    options = {**dict(cfg.provider_options), "torch_threads": 1}
    worker_cfg = cfg.with_overrides(provider_options=options, sim=replace(cfg.sim, num_threads=1))
    venv = SubprocVecEnv([lambda: offroad_env.env.OffRoadEnv(config=worker_cfg) for _ in range(n)])
    venv.seed(a.seed)
    venv.reset()

    def step(act):
        venv.step(act)

    try:
        return time_steps(step, n, a.warmup, a.steps, a.repeats, a.seed)
    finally:
        venv.close()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--env", default="OffRoad-v0")
    ap.add_argument("--envs", type=int, default=8)
    ap.add_argument("--steps", type=int, default=20, help="timed vector steps per repeat")
    ap.add_argument("--warmup", type=int, default=3)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--torch-threads", type=int, default=None,
                    help="torch intra-op threads of the single process (default: torch's, one per core)")
    ap.add_argument("--forms", nargs="+", default=["batched", "unbatched", "subproc"],
                    choices=["batched", "unbatched", "subproc"])
    a = ap.parse_args()
    cfg = offroad_env.env_preset(offroad_env.ENV_IDS[a.env])
    out = {"env": a.env, "envs": a.envs, "steps": a.steps, "repeats": a.repeats, "torch_threads": a.torch_threads,
           "cpu": platform.processor() or platform.machine(), "cores": os.cpu_count()}
    for form in a.forms:
        t0 = time.perf_counter()
        rates = (subprocesses(cfg, a.envs, a) if form == "subproc"
                 else in_process(cfg, a.envs, form == "batched", a))
        out[form] = {"steps_per_s": rates, "median": statistics.median(rates), "wall_s": time.perf_counter() - t0}
        print(f"{form}: {statistics.median(rates):.1f} env steps/s (repeats {[round(r, 1) for r in rates]})", flush=True)
    if "subproc" in out:
        for form in ("batched", "unbatched"):
            if form in out:
                out[f"{form}_over_subproc"] = out[form]["median"] / out["subproc"]["median"]
    print(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

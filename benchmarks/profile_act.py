"""Where one ``SMPPIController.act()`` spends its time (kinematic bicycle, K = 5000, T = 40).

    .venv/bin/python benchmarks/profile_act.py [--threads 1] [--repeats 30] [--table]

Times each piece of a control step on the toy course's observation (median of ``--repeats``):
binding the running cost to the observation, the ancillary pure-pursuit plans, the sampling
(with the bare ``randn`` of the same noise as a baseline), the rollout, the summed running cost,
the sample costs and the whole optimiser step; ``--table`` adds the torch profiler's operator
table.  Run it once plainly and once with glibc keeping freed memory
(``MALLOC_MMAP_THRESHOLD_=268435456 MALLOC_TRIM_THRESHOLD_=1073741824``) to see what the CPU
allocator's page faults cost (docs/PERFORMANCE.md, "Controller").
"""
from __future__ import annotations

import argparse

import numpy as np
import torch

from _timing import median_seconds

from controllers.costs import CostConfig, RunningCost
from controllers.dynamics.bicycle import KinematicBicycle
from controllers.smppi import SMPPIConfig
from controllers.smppi_controller import ControllerConfig, SMPPIController
from controllers.toy_course import ToyCourse


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--repeats", type=int, default=30)
    ap.add_argument("--table", action="store_true", help="print the torch profiler's operator table")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    course = ToyCourse.straight_with_blob()
    ccfg = CostConfig(map_resolution=course.map_resolution)
    obs = course.observe(np.zeros(3), 8.0, 0.0, np.zeros(2))
    ctl = SMPPIController(ControllerConfig(smppi=SMPPIConfig(), cost=ccfg), KinematicBicycle(),
                          generator=torch.Generator().manual_seed(0))
    opt = ctl.optimizer
    c = opt.config
    cm, _, path = ctl.parse(obs)
    s0 = torch.tensor([0.0, 0.0, 0.0, 8.0])
    ctl.act(obs)
    a0, cost = opt.a_prev, ctl.last_cost
    A, P = opt._sample(a0)
    states = opt.rollout(s0, A.transpose(1, 2), None)
    pieces = {
        "act() (all of it)": lambda: ctl.act(obs),
        "bind the running cost (RunningCost(...))": lambda: RunningCost(ccfg, cm, path, 3.0, 8.0),
        "ancillary pure-pursuit plans": lambda: ctl.ancillary_plans(path, 8.0, 8.0),
        "sample (noise, clips, saturated integration)": lambda: opt._sample(a0),
        "  baseline: bare torch.randn of the same noise": lambda: torch.randn(c.horizon, 2, c.num_samples),
        "rollout (KinematicBicycle.rollout)": lambda: opt.rollout(s0, A.transpose(1, 2), None),
        "running cost over the rollouts (RunningCost.total)": lambda: cost.total(states),
        "sample costs incl. running cost": lambda: opt.sample_costs(A, P, a0, cost.total(states)),
        "optimiser step (SMPPI.command)": lambda: opt.command(s0, cost.total),
    }
    print(f"torch {torch.__version__}, threads {torch.get_num_threads()}, K = {c.num_samples}, T = {c.horizon}")
    print("\n| piece | ms (median) |\n|---|---|")
    for name, fn in pieces.items():
        print(f"| {name} | {1e3 * median_seconds(fn, repeats=args.repeats, warmup=3):.2f} |")
    if args.table:
        from torch.profiler import ProfilerActivity, profile

        with profile(activities=[ProfilerActivity.CPU]) as prof:
            for _ in range(10):
                ctl.act(obs)
        print(prof.key_averages().table(sort_by="self_cpu_time_total", row_limit=20))


if __name__ == "__main__":
    main()

"""``SMPPIController.act()`` latency with the shipped ensemble: median and p99, K = 5000 and 2000,
the weights as loaded (subnormals flushed) against the same weights as stored in the file, and the
cost's three footprint points (``CostConfig.footprint_offsets=(-1.6, 0.0, 1.6)``) against the
default one, and the harness's lateral-acceleration limit (``CostConfig.lateral_accel_limit=5``)
against none.

    .venv/bin/python benchmarks/bench_act_latency.py [--repeats 60] [--threads 1] [--cpu N] [--tables weights footprint lateral] [--keep-freed-memory on|off]

The observation is the toy course's (controllers/toy_course.py), the cost configuration the
example's defaults; each configuration runs ``--repeats`` calls after 5 warm-up calls, all in one
process.  The "file" rows load the state dict without :meth:`ProbabilisticEnsemble.flush_subnormals_`
(what every load did before the flush): on x86 a matmul meeting a subnormal weight slows down
many times, which is what those rows show.
"""
from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch

from _process import add_process_options, apply_process_options
from _timing import sample_seconds

from controllers.costs import CostConfig
from controllers.dynamics.ensemble import ProbabilisticEnsemble
from controllers.dynamics.checkpoint import load_ensemble
from controllers.smppi import SMPPIConfig
from controllers.smppi_controller import ControllerConfig, SMPPIController
from controllers.toy_course import ToyCourse

SHIPPED = Path(__file__).resolve().parents[1] / "controllers" / "dynamics" / "weights" / "ensemble.pt"


def unflushed(path: Path) -> ProbabilisticEnsemble:
    """The ensemble with the file's weights exactly as stored (subnormals kept)."""
    flushed = load_ensemble(path)
    model = ProbabilisticEnsemble(flushed.config)
    model.load_state_dict(torch.load(path, weights_only=True))
    return model.eval()


def latency(model, samples: int, repeats: int, **cost_fields) -> tuple[float, float]:
    """act() median and p99 [ms] on the toy course, ``cost_fields`` over the example's cost."""
    course = ToyCourse.straight_with_blob()
    obs = course.observe(np.zeros(3), 8.0, 0.0, np.zeros(2))
    cost = CostConfig(map_resolution=course.map_resolution, **cost_fields)
    cfg = ControllerConfig(smppi=SMPPIConfig(num_samples=samples), cost=cost)
    ctl = SMPPIController(cfg, model, generator=torch.Generator().manual_seed(0))
    t = np.asarray(sample_seconds(lambda: ctl.act(obs), repeats=repeats, warmup=5)) * 1e3
    return float(np.median(t)), float(np.percentile(t, 99))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeats", type=int, default=60)
    ap.add_argument("--weights", type=Path, default=SHIPPED)
    ap.add_argument("--tables", nargs="+", choices=("weights", "footprint", "lateral"),
                    default=["weights", "footprint", "lateral"])
    add_process_options(ap, "the planner process, PlannerSpec.keep_freed_memory")
    args = ap.parse_args()
    apply_process_options(args)
    print(f"torch {torch.__version__}, threads {torch.get_num_threads()}, {args.repeats} calls each, "
          f"freed memory kept: {args.keep_freed_memory}")
    loaded = load_ensemble(args.weights)
    if "weights" in args.tables:
        models = {"loaded (subnormals flushed)": loaded, "as stored in the file": unflushed(args.weights)}
        print("| ensemble weights | K | act() median ms | act() p99 ms |\n|---|---|---|---|")
        for name, model in models.items():
            for k in (5000, 2000):
                med, p99 = latency(model, k, args.repeats)
                print(f"| {name} | {k} | {med:.1f} | {p99:.1f} |", flush=True)
    if "footprint" in args.tables:
        print("\n| lethal cells checked at | K | act() median ms | act() p99 ms |\n|---|---|---|---|")
        for name, offsets in (("the position alone (0.0,)", (0.0,)), ("three points (-1.6, 0, 1.6) m", (-1.6, 0.0, 1.6))):
            for k in (5000, 2000):
                med, p99 = latency(loaded, k, args.repeats, footprint_offsets=offsets)
                print(f"| {name} | {k} | {med:.1f} | {p99:.1f} |", flush=True)
    if "lateral" in args.tables:
        print("\n| lateral-acceleration limit | K | act() median ms | act() p99 ms |\n|---|---|---|---|")
        for name, limit in (("none (inf, the paper)", float("inf")), ("5 m/s^2 (the harness's)", 5.0)):
            for k in (5000, 2000):
                med, p99 = latency(loaded, k, args.repeats, lateral_accel_limit=limit)
                print(f"| {name} | {k} | {med:.1f} | {p99:.1f} |", flush=True)


if __name__ == "__main__":
    main()

"""The ensemble's rollout and ``SMPPIController.act()`` of this tree against those of a git
revision, in one process: the same shipped weights, the same inputs, rounds alternating between
the two so that the host's drift falls on both.

    .venv/bin/python benchmarks/bench_rollout.py --against REV [--repeats 30] [--threads 1] [--cpu N] [--keep-freed-memory on|off]

``REV`` is any git revision whose ``controllers/dynamics/ensemble.py`` defines
``ProbabilisticEnsemble`` with the same state dict (e.g. the commit before a change to the
rollout).  Prints, for K = 5000 and 2000 (T = 40, the example's horizon): the median and p90 of the
rollout alone and of a whole ``act()`` on the toy course's observation, the ratio this tree / REV,
and the largest difference between the two rollouts' states.
"""
from __future__ import annotations

import argparse
import importlib.util
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import torch

from _process import add_process_options, apply_process_options
from _timing import sample_seconds

from controllers.costs import CostConfig
from controllers.dynamics.checkpoint import load_ensemble
from controllers.smppi import SMPPIConfig
from controllers.smppi_controller import ControllerConfig, SMPPIController
from controllers.toy_course import ToyCourse

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = ROOT / "controllers" / "dynamics" / "weights" / "ensemble.pt"
MODULE = "controllers/dynamics/ensemble.py"


def ensemble_at(rev: str, like: torch.nn.Module) -> torch.nn.Module:
    """``like``'s weights in the ``ProbabilisticEnsemble`` class of git revision ``rev``."""
    try:
        src = subprocess.run(["git", "-C", str(ROOT), "show", f"{rev}:{MODULE}"], check=True,
                             capture_output=True, text=True).stdout
    except subprocess.CalledProcessError as e:
        raise SystemExit(f"--against {rev}: git show failed: {e.stderr.strip()}") from None
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "ensemble_at_rev.py"
        path.write_text(src)
        spec = importlib.util.spec_from_file_location("ensemble_at_rev", path)
        mod = importlib.util.module_from_spec(spec)
        sys.modules["ensemble_at_rev"] = mod  # dataclasses look their module up by name
        spec.loader.exec_module(mod)
    old = mod.ProbabilisticEnsemble(mod.EnsembleConfig(**like.config_dict()))
    old.load_state_dict(like.state_dict())
    return old.eval()


def alternating(fns: dict, repeats: int, rounds: int = 5) -> dict[str, np.ndarray]:
    """Times [ms] of each callable, ``repeats`` calls split over ``rounds`` alternating rounds."""
    out = {k: [] for k in fns}
    per = max(1, repeats // rounds)
    for _ in range(rounds):
        for k, fn in fns.items():
            out[k] += sample_seconds(fn, repeats=per, warmup=2)
    return {k: np.asarray(v) * 1e3 for k, v in out.items()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--against", required=True, help="git revision to compare with")
    ap.add_argument("--repeats", type=int, default=30)
    add_process_options(ap, "the planner process, PlannerSpec.keep_freed_memory")
    args = ap.parse_args()
    apply_process_options(args)
    new = load_ensemble(SHIPPED)
    models = {"this tree": new, args.against: ensemble_at(args.against, new)}
    course = ToyCourse.straight_with_blob()
    obs = course.observe(np.zeros(3), 8.0, 0.0, np.zeros(2))
    cost = CostConfig(map_resolution=course.map_resolution)
    print(f"torch {torch.__version__}, threads {torch.get_num_threads()}, {args.repeats} calls each")
    print("| K | piece | this tree median / p90 ms | "
          f"{args.against} median / p90 ms | ratio (medians) | max state difference |")
    print("|---|---|---|---|---|---|")
    for k in (5000, 2000):
        g = torch.Generator().manual_seed(0)
        actions = torch.rand(40, k, 2, generator=g) * 2 - 1
        s0 = torch.tensor([0.0, 0.0, 0.0, 8.0])
        with torch.no_grad():
            diff = float((models["this tree"].rollout(s0, actions) - models[args.against].rollout(s0, actions)).abs().max())
        ctls = {name: SMPPIController(ControllerConfig(smppi=SMPPIConfig(num_samples=k), cost=cost), m,
                                      generator=torch.Generator().manual_seed(0)) for name, m in models.items()}

        def roll(m):
            with torch.no_grad():
                return m.rollout(s0, actions)

        pieces = {"rollout": {n: (lambda m=m: roll(m)) for n, m in models.items()},
                  "act()": {n: (lambda c=c: c.act(obs)) for n, c in ctls.items()}}
        for piece, fns in pieces.items():
            t = alternating(fns, args.repeats)
            a, b = t["this tree"], t[args.against]
            print(f"| {k} | {piece} | {np.median(a):.1f} / {np.percentile(a, 90):.1f} | "
                  f"{np.median(b):.1f} / {np.percentile(b, 90):.1f} | {np.median(a) / np.median(b):.2f} | "
                  f"{diff:.1e} m |", flush=True)


if __name__ == "__main__":
    main()

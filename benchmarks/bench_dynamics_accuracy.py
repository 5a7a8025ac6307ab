"""Held-out accuracy of the shipped ensemble dynamics vs the kinematic bicycle, per terrain class.

One-step (every step) and 40-step open-loop (4 s, starts every 10 steps) position [m] and yaw
[rad] errors (controllers.dynamics.evaluation.heldout_table) on driving episodes the weights were not
trained on. Default: the held-out episodes listed in the weights' JSON (``training.episodes_heldout``);
``--data DIR`` instead takes the last ``--holdout`` fraction of DIR's episodes by name, skipping any
the weights were trained on.

    .venv/bin/python benchmarks/bench_dynamics_accuracy.py
    .venv/bin/python benchmarks/bench_dynamics_accuracy.py --data data/dyn --holdout 0.2
    .venv/bin/python benchmarks/bench_dynamics_accuracy.py --data DIR --holdout 1.0 --by-speed  # + by start speed
"""
from __future__ import annotations

import argparse
import json
import warnings
from pathlib import Path

import torch


from controllers.dynamics.bicycle import KinematicBicycle
from controllers.dynamics.data import sequences_from_episodes
from controllers.dynamics.checkpoint import load_ensemble
from controllers.dynamics.evaluation import (REPORT_BICYCLE, format_speed_table, format_table, heldout_table,
                                             speed_table, standstill_spread)
from traversability.dataset import Episode, open_dataset

WEIGHTS = Path(__file__).resolve().parents[1] / "controllers" / "dynamics" / "weights" / "ensemble.pt"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--weights", type=Path, default=WEIGHTS)
    ap.add_argument("--data", type=Path, default=None)
    ap.add_argument("--holdout", type=float, default=0.2)
    ap.add_argument("--by-speed", action="store_true",
                    help="also the errors 0.5 s and 1 s ahead by start speed, and the members from a standstill")
    args = ap.parse_args()
    torch.set_num_threads(1)
    model = load_ensemble(args.weights)
    training = json.loads(args.weights.with_suffix(".json").read_text()).get("training", {})
    seen = {Path(p).resolve() for p in training.get("episodes_train", [])}
    if args.data is None:
        eps = [Episode(p) for p in training["episodes_heldout"]]
    else:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            all_eps = [e for e in open_dataset(args.data).episodes if len(e.control_t) > 1]
        n = max(1, round(args.holdout * len(all_eps)))
        eps = [e for e in all_eps[-n:] if e.path.resolve() not in seen]
    if not eps:
        raise SystemExit("no held-out episodes to evaluate")
    seqs = sequences_from_episodes(eps)
    steps = sum(len(s) for s, *_ in seqs)
    print(f"weights {args.weights} ({args.weights.stat().st_size / 1024:.0f} KiB); {len(eps)} held-out episodes "
          f"({eps[0].path.name} .. {eps[-1].path.name}), {steps} steps; bicycle {REPORT_BICYCLE}")
    bicycle = KinematicBicycle(REPORT_BICYCLE)
    print(format_table(heldout_table(model, bicycle, seqs, 40, 10), 40))
    if args.by_speed:
        for horizon in (5, 10):
            print()
            print(format_speed_table(speed_table(model, bicycle, seqs, horizon), horizon, model.config.dt))
        print("\nfrom a standstill, each member's speed 0.5 s ahead [m/s] under a constant straight speed command a1:")
        for a1, vs in standstill_spread(model).items():
            print(f"  a1 = {a1:+.0f}: " + ", ".join(f"{v:.2f}" for v in vs))


if __name__ == "__main__":
    main()

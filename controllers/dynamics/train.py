"""CLI: train the ensemble dynamics on recorded driving episodes and write the shipped weights.

``python -m controllers.dynamics.train --data DIR [DIR ...]``: the driving episodes of each DIR
(HDF5 with a control stream, read by ``controllers/dynamics/data.py``), the last 20 % of each
directory's episodes held out, a per-terrain-class table of held-out one-step and 40-step errors
vs the bicycle (:func:`~controllers.dynamics.evaluation.heldout_table`), weights to
``controllers/dynamics/weights/ensemble.{pt,json}``.

The work lives in controllers/dynamics/training.py (``train_ensemble``), evaluation.py (the
held-out errors) and checkpoint.py (``save_ensemble`` / ``load_ensemble``: loading weights
needs neither this module nor the trainer); their names are re-exported here for old imports.
"""
from __future__ import annotations

import argparse
import json
from dataclasses import asdict
from pathlib import Path
from typing import Optional

import torch

from controllers.dynamics.bicycle import KinematicBicycle
from controllers.dynamics.checkpoint import load_ensemble, save_ensemble
from controllers.dynamics.ensemble import EnsembleConfig
from controllers.dynamics.evaluation import (REPORT_BICYCLE, format_table, heldout_table, open_loop_errors,
                                             rollout_errors)
from controllers.dynamics.training import LOG2PI, TrainConfig, TrainReport, gaussian_nll, train_ensemble
from controllers.dynamics.transitions import make_transitions

__all__ = ["LOG2PI", "REPORT_BICYCLE", "TrainConfig", "TrainReport", "format_table", "gaussian_nll",
           "heldout_table", "load_ensemble", "main", "make_transitions", "open_loop_errors", "rollout_errors",
           "save_ensemble", "train_ensemble"]


def main(argv: Optional[list[str]] = None) -> None:
    """Parse ``argv`` (the command line when None), train, print the report and table, write the weights."""
    ap = argparse.ArgumentParser(prog="python -m controllers.dynamics.train",
                                 description="Train the ensemble dynamics on the driving episodes (HDF5, with a "
                                 "control stream) in the --data directories; hold out the last --holdout of each "
                                 "directory's episodes; report held-out errors vs the kinematic bicycle; write the "
                                 "weights. The shipped weights: --data data/dyn data/dyn2 --epochs 300.")
    ap.add_argument("--data", required=True, type=Path, nargs="+", help="one or more episode directories")
    ap.add_argument("--out", type=Path, default=Path(__file__).resolve().parent / "weights" / "ensemble")
    ap.add_argument("--epochs", type=int, default=150)
    ap.add_argument("--hidden", type=int, default=EnsembleConfig.hidden)
    ap.add_argument("--activation", default=EnsembleConfig.activation, choices=("silu", "hardswish", "relu"))
    ap.add_argument("--batch-size", type=int, default=TrainConfig.batch_size)
    ap.add_argument("--holdout", type=float, default=0.2, help="fraction of episodes held out (the last by name)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=1, help="torch threads (the machine is shared)")
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    from controllers.dynamics.data import load_episode_sequences

    tr3, va3 = [], []
    for directory in args.data:
        t, v = load_episode_sequences(directory, args.holdout)
        tr3, va3 = tr3 + t, va3 + v
    if not tr3 or not va3:
        raise SystemExit(f"{' '.join(map(str, args.data))}: no usable sequences in the train or held-out episodes")
    cfg = TrainConfig(ensemble=EnsembleConfig(hidden=args.hidden, activation=args.activation), bicycle=REPORT_BICYCLE, epochs=args.epochs,
                      batch_size=args.batch_size)
    model, report = train_ensemble([(s, a) for s, a, _ in tr3], cfg, torch.Generator().manual_seed(args.seed),
                                   val_sequences=[(s, a) for s, a, _ in va3])
    table = heldout_table(model, KinematicBicycle(REPORT_BICYCLE), va3, cfg.eval_horizon, cfg.eval_stride)
    extra = {"data": " + ".join(map(str, args.data)), "holdout_rule": f"last {args.holdout:.0%} of each directory",
             "episodes_train": sorted({m.episode for *_, m in tr3}),
             "episodes_heldout": sorted({m.episode for *_, m in va3}), "epochs": args.epochs, "seed": args.seed,
             "report": asdict(report), "heldout_table": table}
    pt, js = save_ensemble(model, args.out, extra)
    print(json.dumps(asdict(report), indent=2))
    print(format_table(table, cfg.eval_horizon))
    print(f"wrote {pt} ({pt.stat().st_size / 1024:.0f} KiB) and {js}")


if __name__ == "__main__":
    main()

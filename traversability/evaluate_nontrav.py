"""Score the non-traversability output alone, for one or more checkpoints, on a dataset's frames.

    python -m traversability.evaluate_nontrav --data data/sim --split val --out outputs/nt_val \\
        prior04=outputs/nt/branch.pt rays=outputs/nt_rays/branch.pt

The same frames and scores as the non-traversability part of :mod:`traversability.evaluate`
(:func:`traversability.evaluate.score_frames`: per role of the world's ground truth, the share of
observed cells at or above each threshold, and the share of obstacle bodies in view flagged in
some cell of their footprint), without Table II's windows: minutes instead of ten, for choosing a
branch's prior or inputs on the validation split. ``--split``: the checkpoints' own split of
``--data`` (val, test, train; every checkpoint must record the same episodes) or ``all`` (a
collection none of them saw). Writes ``nontrav.md`` / ``.csv`` and ``nontrav.json`` under ``--out``.
"""
from __future__ import annotations

import argparse
import json
import time
import warnings
from pathlib import Path
from typing import Sequence

import torch

from .atomic import atomic_write_text
from .episode_reader import open_dataset
from .evaluate import ROLES, EvalConfig, labelled_paths, score_frames
from .evaluate_tables import write_nontrav_table
from .model.checkpoint import load_checkpoint
from .model.config import NONTRAV_THRESHOLD


def evaluate_nontrav(data: str | Path, checkpoints: dict[str, str | Path], out: str | Path, split: str = "val",
                     frames: int = 80, thresholds: Sequence[float] = (NONTRAV_THRESHOLD, 0.7)) -> dict:
    """``{label: {threshold: {role: {"cells", "marked", "rate"}}}}`` for each checkpoint; see module doc."""
    if not checkpoints:
        raise ValueError("evaluate_nontrav: give at least one LABEL=CHECKPOINT")
    models = {label: load_checkpoint(path) for label, path in checkpoints.items()}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        opened = open_dataset(data)
    if split == "all":
        episodes = list(opened.episodes)
    else:
        names = {label: tuple(p["train_config"].get("split", {}).get(split, [])) for label, (_, p) in models.items()}
        if len(set(names.values())) != 1:
            raise ValueError(f"checkpoints record different {split} splits: {sorted(names)}")
        wanted = set(next(iter(names.values())))
        episodes = [ep for ep in opened.episodes if ep.path.name in wanted]
    if not episodes:
        raise ValueError(f"{data}: no episodes of split {split!r} there")
    cfg = EvalConfig(nontrav_frames=frames)
    t0 = time.perf_counter()
    sweeps = {label: score_frames(model, episodes, cfg, sorted(set(thresholds)))[0]
              for label, (model, _) in models.items()}
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    write_nontrav_table(sweeps, ROLES, out / "nontrav")
    summary = {"data": str(data), "split": split, "episodes": [e.path.name for e in episodes],
               "checkpoints": {k: str(v) for k, v in checkpoints.items()},
               "nontrav": {label: {str(th): rates for th, rates in s.items()} for label, s in sweeps.items()},
               "wall_s": time.perf_counter() - t0}
    atomic_write_text(out / "nontrav.json", json.dumps(summary, indent=1))
    return sweeps


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m traversability.evaluate_nontrav", description=__doc__.split("\n\n")[0])
    ap.add_argument("checkpoints", nargs="+", metavar="LABEL=CHECKPOINT")
    ap.add_argument("--data", required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--split", default="val", choices=["val", "test", "train", "all"])
    ap.add_argument("--frames", type=int, default=80, help="frames spread over the split's episodes")
    ap.add_argument("--thresholds", type=float, nargs="+", default=[NONTRAV_THRESHOLD, 0.7])
    ap.add_argument("--threads", type=int, default=0)
    a = ap.parse_args(argv)
    if a.threads:
        torch.set_num_threads(a.threads)
    cks = labelled_paths(ap, a.checkpoints, "each checkpoint")
    evaluate_nontrav(a.data, cks, a.out, a.split, a.frames, a.thresholds)
    print((Path(a.out) / "nontrav.md").read_text())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""Everything from nothing: collect the dataset, train the baseline and METAVerse, evaluate.

    python -m traversability.reproduce --out outputs/metaverse            # the cpu preset, ~2.5 h on 2 cores
    python -m traversability.reproduce --out outputs/metaverse --ship     # and copy the weights into the package

Stages: collection, the predictability report (``traversability.diagnose``), the two trainings,
the non-traversability branch (trained once alone on the baseline's checkpoint, copied into
METAVerse's: it depends on no other weight), evaluation on the test split, and evaluation on a
held-out collection of another seed (``--heldout-episodes`` x 60 s, seed 4242, ``--split all``).
The collection and the trainings resume: the collector skips complete episodes, the trainings
continue from their ``last.pt``, so an interrupted run picks up where it stopped when started
again with the same arguments. The baseline trains first (two threads, 55 min on the ``cpu``
preset); METAVerse is then meta-trained from the baseline's weights (``--init``, 40 min; its
``best.pt``, the epoch of lowest validation MSE, is kept), as the shipped weights were (docs/METAVERSE.md, "Training presets"). Stage wall times are written to
``OUT/reproduce.json``.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Sequence

from .atomic import atomic_write_json

WEIGHTS = Path(__file__).resolve().parent / "weights"


def ship(final: Path, preset: str) -> Path:
    """Copy a finished checkpoint into the package without its optimiser state (a few MB less)."""
    from .model.checkpoint import load_checkpoint, save_checkpoint, shipped_path

    model, payload = load_checkpoint(final, preset=preset)
    progress = payload["extra"].get("progress", {})
    return save_checkpoint(shipped_path(payload["kind"], preset), model, kind=payload["kind"], preset=preset,
                           normaliser=payload["normaliser"], train_config=payload["train_config"],
                           extra={"progress": progress})


def _run(cmd: list[str], log: Path | None = None) -> subprocess.Popen:
    env = {**os.environ, "OMP_NUM_THREADS": "2"}
    out = open(log, "a") if log else None
    return subprocess.Popen(cmd, env=env, stdout=out, stderr=subprocess.STDOUT if out else None)


def _parser() -> argparse.ArgumentParser:
    """The command line (times in s or min as named, counts of episodes / steps)."""
    ap = argparse.ArgumentParser(prog="python -m traversability.reproduce", description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default="outputs/metaverse")
    ap.add_argument("--data", default="data/sim")
    ap.add_argument("--preset", default="cpu", choices=["paper", "cpu", "tiny"])
    ap.add_argument("--episodes", type=int, default=100)
    ap.add_argument("--seconds", type=float, default=90.0)
    ap.add_argument("--collect-preset", default="default", help="simulator preset of the collection")
    ap.add_argument("--collect-args", default="", help="extra arguments for the collector")
    ap.add_argument("--ship", action="store_true", help="copy the final weights into traversability/weights/")
    ap.add_argument("--train-args", default="", help="extra arguments for both trainings, e.g. '--epochs 2'")
    ap.add_argument("--nontrav-minutes", type=float, default=20.0, help="time limit of the branch's training")
    ap.add_argument("--nontrav-steps", type=int, default=2400, help="steps of the branch's training (shipped: 2400)")
    ap.add_argument("--eval-split", default="test", choices=["test", "val"], help="'val' for tiny collections")
    ap.add_argument("--eval-args", default="", help="extra arguments for the evaluation, e.g. '--max-windows 5'")
    ap.add_argument("--heldout", default="data/heldout", help="folder of the held-out collection")
    ap.add_argument("--heldout-episodes", type=int, default=16, help="0 skips the held-out collection")
    ap.add_argument("--heldout-seconds", type=float, default=60.0)
    return ap


def _collect_and_diagnose(a: argparse.Namespace, out: Path, py: str, stages: dict[str, float], t0: float) -> int:
    """The collection (resumes: complete episodes are skipped) and the predictability report;
    their wall times [s] go to ``stages``. Returns the first non-zero exit code, else 0."""
    rc = subprocess.call([py, "-m", "offroad_env.collect", "--out", a.data, "--episodes", str(a.episodes),
                          "--seconds", str(a.seconds), "--workers", "2", "--seed", "0", "--preset", a.collect_preset,
                          *a.collect_args.split()])
    stages["collect_s"] = time.perf_counter() - t0
    if rc != 0:
        print(f"collection failed (exit {rc})", file=sys.stderr)
        return rc
    t_d = time.perf_counter()
    rc = subprocess.call([py, "-m", "traversability.diagnose", a.data, "--out", str(out / "diagnose")],
                         stdout=subprocess.DEVNULL)
    stages["diagnose_s"] = time.perf_counter() - t_d
    return rc


def _train_both(a: argparse.Namespace, out: Path, py: str, stages: dict[str, float]) -> int:
    """The baseline, then METAVerse from the baseline's weights (both resume from ``last.pt``);
    logs in ``OUT/train_<mode>.log``. Returns 1 if either failed, else 0."""
    t1 = time.perf_counter()
    extra = a.train_args.split()
    codes = {}
    for mode in ("baseline", "meta"):
        init = ["--init", str(out / "baseline" / "final.pt")] if mode == "meta" else []
        cmd = [py, "-m", "traversability.train", mode, "--data", a.data, "--out", str(out / mode), "--preset",
               a.preset, "--threads", "2", "--resume", *init, *extra]
        print(" ".join(cmd))
        codes[mode] = _run(cmd, out / f"train_{mode}.log").wait()
        if codes[mode]:
            break
    stages["train_s"] = time.perf_counter() - t1
    if any(codes.values()):
        print(f"training failed: {codes} (logs in {out})", file=sys.stderr)
        return 1
    return 0


def _train_nontrav(a: argparse.Namespace, out: Path, py: str, stages: dict[str, float], base_nt: Path,
                   meta_nt: Path) -> int:
    """The non-traversability branch: trained once, alone, on the baseline's checkpoint (it depends
    on no other weight) into ``base_nt``, copied into METAVerse's as ``meta_nt``."""
    extra = a.train_args.split()
    t_nt = time.perf_counter()
    rc = subprocess.call([py, "-m", "traversability.train_nontrav", "--init", str(out / "baseline" / "final.pt"),
                          "--data", a.data, "--out", str(base_nt), "--minutes", str(a.nontrav_minutes),
                          "--max-steps", str(a.nontrav_steps),
                          "--threads", "2", *[x for x in extra if x == "--no-progress"]])
    # METAVerse ships the weights of its lowest validation MSE (best.pt; final.pt of older runs)
    meta_ckpt = out / "meta" / "best.pt" if (out / "meta" / "best.pt").exists() else out / "meta" / "final.pt"
    rc = rc or subprocess.call([py, "-m", "traversability.train_nontrav", "--init", str(meta_ckpt),
                                "--data", a.data, "--out", str(meta_nt), "--copy-branch-from", str(base_nt)])
    stages["nontrav_s"] = time.perf_counter() - t_nt
    return rc


def _evaluate_both(a: argparse.Namespace, out: Path, py: str, stages: dict[str, float], base_nt: Path,
                   meta_nt: Path) -> int:
    """Evaluation on the checkpoints' ``--eval-split``, then (unless ``--heldout-episodes 0``) on a
    held-out collection of seed 4242 (``--split all``). Returns the first non-zero exit code, else 0."""
    t2 = time.perf_counter()
    rc = subprocess.call([py, "-m", "traversability.evaluate", "--data", a.data, "--baseline",
                          str(base_nt), "--meta", str(meta_nt),
                          "--out", str(out / "eval"), "--threads", "2", "--split", a.eval_split,
                          *a.eval_args.split()])
    stages["evaluate_s"] = time.perf_counter() - t2
    if rc != 0:
        return rc
    if a.heldout_episodes > 0:
        t3 = time.perf_counter()
        rc = subprocess.call([py, "-m", "offroad_env.collect", "--out", a.heldout, "--episodes",
                              str(a.heldout_episodes), "--seconds", str(a.heldout_seconds), "--workers", "2",
                              "--seed", "4242", "--preset", a.collect_preset, *a.collect_args.split()])
        rc = rc or subprocess.call([py, "-m", "traversability.evaluate", "--data", a.heldout, "--baseline",
                                    str(base_nt), "--meta", str(meta_nt), "--out", str(out / "eval_heldout"),
                                    "--threads", "2", "--split", "all", *a.eval_args.split()])
        stages["heldout_s"] = time.perf_counter() - t3
        if rc != 0:
            return rc
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Every stage in order (see the module docstring); stage wall times [s] to ``OUT/reproduce.json``.
    Returns the first failing stage's exit code, else 0."""
    a = _parser().parse_args(argv)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    py = sys.executable
    stages: dict[str, float] = {}
    t0 = time.perf_counter()
    rc = _collect_and_diagnose(a, out, py, stages, t0)
    if rc != 0:
        return rc
    rc = _train_both(a, out, py, stages)
    if rc != 0:
        return rc
    base_nt, meta_nt = out / "baseline_nt.pt", out / "meta_nt.pt"
    rc = _train_nontrav(a, out, py, stages, base_nt, meta_nt)
    if rc != 0:
        return rc
    rc = _evaluate_both(a, out, py, stages, base_nt, meta_nt)
    if rc != 0:
        return rc
    stages["total_s"] = time.perf_counter() - t0
    if a.ship:
        for path in (base_nt, meta_nt):
            ship(path, a.preset)
    atomic_write_json(out / "reproduce.json", {"stages": stages, "args": vars(a)}, indent=1)
    print(json.dumps(stages, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""Is a row's ride rougher because of its map or because it drives faster?

    .venv/bin/python benchmarks/motion_by_speed.py outputs/results/table3 [--bins 0,2,4,6,8,10,12]
                                                   [--rows ROW ...] [--laps-only] [--figure motion_by_speed.png]

Reads the trials a navigation run left on disk (``OUT/<row>/<seed>/trail.npz``, written by
:mod:`experiments.attempt_outputs`) and prints, per row, the mean of each control period's max
|vertical acceleration| [m/s^2] by the car's speed [m/s] over that period (from the path ``xy``
and the trial's control period, ``simulated_s / steps`` of its ``summary.json``), the share of periods in each speed bin, the row's mean speed, and the
**speed-matched** mean: the row's per-bin means weighted by the pooled speed distribution of all
rows read (``--rows``, default every row of the run), so that rows compare at the same speeds (a
bin where a row drove fewer than 20 periods is left out of its weights). Speeds outside the bins
are left out. No simulation is run.
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np


def trail_speeds(xy: np.ndarray, period_s: float) -> np.ndarray:
    """Speed [m/s] over each control period of a path ``xy`` (N, 2) [m] -> (N,); the first
    period repeats the second's (the path holds the pose after each step)."""
    if len(xy) < 2:
        return np.zeros(len(xy))
    v = np.linalg.norm(np.diff(xy, axis=0), axis=1) / period_s
    return np.concatenate([v[:1], v])


def row_samples(row_dir: Path, laps_only: bool) -> tuple[np.ndarray, np.ndarray]:
    """(speeds, |vertical acc|) of every control period of a row's trials."""
    speeds, accs = [], []
    for trial in sorted(p for p in row_dir.iterdir() if (p / "trail.npz").is_file()):
        summary = json.loads((trial / "summary.json").read_text())
        if laps_only and not summary.get("success"):
            continue
        steps, simulated = summary.get("steps"), summary.get("simulated_s")
        if not steps or not simulated:
            raise ValueError(f"{trial / 'summary.json'}: needs steps and simulated_s (the control period)")
        with np.load(trial / "trail.npz") as tr:
            speeds.append(trail_speeds(tr["xy"].astype(np.float64), simulated / steps))
            accs.append(np.abs(tr["vertical_acc"].astype(np.float64)))
    if not speeds:
        return np.zeros(0), np.zeros(0)
    return np.concatenate(speeds), np.concatenate(accs)


def by_speed(samples: dict[str, tuple[np.ndarray, np.ndarray]], edges: np.ndarray,
             min_periods: int = 20) -> dict[str, dict]:
    """Per row: per-bin mean |vertical acc| (NaN where the row drove fewer than ``min_periods``
    control periods in the bin) and share of periods, mean speed, and the mean weighted by the
    pooled speed distribution (``speed_matched``) over the bins the row has a mean for."""
    n_bins = len(edges) - 1

    def binned(v: np.ndarray, weights: np.ndarray | None = None) -> np.ndarray:
        """Per-bin count (or weight sum) of speeds ``v``; speeds outside the edges are left out."""
        idx = np.digitize(v, edges) - 1
        inside = (idx >= 0) & (idx < n_bins)
        return np.bincount(idx[inside], None if weights is None else weights[inside], minlength=n_bins)

    pooled = np.concatenate([v for v, _ in samples.values()])
    pooled_share = binned(pooled) / max(len(pooled), 1)
    out = {}
    for name, (v, a) in samples.items():
        counts = binned(v)
        sums = binned(v, a)
        means = np.where(counts >= min_periods, sums / np.maximum(counts, 1), np.nan)
        share = counts / max(len(v), 1)
        ok = np.isfinite(means)
        w = pooled_share * ok
        matched = float(np.sum(np.where(ok, means, 0.0) * w) / w.sum()) if w.sum() > 0 else float("nan")
        out[name] = {"mean_acc": float(a.mean()) if len(a) else float("nan"), "mean_speed": float(v.mean()) if len(v) else float("nan"),
                     "bin_means": means.tolist(), "bin_share": share.tolist(), "speed_matched": matched, "periods": int(len(v))}
    return out


def markdown(table: dict[str, dict], edges: np.ndarray) -> str:
    bins = [f"{edges[i]:g}-{edges[i + 1]:g}" for i in range(len(edges) - 1)]
    head = ("| row | periods | mean speed [m/s] | vertical acc. mean | speed-matched | "
            + " | ".join(f"{b} m/s: mean (share)" for b in bins) + " |")
    lines = [head, "|" + "---|" * (5 + len(bins))]
    for name, r in table.items():
        cells = [f"{m:.2f} ({s:.2f})" if np.isfinite(m) else f"- ({s:.2f})" for m, s in zip(r["bin_means"], r["bin_share"])]
        lines.append(f"| {name} | {r['periods']} | {r['mean_speed']:.2f} | {r['mean_acc']:.2f} | {r['speed_matched']:.2f} | "
                     + " | ".join(cells) + " |")
    return "\n".join(lines)


def plot(table: dict[str, dict], edges: np.ndarray, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    mids = 0.5 * (edges[:-1] + edges[1:])
    fig, ax = plt.subplots(figsize=(7, 4.5))
    for name, r in table.items():
        ax.plot(mids, r["bin_means"], marker="o", label=name)
    ax.set_xlabel("speed over the control period [m/s] (bin centre)")
    ax.set_ylabel("mean of max |vertical acc.| [m/s^2]")
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("run", type=Path, help="a navigation run's output folder (OUT/<row>/<seed>/trail.npz)")
    ap.add_argument("--bins", default="0,2,4,6,8,10,12", help="speed bin edges [m/s], comma-separated, increasing")
    ap.add_argument("--rows", nargs="+", default=None, help="row folders to read (default: all)")
    ap.add_argument("--laps-only", action="store_true", help="only the trials that lapped")
    ap.add_argument("--figure", type=Path, default=None)
    args = ap.parse_args(argv)
    edges = np.array([float(x) for x in args.bins.split(",")])
    if len(edges) < 2 or np.any(np.diff(edges) <= 0):
        ap.error(f"--bins must be at least two increasing edges, got {args.bins!r}")
    if not args.run.is_dir():
        ap.error(f"{args.run}: no such folder")
    rows = sorted(p for p in args.run.iterdir() if p.is_dir() and any((q / "trail.npz").is_file() for q in p.iterdir()))
    if args.rows is not None:
        missing = sorted(set(args.rows) - {p.name for p in rows})
        if missing:
            ap.error(f"{args.run}: no trials of row(s) {', '.join(missing)}")
        rows = [p for p in rows if p.name in set(args.rows)]
    if not rows:
        ap.error(f"{args.run}: no <row>/<seed>/trail.npz under it")
    samples = {p.name: row_samples(p, args.laps_only) for p in rows}
    samples = {k: v for k, v in samples.items() if len(v[0])}
    table = by_speed(samples, edges)
    print(markdown(table, edges))
    if args.figure is not None:
        plot(table, edges, args.figure)
        print(f"wrote {args.figure}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

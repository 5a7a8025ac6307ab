"""Is a row's ride rougher because of its map or because it drives faster?

    python -m experiments.motion_by_speed outputs/results/table3 [--bins 0,2,4,6,8,10,12]
                                          [--rows ROW ...] [--laps-only] [--reference ROW]
                                          [--figure motion_by_speed.png] [--boot 2000] [--seed 0]

Reads the trials a navigation run left on disk (``OUT/<row>/<seed>/trail.npz``, written by
:mod:`experiments.attempt_outputs`) and gives, per row, the mean of each control period's max
|vertical acceleration| [m/s^2] by the car's speed [m/s] over that period (from the path ``xy``
and the trial's control period, ``simulated_s / steps`` of its ``summary.json``), the share of
periods in each speed bin, the row's mean speed, and the **speed-matched** mean: the row's per-bin
means weighted by the pooled speed distribution of all rows read (``--rows``, default every row
of the run), so that rows compare at the same speeds (a bin where a row drove fewer than 20
periods is left out of its weights). Speeds outside the bins are left out. No simulation is run.

The intervals (95 %, percentile bootstrap) resample the **worlds**: one draw of world seeds with
replacement is shared by every row (the rows drove the same worlds), each row's speed-matched
mean is recomputed on its trials of the drawn worlds (a world a row did not keep, e.g. a failed
trial under ``--laps-only``, is absent from that row's draw), with the pooled speed distribution
held at the data's. The difference to ``--reference`` is taken within each draw, so it is paired
by world.
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

Trials = dict[str, tuple[np.ndarray, np.ndarray]]  # world seed (folder name) -> (speeds, |vertical acc|)
DEFAULT_BINS = "0,2,4,6,8,10,12"  # speed bin edges [m/s]


def trail_speeds(xy: np.ndarray, period_s: float) -> np.ndarray:
    """Speed [m/s] over each control period of a path ``xy`` (N, 2) [m] -> (N,); the first
    period repeats the second's (the path holds the pose after each step)."""
    if len(xy) < 2:
        return np.zeros(len(xy))
    v = np.linalg.norm(np.diff(xy, axis=0), axis=1) / period_s
    return np.concatenate([v[:1], v])


def row_trials(row_dir: Path, laps_only: bool) -> Trials:
    """Per trial (its folder's name, the world seed): (speeds, |vertical acc|) of every control period."""
    out: Trials = {}
    for trial in sorted(p for p in row_dir.iterdir() if (p / "trail.npz").is_file()):
        summary = json.loads((trial / "summary.json").read_text())
        if laps_only and not summary.get("success"):
            continue
        steps, simulated = summary.get("steps"), summary.get("simulated_s")
        if not steps or not simulated:
            raise ValueError(f"{trial / 'summary.json'}: needs steps and simulated_s (the control period)")
        with np.load(trial / "trail.npz") as tr:
            out[trial.name] = (trail_speeds(tr["xy"].astype(np.float64), simulated / steps),
                               np.abs(tr["vertical_acc"].astype(np.float64)))
    return out


def _pool(trials: Trials) -> tuple[np.ndarray, np.ndarray]:
    if not trials:
        return np.zeros(0), np.zeros(0)
    return (np.concatenate([v for v, _ in trials.values()]), np.concatenate([a for _, a in trials.values()]))


def _binned(v: np.ndarray, edges: np.ndarray, weights: np.ndarray | None = None) -> np.ndarray:
    """Per-bin count (or weight sum) of speeds ``v``; speeds outside the edges are left out."""
    n_bins = len(edges) - 1
    idx = np.digitize(v, edges) - 1
    inside = (idx >= 0) & (idx < n_bins)
    return np.bincount(idx[inside], None if weights is None else weights[inside], minlength=n_bins)


def _per_world_bins(trials: Trials, edges: np.ndarray) -> tuple[list[str], np.ndarray, np.ndarray]:
    """A row's worlds, and per world (rows) and speed bin (columns) the count of control periods
    and the sum of their |vertical acc|: the point estimate sums every world, a bootstrap draw
    weighs each world by how often it was drawn, so no draw bins a trial again."""
    keys = list(trials)
    shape = (len(keys), len(edges) - 1)
    counts = np.array([_binned(trials[k][0], edges) for k in keys]).reshape(shape)
    sums = np.array([_binned(trials[k][0], edges, trials[k][1]) for k in keys]).reshape(shape)
    return keys, counts, sums


def _bin_means(counts: np.ndarray, sums: np.ndarray, min_periods: int) -> np.ndarray:
    return np.where(counts >= min_periods, sums / np.maximum(counts, 1), np.nan)


def _matched(means: np.ndarray, pooled_share: np.ndarray) -> float:
    ok = np.isfinite(means)
    w = pooled_share * ok
    return float(np.sum(np.where(ok, means, 0.0) * w) / w.sum()) if w.sum() > 0 else float("nan")


def by_speed(rows: dict[str, Trials], edges: np.ndarray, min_periods: int = 20, boot: int = 0,
             rng: np.random.Generator | None = None, reference: str | None = None) -> dict[str, dict]:
    """Per row: per-bin mean |vertical acc| (NaN where the row drove fewer than ``min_periods``
    control periods in the bin) and share of periods, mean speed, the mean weighted by the pooled
    speed distribution (``speed_matched``) over the bins the row has a mean for, and with
    ``boot`` > 0 its world-bootstrap interval (``matched_ci``) and that of its difference to
    ``reference`` (``vs_reference_ci``), from ``rng``."""
    pooled_v = np.concatenate([_pool(t)[0] for t in rows.values()]) if rows else np.zeros(0)
    pooled_share = _binned(pooled_v, edges) / max(len(pooled_v), 1)
    binned = {name: _per_world_bins(trials, edges) for name, trials in rows.items()}
    out = {}
    for name, trials in rows.items():
        v, a = _pool(trials)
        _, counts, sums = binned[name]
        total = counts.sum(axis=0)
        means = _bin_means(total, sums.sum(axis=0), min_periods)
        out[name] = {"mean_acc": float(a.mean()) if len(a) else float("nan"),
                     "mean_speed": float(v.mean()) if len(v) else float("nan"),
                     "bin_means": means.tolist(), "bin_share": (total / max(len(v), 1)).tolist(),
                     "speed_matched": _matched(means, pooled_share), "periods": int(len(v)), "worlds": len(trials)}
    if boot > 0 and rows:
        if rng is None:
            raise ValueError("by_speed: boot > 0 needs rng (a np.random.Generator)")
        if reference is not None and reference not in rows:
            raise ValueError(f"by_speed: reference row {reference!r} is not among {sorted(rows)}")
        worlds = sorted(set().union(*(t.keys() for t in rows.values())))
        index = {w: i for i, w in enumerate(worlds)}
        per_row = [(np.array([index[k] for k in keys], dtype=np.int64), c, s) for keys, c, s in binned.values()]
        draws = np.full((boot, len(rows)), np.nan)
        for b in range(boot):
            times_drawn = np.bincount(rng.choice(len(worlds), size=len(worlds), replace=True), minlength=len(worlds))
            for j, (idx, counts, sums) in enumerate(per_row):
                m = times_drawn[idx]
                draws[b, j] = _matched(_bin_means(m @ counts, m @ sums, min_periods), pooled_share)
        ref = list(rows).index(reference) if reference is not None else None
        for j, name in enumerate(rows):
            out[name]["matched_ci"] = _percentiles(draws[:, j])
            if ref is not None:
                out[name]["vs_reference_ci"] = _percentiles(draws[:, j] - draws[:, ref])
    return out


def _percentiles(x: np.ndarray) -> list[float]:
    x = x[np.isfinite(x)]
    return [float(q) for q in np.percentile(x, [2.5, 97.5])] if len(x) else [float("nan")] * 2


def markdown(table: dict[str, dict], edges: np.ndarray, reference: str | None = None) -> str:
    """The table as markdown: a row per map, its intervals where computed, the per-bin means with
    their shares of periods."""
    bins = [f"{edges[i]:g}-{edges[i + 1]:g} m/s: mean (share)" for i in range(len(edges) - 1)]
    has_ci = any("matched_ci" in r for r in table.values())
    cols = ["row", "worlds", "periods", "mean speed [m/s]", "vertical acc. mean", "speed-matched"]
    if has_ci:
        cols.append("95 % interval (worlds)")
        if reference:
            cols.append(f"minus {reference}, 95 % interval")
    lines = ["| " + " | ".join(cols + bins) + " |", "|" + "---|" * (len(cols) + len(bins))]
    for name, r in table.items():
        cells = [name, str(r["worlds"]), str(r["periods"]), f"{r['mean_speed']:.2f}", f"{r['mean_acc']:.2f}",
                 f"{r['speed_matched']:.2f}"]
        if has_ci:
            cells.append("{:.2f}-{:.2f}".format(*r["matched_ci"]))
            if reference:
                cells.append("-" if name == reference else "{:+.2f} to {:+.2f}".format(*r["vs_reference_ci"]))
        cells += [f"{m:.2f} ({s:.2f})" if np.isfinite(m) else f"- ({s:.2f})" for m, s in zip(r["bin_means"], r["bin_share"])]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def plot(table: dict[str, dict], edges: np.ndarray, path: Path) -> None:
    """Per-bin means by speed, a line per row."""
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


def read_run(run: Path, rows: list[str] | None, laps_only: bool) -> dict[str, Trials]:
    """Every row's kept trials under a navigation run's folder (``rows``: those only, in that order)."""
    if not run.is_dir():
        raise FileNotFoundError(f"{run}: no such folder")
    found = {p.name: p for p in sorted(run.iterdir())
             if p.is_dir() and any((q / "trail.npz").is_file() for q in p.iterdir())}
    if rows is not None:
        missing = [r for r in rows if r not in found]
        if missing:
            raise FileNotFoundError(f"{run}: no trials of row(s) {', '.join(missing)}")
        found = {r: found[r] for r in rows}
    if not found:
        raise FileNotFoundError(f"{run}: no <row>/<seed>/trail.npz under it")
    trials = {name: row_trials(p, laps_only) for name, p in found.items()}
    return {k: t for k, t in trials.items() if t}


def parse_edges(text: str) -> np.ndarray:
    """Speed bin edges [m/s] from ``"0,2,4"``: at least two, increasing."""
    try:
        edges = np.array([float(x) for x in text.split(",")])
    except ValueError:
        edges = np.zeros(0)
    if len(edges) < 2 or np.any(np.diff(edges) <= 0):
        raise ValueError(f"bins must be at least two increasing edges, got {text!r}")
    return edges


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("run", type=Path, help="a navigation run's output folder (OUT/<row>/<seed>/trail.npz)")
    ap.add_argument("--bins", default=DEFAULT_BINS, help="speed bin edges [m/s], comma-separated, increasing")
    ap.add_argument("--rows", nargs="+", default=None, help="row folders to read (default: all)")
    ap.add_argument("--laps-only", action="store_true", help="only the trials that lapped")
    ap.add_argument("--reference", default=None, help="a row: each row's paired difference to it gets an interval")
    ap.add_argument("--boot", type=int, default=2000, help="world-bootstrap draws for the intervals (0: none)")
    ap.add_argument("--seed", type=int, default=0, help="the bootstrap's random seed")
    ap.add_argument("--figure", type=Path, default=None)
    args = ap.parse_args(argv)
    try:
        edges = parse_edges(args.bins)
        rows = read_run(args.run, args.rows, args.laps_only)
        table = by_speed(rows, edges, boot=args.boot, rng=np.random.default_rng(args.seed), reference=args.reference)
    except (ValueError, FileNotFoundError) as e:
        ap.error(str(e))
    print(markdown(table, edges, args.reference))
    if args.figure is not None:
        plot(table, edges, args.figure)
        print(f"wrote {args.figure}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

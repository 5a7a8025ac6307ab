"""Loader throughput: frames/s of meta-learning window loading (read + augment + rasterise).

Writes a synthetic on-disk dataset with :func:`traversability.dataset.write_episode`, then times
``WindowDataset.load`` (median of several runs), against a baseline in the same process that only
reads the frames' clouds and label points (no augmentation, no rasterisation).

    .venv/bin/python benchmarks/bench_loader.py [--episodes 2] [--duration 30] [--points 16000]
"""
from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
from tqdm import tqdm

from _timing import median_seconds

from traversability.dataset import EpisodeData, EpisodeMeta, WindowConfig, WindowDataset, open_dataset, write_episode
from traversability.grid import grid_preset


def synthetic(duration: float, n_points: int, rng: np.random.Generator) -> EpisodeData:
    """Gently curving drive at 6 m/s over random roughness; uniform random ground cloud."""
    ft = np.round(np.arange(0.0, duration, 0.1), 6)
    tt = np.arange(0.0, duration, 0.01)
    yaw = 0.05 * np.sin(0.2 * tt)
    xy = np.cumsum(6.0 * 0.01 * np.stack([np.cos(yaw), np.sin(yaw)], 1), axis=0)
    tpose = np.zeros((tt.size, 6))
    tpose[:, :2], tpose[:, 5] = xy, yaw
    fpose = np.stack([np.interp(ft, tt, tpose[:, c]) for c in range(6)], 1)
    t = np.arange(0.0, duration, 1 / 200.0)
    imu = np.zeros((t.size, 7))
    imu[:, 0], imu[:, 3] = t, 9.81 + rng.normal(0, 0.5, t.size) * (1 + np.sin(0.3 * t))
    pts = [np.column_stack([rng.uniform(0, 51.2, n_points), rng.uniform(-25.6, 25.6, n_points),
                            rng.normal(0, 0.1, n_points)]).astype(np.float32) for _ in ft]
    cls = (ft // 10).astype(int) % 4
    return EpisodeData(ft, fpose, np.tile([6.0, 0.0], (ft.size, 1)), cls, pts, imu, tt, tpose)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--episodes", type=int, default=2)
    ap.add_argument("--duration", type=float, default=30.0)
    ap.add_argument("--points", type=int, default=16000)
    ap.add_argument("--windows", type=int, default=20, help="windows per timed run")
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--grid", default="paper", choices=["paper", "cpu"])
    a = ap.parse_args()
    rng = np.random.default_rng(0)
    meta = EpisodeMeta(terrain_classes=("unpaved", "grassland", "profiled_road", "rough"), seed=0)
    with tempfile.TemporaryDirectory() as d:
        t0 = time.perf_counter()
        for e in tqdm(range(a.episodes), desc="writing"):
            write_episode(Path(d) / f"ep{e}.h5", synthetic(a.duration, a.points, rng), meta)
        write_s = time.perf_counter() - t0
        eps = open_dataset(d).episodes
        wd = WindowDataset(eps, WindowConfig(), grid_preset(a.grid))
        per_window = wd.cfg.n_train + wd.cfg.n_eval

        def full(i: int, g: np.random.Generator) -> None:
            wd.load(i, g)

        def raw(i: int, g: np.random.Generator) -> None:
            ei, tr, ev, t = wd.index[i]
            for k in np.concatenate([tr, ev]):
                eps[ei].points(int(k)), eps[ei].label_points(int(k), t - 8.0, t + 8.0)

        res = {}
        for name, fn in (("raw read", raw), ("read+augment+rasterise", full)):
            seeds = iter(range(a.runs))

            def one_run(fn=fn, seeds=seeds) -> None:  # a.windows random windows, run r drawn with seed r
                g = np.random.default_rng(next(seeds))
                for i in g.integers(0, len(wd), a.windows):
                    fn(int(i), g)

            res[name] = a.windows * per_window / median_seconds(one_run, repeats=a.runs, warmup=0)
        n_frames = sum(e.n_frames for e in eps)
        print(f"dataset: {a.episodes} episodes x {a.duration:.0f} s, {n_frames} frames, {a.points} pts/frame, "
              f"grid {a.grid} {wd.grid.shape}, {len(wd)} windows of {per_window} frames; write {write_s:.1f} s")
        for name, fps in res.items():
            print(f"{name:<24} {fps:8.0f} frames/s  (median of {a.runs} runs x {a.windows} windows)")
        print(f"ratio full / raw: {res['read+augment+rasterise'] / res['raw read']:.2f}")


if __name__ == "__main__":
    main()

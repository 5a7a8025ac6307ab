"""Milliseconds per update of the rule-based cost-map providers (paper Sec. IV-B baselines).

Synthetic bumpy-terrain sweeps (6,000 and 30,000 points, uniform over the 32 m map) at the
default 64 x 64 / 0.5 m spec, fed along a moving, turning pose so the rolling grid shifts every
update. Reports the median over ``--repeats`` updates and, as the in-process baseline, the median
of one ``np.histogram2d`` of the same points onto the same 64 x 64 grid (ratio = provider /
histogram2d).

    .venv/bin/python benchmarks/bench_costmaps.py [--repeats 50]
"""
from __future__ import annotations

import argparse
import itertools

import numpy as np
from tqdm import tqdm

from _timing import median_seconds
from offroad_env.costmaps import CostMapSpec, make_provider


def sweep(rng: np.random.Generator, n: int) -> np.ndarray:
    xy = rng.uniform(-16.0, 16.0, (n, 2))
    z = 0.2 * np.sin(0.8 * xy[:, 0]) * np.cos(0.6 * xy[:, 1]) + rng.normal(0, 0.02, n)
    return np.c_[xy, z].astype(np.float32)


def median_ms(fn, repeats: int) -> float:
    """Median wall time [ms] of ``fn(k)`` for k = 0, 1, ... (each call its own sweep and pose)."""
    counter = itertools.count()
    return 1e3 * median_seconds(lambda: fn(next(counter)), repeats=repeats, warmup=0)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=50)
    args = ap.parse_args()
    spec = CostMapSpec()
    rng = np.random.default_rng(0)
    edges = np.linspace(-spec.extent / 2, spec.extent / 2, spec.size + 1)
    rows = []
    jobs = [(n, name) for n in (6000, 30000) for name in ("elevation", "slope")]
    for n, name in tqdm(jobs, desc="bench"):
        clouds = [sweep(rng, n) for _ in range(8)]
        prov = make_provider(name, spec)
        prov.reset(rng)
        for k in range(5):  # warm-up
            prov.update(clouds[k % 8], (0.3 * k, 0.0, 0.05 * k), 3.0)

        def upd(k: int) -> None:
            prov.update(clouds[k % 8], (0.3 * (k + 5), 0.1 * k, 0.05 * (k + 5)), 3.0)

        def hist(k: int) -> None:
            c = clouds[k % 8]
            np.histogram2d(c[:, 0], c[:, 1], bins=(edges, edges))

        t_p = median_ms(upd, args.repeats)
        t_h = median_ms(hist, args.repeats)
        rows.append((name, n, t_p, t_h))
    print(f"{'provider':<10} {'points':>7} {'ms/update':>10} {'histogram2d ms':>15} {'ratio':>7}")
    for name, n, t_p, t_h in rows:
        print(f"{name:<10} {n:>7} {t_p:>10.2f} {t_h:>15.2f} {t_p / t_h:>7.1f}")


if __name__ == "__main__":
    main()

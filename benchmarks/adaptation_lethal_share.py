"""What makes the learned map's course lethal to SMPPI, with and without online adaptation: replay
navigation trials in process and follow, step by step, the share of the course ahead that the
map marks lethal and why.

    .venv/bin/python benchmarks/adaptation_lethal_share.py --seeds 1004 1007 [--providers metaverse metaverse_static]
                                                           [--provider-options '{"online": {"sigma": "meta"}}']

Each trial is the Table III one (evaluation preset, K = 5000, the shipped ensemble) driven with
``--overlap --planner inline`` (the real-time loop's actions when no plan is late; with adaptation
the weight updates land at other wall-clock times than in the real-time trial, so the paths part).
After every step, over the known cells of the provider's fused raster that lie on the course
(within its half-width of the centreline) and 2-15 m from the car: the share whose std
(``sqrt`` of eq. 3's sigma, normalised cost units) reaches the controller's
``uncertainty_threshold`` (lethal as an uncertain cell: the map's ``lethal_std`` through its
contract, or ``--threshold``), the share whose non-traversability
probability reaches the map's threshold (lethal as an obstacle), and the mean cost. Printed: per
trial, how it ended, the medians and maxima of those shares over the drive, the same over
the last 3 s before the end, and the 10th / 50th / 90th percentiles of those cells' std over the
drive (the cells of every step pooled).
"""
from __future__ import annotations

import argparse

import gymnasium as gym
import numpy as np

from controllers.costs import CostConfig

from _fused_raster import raster_cell_centres
from _replay import add_replay_arguments, replay_options, replay_trial


class LethalShare(gym.Wrapper):
    """Records, after each step, (uncertain share, non-traversable share, mean cost, cells)."""

    def __init__(self, env: gym.Env, near: float, far: float, threshold: float | None = None) -> None:
        super().__init__(env)
        self.near, self.far, self.log, self.stds = near, far, [], []
        # the std the controller treats as lethal: read from the map's contract, as the attempt does
        self.threshold = (CostConfig.for_map(env.unwrapped.cost_map_contract).uncertainty_threshold
                          if threshold is None else float(threshold))

    def step(self, action):
        out = self.env.step(action)
        u = self.env.unwrapped
        prov = u.provider
        p = np.asarray(u.world.vehicle_state().position)[:2]
        wx, wy = raster_cell_centres(prov)
        d = np.hypot(wx - p[0], wy - p[1])
        m = prov.known & (d >= self.near) & (d <= self.far)
        xy = np.stack([wx[m], wy[m]], 1)
        on = u.world.course.distance_to_centreline(xy) <= u.world.course.half_width
        if on.any():
            # the controller reads std = channel x std_scale = sqrt(sigma) (normalised cost units)
            std = np.sqrt(np.maximum(prov.var[m][on], 0.0))
            self.stds.append(std)
            nt = prov.nontrav_layer()[m][on]
            self.log.append((float((std >= self.threshold).mean()),
                             float((nt >= prov.config.nontrav_threshold).mean()), float(prov.mean[m][on].mean()),
                             int(on.sum())))
        else:
            self.log.append((0.0, 0.0, 0.0, 0))
        return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, nargs="+", default=[1004, 1007, 1009, 1012, 1013])
    ap.add_argument("--providers", nargs="+", default=["metaverse", "metaverse_static"])
    add_replay_arguments(ap, steps=1200)
    ap.add_argument("--near", type=float, default=2.0, help="m, nearest cells counted")
    ap.add_argument("--far", type=float, default=15.0, help="m, farthest cells counted")
    ap.add_argument("--threshold", type=float, default=None,
                    help="std counted as lethal (default: the map's, as the controller reads it; the paper's 0.5)")
    a = ap.parse_args()
    print("| provider | world | ended by | progress [m] | uncertain share: median / max / last 3 s max "
          "| non-traversable share: median / max / last 3 s max | mean cost: median / last 3 s "
          "| std p10 / p50 / p90 |")
    print("|---|---|---|---|---|---|---|---|")
    for provider in a.providers:
        for seed in a.seeds:
            s, probe = replay_trial(provider, seed, lambda env: LethalShare(env, a.near, a.far, a.threshold),
                                    **replay_options(a))
            log = np.array(probe.log)
            tail = log[-30:]
            stds = np.concatenate(probe.stds) if probe.stds else np.empty(0)
            pct = " / ".join(f"{q:.2f}" for q in np.quantile(stds, [0.1, 0.5, 0.9])) if stds.size else "- (no cell)"
            print(f"| {provider} | {seed} | {s['ended_by']} | {s['progress_m']:.0f} "
                  f"| {np.median(log[:, 0]):.3f} / {log[:, 0].max():.3f} / {tail[:, 0].max():.3f} "
                  f"| {np.median(log[:, 1]):.3f} / {log[:, 1].max():.3f} / {tail[:, 1].max():.3f} "
                  f"| {np.median(log[:, 2]):.3f} / {np.median(tail[:, 2]):.3f} "
                  f"| {pct} |",
                  flush=True)


if __name__ == "__main__":
    main()

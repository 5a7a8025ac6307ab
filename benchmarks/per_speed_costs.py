"""The cost a checkpoint predicts at several speeds on a collection's frames, beside what the
collection's labels say about speed.

    .venv/bin/python benchmarks/per_speed_costs.py data/heldout [--weights traversability/weights/metaverse_cpu.pt]
                                                   [--frames 40] [--speeds 1 3 5 7 9 12]

For ``--frames`` frames spread over the collection (those of episodes with ground-truth
footprints), the network runs once per frame with the head at each of ``--speeds`` [m/s]
(``MetaVerseNet.predict(..., speeds=...)``, eq. 2's features of that speed on the same U-Net
features), and prints, per speed, the mean predicted cost [eq. 1 label units, the checkpoint's
normaliser inverted] on the frame's observed cells: all of them, bump cells, bare ground, and
the bump / bare-ground ratio (the map contrast). Below it, the labels: the mean label cost of the
collection's label points by speed bin of the vehicle when it laid them, the data the head's
speed dependence was learned from. Labels come from driving; the network's value at a speed the
data rarely holds is an extrapolation.
"""
from __future__ import annotations

import argparse

import numpy as np
import torch

from traversability.episode_format import FOOTPRINT_ROLES
from traversability.episode_reader import open_dataset
from traversability.evaluate import spread_frames
from traversability.ground_truth import GROUND, role_grid
from traversability.model.checkpoint import load_checkpoint


def predicted_by_speed(model, normaliser, episodes, n_frames: int, speeds: list[float]) -> dict:
    """Per speed: summed predicted cost [label units] and cell counts on observed cells by role."""
    bump = FOOTPRINT_ROLES.index("bump")
    sums = {s: {"all": [0.0, 0], "bump": [0.0, 0], "ground": [0.0, 0]} for s in speeds}
    picked = spread_frames(episodes, n_frames)
    with torch.no_grad():
        for e, k in picked:
            ep = episodes[e]
            pred = model.predict([ep.points(k)], [float(ep.speed[k])], speeds=speeds)
            obs = pred.occupied[0].numpy()
            roles = role_grid(ep.footprints, ep.footprint_role, ep.pose[k], model.cfg.grid)
            masks = {"all": obs, "bump": obs & (roles == bump), "ground": obs & (roles == GROUND)}
            counts = {r: int(m.sum()) for r, m in masks.items()}  # the same cells at every speed
            for i, s in enumerate(speeds):
                mu = normaliser.inverse(pred.mu_at[0, i].numpy())
                for r, m in masks.items():
                    sums[s][r][0] += float(mu[m].sum())
                    sums[s][r][1] += counts[r]
    return {"frames": len(picked), "sums": sums}


def labels_by_speed(episodes, edges: np.ndarray) -> list[tuple[float, float, int, float]]:
    """(bin low, bin high, label points, mean label cost) of every label point, binned by the
    vehicle's speed when it was laid [m/s]."""
    speed = np.concatenate([ep.labels.speed for ep in episodes])
    cost = np.concatenate([ep.labels.cost for ep in episodes])
    rows = []
    for lo, hi in zip(edges[:-1], edges[1:]):
        sel = (speed >= lo) & (speed < hi)
        rows.append((float(lo), float(hi), int(sel.sum()), float(cost[sel].mean()) if sel.any() else float("nan")))
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("data", help="a collection folder (offroad_env.collect), e.g. data/heldout")
    ap.add_argument("--weights", default="traversability/weights/metaverse_cpu.pt")
    ap.add_argument("--frames", type=int, default=40)
    ap.add_argument("--speeds", type=float, nargs="+", default=[1.0, 3.0, 5.0, 7.0, 9.0, 12.0])
    ap.add_argument("--threads", type=int, default=1)
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    model, payload = load_checkpoint(a.weights)
    episodes = open_dataset(a.data).episodes
    if not episodes:
        raise SystemExit(f"{a.data}: no readable episode")
    r = predicted_by_speed(model, payload["normaliser"], episodes, a.frames, a.speeds)
    print(f"{a.weights} on {r['frames']} frames of {a.data}: mean predicted cost [label units], observed cells")
    print("| speed [m/s] | all cells | bump cells | bare ground | bump / bare ground |\n|---|---|---|---|---|")
    for s in a.speeds:
        m = {k: (v[0] / v[1] if v[1] else float("nan")) for k, v in r["sums"][s].items()}
        print(f"| {s:g} | {m['all']:.2f} | {m['bump']:.2f} | {m['ground']:.2f} | {m['bump'] / m['ground']:.2f} |")
    print("\nlabel points of the collection by the vehicle's speed when laid")
    print("| speed bin [m/s] | label points | mean label cost |\n|---|---|---|")
    for lo, hi, n, c in labels_by_speed(episodes, np.array([0.0, 2.0, 4.0, 6.0, 8.0, 10.0, 12.0, 30.0])):
        print(f"| {lo:g}-{hi:g} | {n} | {c:.2f} |")


if __name__ == "__main__":
    main()

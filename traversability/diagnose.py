"""How predictable are a collection's labels? The ceiling every model row is read against.

    python -m traversability.diagnose data/sim --out outputs/diagnose      # table.md, report.json

The labelled ground points of every episode are averaged into world cells of ``cell`` m (0.5 m by
default); each cell carries its mean label, the mean speed of the vehicle when it was labelled, the
terrain class of the region it belongs to (of the frame nearest in time), and the ground truth of
the world's bodies at its centre (``world/footprints``: role and height of the body it lies in).
Episodes are split in two halves by a seeded permutation (fit / score); every predictor is a group
mean fitted on the fit half and scored on the other as ``R^2 = 1 - MSE / variance`` (per category and
over all cells), in label units and in the normalised units a model is trained in
(:func:`traversability.normalise.fit_normaliser` on the fit half):

* ``constant``; ``speed`` (1 m/s bins); ``class``; ``speed x class``;
* ``speed x class x feature`` (privileged: the role of the body at the cell and its height in 5 cm
  bins: what the cell's own geometry decides);
* ``speed x class x feature x bump distance`` (privileged context: also the distance from the cell
  to the nearest bump's edge in 1 m bins up to 6 m, which a network that sees the neighbourhood
  can know: where impacts ring on past a bump);
* ``episode-known oracle`` (class x episode, fitted on the even-numbered 2 s blocks of each scored
  episode and scored on the odd ones: what knowing the vehicle and the hidden properties of the
  episode would add; the ceiling of adaptation).

Also reported: the cost's autocorrelation time (first lag where the IMU-rate autocorrelation falls
below 0.5), the share of a episode's cost variance carried by its top 5 % of samples, the contrast
of labels inside a bump's footprint, beside it (within 3 m) and away from bumps, and the local
consistency of the meta-learning windows (the share of tasks whose ``M + K`` seconds of frames lie
in one world region; episodes written with ``frames/region``).
"""
from __future__ import annotations

import argparse
import json
import os
import warnings
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Sequence

import numpy as np
from scipy.spatial import cKDTree

from .episode_format import EVAL_CATEGORIES, FOOTPRINT_ROLES
from .episode_reader import Episode, open_dataset
from .ground_truth import PRIORITY
from .normalise import fit_normaliser
from .atomic import atomic_write_text

PREDICTORS = ("constant", "speed", "class", "speed x class", "speed x class x feature",
              "speed x class x feature x bump distance", "episode-known oracle")
_BUMP = FOOTPRINT_ROLES.index("bump")


@dataclass
class Cells:
    """Label cells of one episode (all arrays ``(n,)``)."""

    cost: np.ndarray  # label units, mean of the cell's label points
    speed: np.ndarray  # m/s
    category: np.ndarray  # index into the episode's class names
    role: np.ndarray  # index into FOOTPRINT_ROLES, -1 = bare ground
    height: np.ndarray  # m, height of the body at the cell (0 on bare ground)
    bump_distance: np.ndarray  # m, distance to the nearest bump footprint's edge (0 inside)
    block: np.ndarray  # index of the 2 s block of the first label time
    episode: np.ndarray  # index of the episode (one value repeated)


def _body_at(xy: np.ndarray, footprints: np.ndarray, roles: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Role, height and distance to the nearest bump edge of world points ``(n, 2)``."""
    n = len(xy)
    role, height, dist = np.full(n, -1), np.zeros(n), np.full(n, np.inf)
    if len(footprints) == 0:
        return role, height, dist
    tree = cKDTree(xy)
    priority = [PRIORITY.index(FOOTPRINT_ROLES[int(r)]) for r in roles]
    for k in np.argsort(priority, kind="stable"):  # where bodies overlap, the later role wins
        x, y, yaw, a, b, h, ell = footprints[k]
        reach = max(a, b)
        near = tree.query_ball_point([x, y], reach + (3.0 if roles[k] == _BUMP else 0.0))
        if not near:
            continue
        near = np.asarray(near)
        lx, ly = xy[near, 0] - x, xy[near, 1] - y
        u, v = np.cos(yaw) * lx + np.sin(yaw) * ly, -np.sin(yaw) * lx + np.cos(yaw) * ly
        inside = (u / a) ** 2 + (v / b) ** 2 <= 1.0 if ell > 0.5 else (np.abs(u) <= a) & (np.abs(v) <= b)
        role[near[inside]], height[near[inside]] = roles[k], h
        if roles[k] == _BUMP:
            edge = np.where(inside, 0.0, np.maximum(np.hypot(lx, ly) - reach, 0.0))
            dist[near] = np.minimum(dist[near], edge)
    return role, height, dist


def episode_cells(ep: Episode, index: int, cell: float = 0.5) -> Cells:
    """Average an episode's label points into world cells of ``cell`` m."""
    lab = ep.labels
    key = np.floor(lab.xy / cell).astype(np.int64)
    uniq, inv, count = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    inv = inv.reshape(-1)
    mean = lambda v: np.bincount(inv, weights=v, minlength=len(uniq)) / count  # noqa: E731
    first_t = np.full(len(uniq), np.inf)
    np.minimum.at(first_t, inv, lab.t)
    frame = np.clip(np.searchsorted(ep.t, first_t) - 1, 0, ep.n_frames - 1)
    centres = (uniq + 0.5) * cell
    role, height, dist = _body_at(centres, ep.footprints, ep.footprint_role)
    return Cells(mean(lab.cost.astype(np.float64)), mean(lab.speed.astype(np.float64)),
                 ep.terrain_class[frame].astype(np.int64), role, height, dist,
                 np.floor((first_t - ep.t[0]) / 2.0).astype(np.int64), np.full(len(uniq), index))


def _keys(c: Cells, name: str) -> np.ndarray:
    sp = np.clip(np.floor(c.speed), 0, 20).astype(np.int64)
    hb = np.clip(np.round(c.height / 0.05), 0, 40).astype(np.int64)
    feature = ((c.category * 100 + sp) * 10 + c.role + 1) * 100 + hb
    distance = np.where(c.role == _BUMP, 0, 1 + np.clip(np.floor(c.bump_distance), 0, 6)).astype(np.int64)
    return {"constant": np.zeros_like(sp), "speed": sp, "class": c.category,
            "speed x class": c.category * 100 + sp,
            "speed x class x feature": feature,
            "speed x class x feature x bump distance": feature * 10 + distance,
            "episode-known oracle": c.episode * 10 + c.category}[name]


def _group_predict(fit_k: np.ndarray, fit_y: np.ndarray, k: np.ndarray, fallback: float) -> np.ndarray:
    uniq, inv = np.unique(fit_k, return_inverse=True)
    means = np.bincount(inv.reshape(-1), weights=fit_y) / np.bincount(inv.reshape(-1))
    pos = np.clip(np.searchsorted(uniq, k), 0, len(uniq) - 1)
    return np.where(uniq[pos] == k, means[pos], fallback)


def _r2(pred: np.ndarray, y: np.ndarray) -> float:
    if y.size < 2:
        return float("nan")
    var = float(np.var(y))
    return 1.0 - float(np.mean((pred - y) ** 2)) / var if var > 0 else float("nan")


def _cat(cells: Sequence[Cells]) -> Cells:
    return Cells(*[np.concatenate([getattr(c, f.name) for c in cells]) for f in fields(Cells)])


def predictability(fit: Sequence[Cells], score: Sequence[Cells], categories: Sequence[str]) -> dict:
    """R^2 per predictor and category, in label units and normalised units."""
    norm = fit_normaliser(np.concatenate([c.cost for c in fit]))
    f_all, s_all = _cat(fit), _cat(score)
    out: dict = {"normaliser": norm.to_dict(), "cells": {"fit": int(f_all.cost.size), "score": int(s_all.cost.size)}}
    for units, tf in (("label", lambda v: v), ("normalised", norm.forward)):
        fy, sy = tf(f_all.cost), tf(s_all.cost)
        res = {}
        for name in PREDICTORS:
            if name == "episode-known oracle":
                even = s_all.block % 2 == 0
                k = _keys(s_all, name)
                pred = _group_predict(k[even], sy[even], k, float(sy[even].mean()))
                mask = ~even
            else:
                pred = _group_predict(_keys(f_all, name), fy, _keys(s_all, name), float(fy.mean()))
                mask = np.ones(sy.size, bool)
            row = {"all": _r2(pred[mask], sy[mask])}
            for ci, cat in enumerate(categories):
                m = mask & (s_all.category == ci)
                row[cat] = _r2(pred[m], sy[m])
            res[name] = row
        var = lambda v: float(np.var(v)) if v.size > 1 else float("nan")  # noqa: E731
        res["variance"] = {"all": var(sy), **{cat: var(sy[s_all.category == ci]) for ci, cat in enumerate(categories)}}
        out[units] = res
    return out


def cost_statistics(episodes: Sequence[Episode]) -> dict:
    """Autocorrelation time [s] and the top-5 % variance share of each episode's IMU-rate cost."""
    tau, share = [], []
    for ep in episodes:
        c = ep.cost.astype(np.float64) - ep.cost.mean()
        if c.size < 10 or not np.any(c):
            continue
        n = c.size
        spec = np.fft.rfft(c, 2 * n)
        ac = np.fft.irfft(spec * np.conj(spec))[:n]
        ac /= ac[0]
        below = np.flatnonzero(ac < 0.5)
        dt = float(np.median(np.diff(ep.cost_t)))
        tau.append(float(below[0] * dt) if below.size else float("nan"))
        sq = np.sort(c ** 2)[::-1]
        share.append(float(sq[: max(1, int(0.05 * n))].sum() / sq.sum()))
    q = lambda v: [float(np.nanmin(v)), float(np.nanmedian(v)), float(np.nanmax(v))] if v else []  # noqa: E731
    return {"autocorrelation_s": q(tau), "top5_variance_share": q(share)}


def bump_contrast(cells: Sequence[Cells]) -> dict:
    """Mean label [label units] of cells inside a bump, beside one (edge within 3 m) and away."""
    c = _cat(cells)
    groups = {"inside": c.role == _BUMP, "beside": (c.role != _BUMP) & (c.bump_distance <= 3.0),
              "away": (c.role != _BUMP) & (c.bump_distance > 3.0)}
    out = {k: {"mean": float(c.cost[m].mean()) if m.any() else float("nan"),
               "median": float(np.median(c.cost[m])) if m.any() else float("nan"), "cells": int(m.sum())}
           for k, m in groups.items()}
    out["inside_over_beside"] = out["inside"]["mean"] / out["beside"]["mean"] if out["beside"]["mean"] else float("nan")
    out["inside_over_away"] = out["inside"]["mean"] / out["away"]["mean"] if out["away"]["mean"] else float("nan")
    return out


def local_consistency(episodes: Sequence[Episode], windows_s: Sequence[float], stride_s: float = 1.0) -> dict:
    """Per window span W (M = K = W seconds): the share of reference times whose frames in
    ``[t - W, t + W]`` all lie in one world region (episodes without ``frames/region`` are skipped)."""
    out = {}
    for w in windows_s:
        same = total = 0
        for ep in episodes:
            if np.all(ep.region < 0):
                continue
            for t in np.arange(ep.t[0] + w, ep.t[-1] - w + 1e-9, stride_s):
                r = ep.region[(ep.t >= t - w) & (ep.t <= t + w)]
                total += 1
                same += int(r.size > 0 and np.all(r == r[0]))
        out[f"{w:g}"] = same / total if total else float("nan")
    return out


def diagnose(data: str | os.PathLike, cell: float = 0.5, seed: int = 0,
             windows_s: Sequence[float] = (3.0, 4.0, 8.0)) -> dict:
    """The whole report for the collection in ``data`` (see the module docstring)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        episodes = open_dataset(data).episodes
    if len(episodes) < 2:
        raise ValueError(f"{data}: the report needs at least 2 episodes, found {len(episodes)}")
    names = episodes[0].class_names
    cells = [episode_cells(ep, i, cell) for i, ep in enumerate(episodes)]
    order = np.random.default_rng(seed).permutation(len(episodes))
    half = len(episodes) // 2
    fit, score = [cells[i] for i in order[:half]], [cells[i] for i in order[half:]]
    cats = [c for c in EVAL_CATEGORIES if c in names]
    remap = np.array([cats.index(n) if n in cats else -1 for n in names])
    for c in cells:
        c.category = remap[c.category]
    return {"data": str(data), "episodes": len(episodes), "cell_m": cell,
            "predictability": predictability(fit, score, cats), "cost": cost_statistics(episodes),
            "bump_contrast": bump_contrast(cells), "local_consistency": local_consistency(episodes, windows_s),
            "categories": cats}


def report_markdown(r: dict) -> str:
    """The report as markdown tables."""
    cats = r["categories"]
    lines = [f"Predictability of `{r['data']}` ({r['episodes']} episodes, {r['cell_m']} m cells; fitted on half "
             f"the episodes, scored on the other half)", ""]
    for units in ("normalised", "label"):
        res = r["predictability"][units]
        lines += [f"R^2 ({units} units)", "", "| predictor | " + " | ".join(cats) + " | all |",
                  "|---|" + "---|" * (len(cats) + 1)]
        for name in PREDICTORS:
            lines.append(f"| {name} | " + " | ".join(f"{res[name][c]:.3f}" for c in cats) + f" | {res[name]['all']:.3f} |")
        lines.append("| (label variance) | " + " | ".join(f"{res['variance'][c]:.4g}" for c in cats)
                     + f" | {res['variance']['all']:.4g} |")
        lines.append("")
    c, b = r["cost"], r["bump_contrast"]
    lines += ["Cost autocorrelation time (min / median / max over episodes): "
              + " / ".join(f"{v:.2f}" for v in c["autocorrelation_s"]) + " s",
              "Variance share of the top 5 % of samples: " + " / ".join(f"{v:.2f}" for v in c["top5_variance_share"]),
              f"Labels inside / beside (<= 3 m) / away from bumps: mean {b['inside']['mean']:.3f} / "
              f"{b['beside']['mean']:.3f} / {b['away']['mean']:.3f} (median {b['inside']['median']:.3f} / "
              f"{b['beside']['median']:.3f} / {b['away']['median']:.3f}); inside / beside {b['inside_over_beside']:.2f}x, "
              f"inside / away {b['inside_over_away']:.2f}x",
              "Tasks whose M + K seconds lie in one region: "
              + ", ".join(f"M = K = {w} s: {v:.2f}" for w, v in r["local_consistency"].items()), ""]
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m traversability.diagnose", description=__doc__.split("\n\n")[0])
    ap.add_argument("data")
    ap.add_argument("--out", default=None, help="folder for table.md and report.json")
    ap.add_argument("--cell", type=float, default=0.5, help="m, side of the world cells")
    ap.add_argument("--seed", type=int, default=0, help="seed of the fit / score split of the episodes")
    a = ap.parse_args(argv)
    r = diagnose(a.data, a.cell, a.seed)
    md = report_markdown(r)
    print(md)
    if a.out:
        out = Path(a.out)
        out.mkdir(parents=True, exist_ok=True)
        for name, text in (("table.md", md), ("report.json", json.dumps(r, indent=1))):
            atomic_write_text(out / name, text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

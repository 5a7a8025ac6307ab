"""Offline evaluation of the METAVerse network (metaverse.tex Sec. IV-A: Table II, Fig. 4).

    python -m traversability.evaluate --data data/sim --baseline B.pt --meta M.pt --out outputs/metaverse/eval

On the held-out (``test``) episodes of the checkpoints' split, or with ``--split all`` on every
episode of ``--data`` (a collection of another seed, which no checkpoint saw):

* **Table II analogue** (``table2.md`` / ``table2.csv``): per category (the terrain class of each
  meta-eval frame) the MSE of the predicted cost on the meta-eval window's labelled cells, for the
  baseline, METAVerse without adaptation and METAVerse after ``N_A`` inner steps on the meta-train
  window (the trained alpha). MSE in squared **normalised cost units** of the METAVerse checkpoint
  (its :class:`~traversability.normalise.CostNormaliser`, [0, 1] as in the paper; every model's
  prediction is mapped to label units by its own normaliser and back by METAVerse's), beside the
  labels' own variance in the same units (the MSE of predicting each category's mean), and the
  Spearman rank correlation between predicted and labelled cells; ``table2_intervals.md`` /
  ``.csv``: 95 % episode-bootstrap intervals of each row's R^2, of METAVerse's MSE minus the
  baseline's and of adaptation's MSE ratio (:mod:`.evaluate_intervals`).
* **Map contrast** (``contrast.md``): mean predicted cost [label units] on observed bump cells and
  on observed bare ground of test frames, and their ratio (does the picture show the terrain?).
* **Fig. 4a analogue** (``fig4a.png``): MSE over all categories against adaptation steps 0..S for
  METAVerse and for the baseline adapted the same way (METAVerse's alpha and inner clip).
* **Non-traversability** (``nontrav.md`` / ``.csv``): on observed cells of test frames, the share of
  cells of each ground-truth role (obstacle, vegetation, bump, puddle, bare ground) marked
  non-traversable at probability >= ``threshold`` (the map's, ``NONTRAV_THRESHOLD``; and at 0.7 and
  0.9, to show the trade-off), obstacles under the rim rule of :mod:`.ground_truth`.
* ``frame.png``: one frame's ground truth, predicted mean, sigma and non-traversability;
  ``frame_models.png``: that frame's mean cost by every model on one colour scale, and each one's
  non-traversability;
  ``training.png``: each run's validation curves against wall time (from its TensorBoard log).

This module scores; the tables are formatted by :mod:`.evaluate_tables` and the figures drawn by
:mod:`.evaluate_plots`.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import os
import time
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np
import torch
from tqdm import tqdm

from .adapt import adapt, parameters_of
from .atomic import atomic_write_text
from .episode_format import EVAL_CATEGORIES, FOOTPRINT_ROLES
from .episode_reader import Episode, open_dataset
from .evaluate_plots import plot_fig4a, plot_frame, plot_frame_models, plot_training
from .evaluate_intervals import contrast_interval, episode_bootstrap, write_intervals_table
from .evaluate_tables import mse, write_contrast_table, write_nontrav_table, write_table2
from .grid import BevGrid
from .ground_truth import GROUND, RIM, role_grid
from .model.batch import FrameBatch, frames_to_batch
from .model.checkpoint import load_checkpoint
from .model.config import NONTRAV_THRESHOLD
from .model.loss import LossConfig
from .model.network import MetaVerseNet
from .normalise import CostNormaliser
from .online_config import inner_loop_of
from .windows import WindowConfig, WindowDataset

ROLES = ("obstacle", "vegetation", "bump", "puddle", "ground")


@dataclass(frozen=True)
class EvalConfig:
    max_steps: int = 10  # adaptation steps of the Fig. 4a curve
    stride_s: float = 8.0  # s between reference times of the evaluated windows
    max_windows: int = 60  # windows evaluated (evenly spread over the test split)
    nontrav_frames: int = 80  # frames scored for non-traversability
    threshold: float = NONTRAV_THRESHOLD  # non-traversability probability at or above which a cell is marked
    adapt_lr: float = 0.0  # SGD step of the adaptation; 0 = the METAVerse checkpoint's alpha
    # Table II's windows are predicted a window's frames at a time; False: the pillar nets'
    # statistics over those frames (as in training), True: per frame (as the env predicts a sweep)
    frame_stats: bool = False


def adaptation_curves(models: dict[str, tuple[MetaVerseNet, dict]], episodes: Sequence[Episode], n_frames: int,
                      cfg: EvalConfig, lr: float, grad_clip: float = 0.0, progress: bool = True,
                      norm: CostNormaliser | None = None, keep_steps: Sequence[int] = (),
                      window: tuple[float, float] = (8.0, 8.0), scope: str = "all") -> dict:
    """Per model, step and category: summed squared error [``norm`` units^2] and labelled-cell
    count. Every model is adapted alike in its own units: plain SGD steps at ``lr`` (inner gradient
    clipped at ``grad_clip``). ``norm``: the units of the scores (default: the first model's).
    ``keep_steps``: steps whose (prediction, label) pairs are kept per category for rank statistics.
    ``window``: (M, K) [s], the meta-train and meta-eval spans (the checkpoint's,
    :func:`~traversability.online_config.inner_loop_of`);
    ``scope``: the adapted parameters ("all" or "head", METAVerse's meta-training scope)."""
    wc = WindowConfig(past_s=window[0], future_s=window[1], n_train=n_frames, n_eval=n_frames, stride_s=cfg.stride_s)
    any_model = next(iter(models.values()))[0]
    ds = WindowDataset(episodes, wc, any_model.cfg.grid, augment=None)
    idx = np.unique(np.linspace(0, len(ds) - 1, min(cfg.max_windows, len(ds))).astype(int)) if len(ds) else []
    cats = list(EVAL_CATEGORIES)
    n_ep = len(ds.episodes)
    # per episode of the dataset, for the episode bootstrap (evaluate_intervals); acc is their sum
    by_ep = {name: np.zeros((n_ep, cfg.max_steps + 1, len(cats), 2)) for name in models}
    label_ep = np.zeros((n_ep, len(cats), 3))  # count, sum, sum of squares of labels (norm units)
    norm = norm or next(iter(models.values()))[1]["normaliser"]
    pairs = {(name, s): {c: [] for c in cats} for name in models for s in keep_steps}
    losses = {name: LossConfig.of_checkpoint(payload.get("train_config")) for name, (_, payload) in models.items()}
    for w in tqdm(idx, desc="adaptation", disable=not progress):
        sup_fs, qry_fs = ds.load(int(w), np.random.default_rng(0))
        ep = ds.episodes[qry_fs.episode]
        frame_cat = [ep.class_names[c] for c in ep.terrain_class[qry_fs.frames]]
        for name, (model, payload) in models.items():
            own = payload["normaliser"]
            sup, qry = frames_to_batch(sup_fs, model.cfg, own), frames_to_batch(qry_fs, model.cfg, own)
            target = norm.forward(torch.from_numpy(qry_fs.cost))
            params = {n: p.detach() for n, p in parameters_of(model).items()}
            for step in range(cfg.max_steps + 1):
                if step:
                    params = adapt(model, params, sup, 1, lr, scope, losses[name], grad_clip=grad_clip)
                pred = norm.forward(own.inverse(_predict(model, params, qry, cfg.frame_stats)))
                se = (pred - target) ** 2
                for f, cat in enumerate(frame_cat):
                    if cat in cats:
                        m = qry.mask[f]
                        by_ep[name][qry_fs.episode, step, cats.index(cat)] += (float(se[f][m].sum()), int(m.sum()))
                        if (name, step) in pairs:
                            pairs[(name, step)][cat].append(np.stack([pred[f][m].numpy(), target[f][m].numpy()], 1))
        for f, cat in enumerate(frame_cat):
            if cat in cats:
                c = norm.forward(qry_fs.cost[f][qry_fs.mask[f]].astype(np.float64))
                label_ep[qry_fs.episode, cats.index(cat)] += (c.size, c.sum(), (c ** 2).sum())
    ranks = {key: {c: spearman(np.concatenate(v)) if v else float("nan") for c, v in per.items()}
             for key, per in pairs.items()}
    used = label_ep.sum(axis=(1, 2)) > 0  # episodes that gave a scored window
    return {"acc": {name: a.sum(axis=0) for name, a in by_ep.items()}, "labels": label_ep.sum(axis=0),
            "categories": cats, "windows": len(idx), "spearman": ranks,
            "by_episode": {name: a[used] for name, a in by_ep.items()}, "labels_by_episode": label_ep[used]}


def spearman(pairs: np.ndarray) -> float:
    """Spearman rank correlation of the columns of ``pairs (n, 2)`` (average ranks for ties)."""
    from scipy.stats import spearmanr

    if len(pairs) < 3 or np.ptp(pairs[:, 0]) == 0 or np.ptp(pairs[:, 1]) == 0:
        return float("nan")
    return float(spearmanr(pairs[:, 0], pairs[:, 1]).statistic)


def spread_frames(episodes: Sequence[Episode], n: int) -> list[tuple[int, int]]:
    """Up to ``n`` (episode, frame) pairs evenly spread over the frames of episodes with footprints."""
    frames = [(e, k) for e, ep in enumerate(episodes) if len(ep.footprints) for k in range(ep.n_frames)]
    pick = np.unique(np.linspace(0, len(frames) - 1, min(n, len(frames))).astype(int)) if frames else []
    return [frames[int(i)] for i in pick]


def score_frames(model: MetaVerseNet, episodes: Sequence[Episode], cfg: EvalConfig, thresholds: Sequence[float],
                 norm: CostNormaliser | None = None) -> tuple[dict, dict | None]:
    """One prediction per frame of :func:`spread_frames` for both frame scores:

    * the non-traversability sweep: per threshold, the share of observed cells of each role marked
      non-traversable (probability at or above the threshold);
    * with ``norm`` (the model's normaliser), the map contrast: mean predicted cost [label units] on
      observed bump cells and on observed bare ground, and their ratio (None without ``norm``).
    """
    picked = spread_frames(episodes, cfg.nontrav_frames)
    marked = {th: {r: 0 for r in ROLES} for th in thresholds}
    total = {r: 0 for r in ROLES}
    by_ep = np.zeros((len(episodes), 2, 2))  # per episode: [bump, ground] x [summed cost, cells]
    bodies = [0, {th: 0 for th in thresholds}]  # obstacle bodies in view, and of them flagged per threshold
    for e, k in picked:
        ep = episodes[e]
        pred = model.predict([ep.points(k)], [float(ep.speed[k])])
        prob, obs = pred.nontrav_prob[0].numpy(), pred.occupied[0].numpy()
        roles = role_grid(ep.footprints, ep.footprint_role, ep.pose[k], model.cfg.grid)
        for seen, flagged in _obstacle_bodies(ep, k, model.cfg.grid, obs, prob, thresholds):
            bodies[0] += seen
            for th, f in zip(thresholds, flagged):
                bodies[1][th] += f
        for r in ROLES:
            sel = obs & (roles == (GROUND if r == "ground" else FOOTPRINT_ROLES.index(r)))
            total[r] += int(sel.sum())
            for th in thresholds:
                marked[th][r] += int((sel & (prob >= th)).sum())
        if norm is not None:
            mu = norm.inverse(pred.mu[0].numpy())
            for i, code in enumerate((FOOTPRINT_ROLES.index("bump"), GROUND)):
                sel = obs & (roles == code)
                by_ep[e, i] += (float(mu[sel].sum()), int(sel.sum()))
    sweep = {th: {r: {"cells": total[r], "marked": marked[th][r],
                      "rate": marked[th][r] / total[r] if total[r] else float("nan")} for r in ROLES}
             | {"_frames": {"cells": len(picked), "marked": 0, "rate": float("nan")},
                "obstacle_bodies": {"cells": bodies[0], "marked": bodies[1][th],
                                    "rate": bodies[1][th] / bodies[0] if bodies[0] else float("nan")}}
             for th in thresholds}
    if norm is None:
        return sweep, None
    sums = {r: (float(by_ep[:, i, 0].sum()), int(by_ep[:, i, 1].sum())) for i, r in enumerate(("bump", "ground"))}
    contrast = {r: (s / n if n else float("nan")) for r, (s, n) in sums.items()}
    contrast["ratio"] = contrast["bump"] / contrast["ground"] if contrast["ground"] else float("nan")
    contrast["cells"] = {r: n for r, (_, n) in sums.items()}
    contrast["frames"] = len(picked)
    used = by_ep[:, :, 1].sum(axis=1) > 0
    contrast["interval"] = contrast_interval(by_ep[used]) if used.sum() >= 2 else None
    return sweep, contrast


def _obstacle_bodies(ep: Episode, k: int, grid: BevGrid, observed: np.ndarray, prob: np.ndarray,
                     thresholds: Sequence[float]):
    """For each obstacle body with at least one observed cell under the rim rule in frame ``k``:
    ``(1, [flagged at threshold th])``, flagged = any cell of its footprint (rim included) at or
    above ``th``. What a controller needs is every obstacle flagged somewhere, not every cell."""
    oid = FOOTPRINT_ROLES.index("obstacle")
    for b in np.flatnonzero(ep.footprint_role == oid):
        cells = role_grid(ep.footprints[b:b + 1], ep.footprint_role[b:b + 1], ep.pose[k], grid)
        if not (observed & (cells == oid)).any():
            continue
        peak = float(prob[(cells == oid) | (cells == RIM)].max())
        yield 1, [int(peak >= th) for th in thresholds]


def _predict(model: MetaVerseNet, params, batch: FrameBatch, frame_stats: bool = False) -> torch.Tensor:
    from torch.func import functional_call

    with torch.no_grad():
        mu, _, _ = functional_call(model, {**params, **dict(model.named_buffers())}, (batch.pillars, batch.speed),
                                   {"with_nontrav": False, "frame_stats": frame_stats})
    return mu


def nontrav_sweep(model: MetaVerseNet, episodes: Sequence[Episode], cfg: EvalConfig,
                  thresholds: Sequence[float]) -> dict[float, dict[str, dict[str, float]]]:
    """Per threshold, the share of observed cells of each role marked non-traversable (probability
    at or above the threshold); one prediction and one ground-truth grid per frame."""
    return score_frames(model, episodes, cfg, thresholds)[0]


def nontrav_rates(model: MetaVerseNet, episodes: Sequence[Episode], cfg: EvalConfig) -> dict[str, dict[str, float]]:
    """Share of observed cells of each role marked non-traversable (threshold ``cfg.threshold``)."""
    return nontrav_sweep(model, episodes, cfg, [cfg.threshold])[cfg.threshold]


def _showcase_frame(episodes: Sequence[Episode], grid: BevGrid) -> tuple[Episode, int]:
    """(episode, frame) with obstacles and vegetation in view for the picture: of every tenth
    frame of the episodes with footprints, the one with most cells of the rarer of the two."""
    best, best_n = (episodes[0], 0), -1
    for ep in episodes:
        if not len(ep.footprints):
            continue
        for k in range(0, ep.n_frames, max(1, ep.n_frames // 10)):
            r = role_grid(ep.footprints, ep.footprint_role, ep.pose[k], grid)
            n = min(int((r == FOOTPRINT_ROLES.index("obstacle")).sum()), int((r == FOOTPRINT_ROLES.index("vegetation")).sum()))
            if n > best_n:
                best, best_n = (ep, k), n
    return best


def _run_dir(ckpt: Path, payload: dict) -> Path:
    """The training folder of a checkpoint: its own folder, or the one train_nontrav recorded."""
    if (ckpt.parent / "tb").is_dir():
        return ckpt.parent
    run = payload["train_config"].get("nontrav", {}).get("run")
    return Path(run) if run else ckpt.parent


def evaluate(data: str | os.PathLike, baseline: str | os.PathLike, meta: str | os.PathLike, out: str | os.PathLike,
             cfg: EvalConfig = EvalConfig(), threads: int = 0, progress: bool = True, split: str = "test",
             extra: dict[str, str | os.PathLike] | None = None) -> dict:
    """Write every output above to ``out``; returns the summary (also ``out/eval.json``).
    ``split``: which part of the checkpoints' split to score ("test"; "val" for tiny collections), or
    "all": every episode of ``data`` (meant for a collection the checkpoints never saw).
    ``extra``: further checkpoints by row label (e.g. a second-order run, the point-wise network), scored alike."""
    t0 = time.perf_counter()
    if threads:
        torch.set_num_threads(threads)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    b_model, b_pay = load_checkpoint(baseline, kind="baseline")
    m_model, m_pay = load_checkpoint(meta, kind="metaverse")
    parts = m_pay["train_config"].get("split", {})
    if split != "all" and parts.get(split) != b_pay["train_config"].get("split", {}).get(split):
        warnings.warn("baseline and METAVerse checkpoints were trained on different splits", stacklevel=2)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        opened = open_dataset(data)
    test = (list(opened.episodes) if split == "all"
            else [ep for ep in opened.episodes if ep.path.name in set(parts.get(split, []))])
    if not test:
        raise ValueError(f"{data}: none of the checkpoint's {split} episodes {parts.get(split)} are there")
    mcfg = m_pay["train_config"]["config"]
    inner = inner_loop_of(m_pay["train_config"])
    n_steps = inner.steps
    if cfg.max_steps < n_steps:  # the table's adapted row is the curve at N_A steps
        cfg = dataclasses.replace(cfg, max_steps=n_steps)
    models = {"baseline": (b_model, b_pay), "metaverse": (m_model, m_pay)}
    for label, path in (extra or {}).items():
        models[label] = load_checkpoint(path)  # any kind: a second METAVerse run, the point-wise network
    labels = list(extra or {})
    lr = cfg.adapt_lr if cfg.adapt_lr > 0 else inner.lr
    res = adaptation_curves(models, test, int(mcfg["n_frames"]), cfg, lr, inner.grad_clip, progress,
                            norm=m_pay["normaliser"], keep_steps=(0, n_steps), window=(inner.window_s, inner.window_s),
                            scope=inner.scope)
    rows = write_table2(res, n_steps, out, labels)
    boot = episode_bootstrap(res, n_steps, labels) if len(res["labels_by_episode"]) >= 2 else None
    if boot is not None:
        write_intervals_table(boot, out / "table2_intervals")
    plot_fig4a(res, out, labels)
    ths = sorted({cfg.threshold, 0.7, 0.9})
    scored = {name: score_frames(models[name][0], test, cfg, ths, models[name][1]["normaliser"])
              for name in ("metaverse", "baseline", *labels)}
    nt = {name: sweep for name, (sweep, _) in scored.items()}
    write_nontrav_table(nt, ROLES, out / "nontrav")
    best = _showcase_frame(test, m_model.cfg.grid)
    plot_frame(m_model, best[0], best[1], m_pay["normaliser"], out / "frame.png")
    plot_frame_models({name: (models[name][0], models[name][1]["normaliser"]) for name in ("metaverse", "baseline", *labels)},
                      best[0], best[1], out / "frame_models.png")
    contrast = {name: scored[name][1] for name in ("metaverse", "baseline", *labels)}
    write_contrast_table(contrast, out / "contrast")
    # a checkpoint's run folder holds its TensorBoard log (train.py's OUT/final.pt, OUT/tb); a
    # checkpoint elsewhere (e.g. after train_nontrav) names the run it came from
    runs = {"baseline (own val frames)": (baseline, b_pay), "METAVerse (own val windows)": (meta, m_pay),
            **{k: (v, models[k][1]) for k, v in (extra or {}).items()}}
    plot_training({k: _run_dir(Path(p), pay) for k, (p, pay) in runs.items()}, out / "training.png")
    summary = {"table2": rows, "table2_intervals": boot, "nontrav": nt, "contrast": contrast, "windows": res["windows"], "test_episodes": [e.path.name for e in test],
               "curves": {n: [mse(r) for r in a.sum(axis=1)] for n, a in res["acc"].items()},
               "wall_s": time.perf_counter() - t0, "config": cfg.__dict__}
    atomic_write_text(out / "eval.json", json.dumps(summary, indent=1))
    return summary


def labelled_paths(ap: argparse.ArgumentParser, items: Sequence[str], what: str) -> dict[str, str]:
    """``["LABEL=PATH", ...]`` -> ``{label: path}``; a usage error naming ``what`` for an item without ``=``."""
    out = {}
    for item in items:
        if "=" not in item:
            ap.error(f"{what} wants LABEL=PATH, got {item!r}")
        label, path = item.split("=", 1)
        out[label] = path
    return out


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m traversability.evaluate", description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", required=True)
    ap.add_argument("--baseline", required=True, help="baseline checkpoint (final.pt)")
    ap.add_argument("--meta", required=True, help="METAVerse checkpoint (final.pt)")
    ap.add_argument("--out", required=True)
    ap.add_argument("--threads", type=int, default=0)
    ap.add_argument("--split", default="test", choices=["test", "val", "train", "all"])
    ap.add_argument("--extra", action="append", default=[], metavar="LABEL=PATH",
                    help="a further METAVerse checkpoint to score, e.g. 'METAVerse (2nd order)=run/final.pt'")
    ap.add_argument("--no-progress", action="store_true")
    for name, default in EvalConfig().__dict__.items():
        if isinstance(default, bool):
            ap.add_argument("--" + name.replace("_", "-"), action="store_true")
        else:
            ap.add_argument("--" + name.replace("_", "-"), type=type(default), default=default)
    a = ap.parse_args(argv)
    cfg = EvalConfig(**{k: getattr(a, k) for k in EvalConfig().__dict__})
    extra = labelled_paths(ap, a.extra, "--extra")
    s = evaluate(a.data, a.baseline, a.meta, a.out, cfg, a.threads, not a.no_progress, a.split, extra)
    print((Path(a.out) / "table2.md").read_text())
    if (Path(a.out) / "table2_intervals.md").exists():
        print((Path(a.out) / "table2_intervals.md").read_text())
    print((Path(a.out) / "nontrav.md").read_text())
    print(f"wall {s['wall_s']:.0f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

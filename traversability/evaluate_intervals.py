"""How sure the Table II analogue is: episode bootstrap intervals (metaverse.tex Table II).

A held-out collection has a few episodes, each with its own vehicle and hidden ground properties,
and the cells of one episode are far from independent (neighbouring cells share an impact, a
window shares its vehicle). So the unit resampled here is the **episode**: each bootstrap draw
takes the collection's episodes with replacement and recomputes, per category, every score from
the per-episode sums the evaluation kept (:func:`~traversability.evaluate.adaptation_curves`'s
``by_episode``), so each interval says how much the figure would move on another collection of
the same size from the same world.

Per category (and over all categories), with ``R^2 = 1 - MSE / variance`` and the variance of the
resampled labels (the MSE of their own mean):

* ``R^2`` of every row (baseline, METAVerse unadapted and after ``N_A`` steps, the extra rows);
* ``MSE(METAVerse) - MSE(baseline)``, unadapted and adapted (negative: METAVerse better), paired:
  both from the same draw;
* ``MSE(adapted) / MSE(unadapted)`` of METAVerse (the goal's <= 0.7);

and, from the frame scores, the map contrast (mean predicted cost on bump cells over that on bare
ground, :func:`contrast_interval`).

Intervals are the 2.5th and 97.5th percentiles of ``draws`` draws from a seeded generator
(percentile bootstrap; a draw without a category's cells is left out of that category).
"""
from __future__ import annotations

from typing import Sequence

import numpy as np

from .evaluate_tables import write_rows

__all__ = ["contrast_interval", "episode_bootstrap", "write_intervals_table"]


def _scores(weights: np.ndarray, se: np.ndarray, lab: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per draw and category: (MSE, label variance). ``weights (D, E)`` episode multiplicities,
    ``se (E, C, 2)`` [summed squared error, cells], ``lab (E, C, 3)`` [cells, sum, sum of squares]."""
    with np.errstate(divide="ignore", invalid="ignore"):
        err = weights @ se[..., 0] / (weights @ se[..., 1])
        n, s, s2 = (weights @ lab[..., i] for i in range(3))
        var = s2 / n - (s / n) ** 2
    return err, var


def episode_bootstrap(res: dict, n_steps: int, extra: Sequence[str] = (), draws: int = 2000,
                      seed: int = 0) -> dict:
    """Episode bootstrap of :func:`~traversability.evaluate.adaptation_curves`' result (which must
    hold ``by_episode`` and ``labels_by_episode``). Returns ``{"categories": [...] + ["all"],
    "episodes": E, "draws": D, "rows": {label: (lo, hi) per category}}`` with the point estimate
    beside each interval (``"point"``)."""
    per_ep, lab = res["by_episode"], res["labels_by_episode"]  # name -> (E, S + 1, C, 2); (E, C, 3)
    E = lab.shape[0]
    if E < 2:
        raise ValueError(f"episode bootstrap: needs at least 2 scored episodes, got {E}")
    rng = np.random.default_rng(seed)
    w = rng.multinomial(E, np.full(E, 1.0 / E), size=draws).astype(np.float64)  # (D, E)
    ones = np.ones((1, E))

    def with_all(a: np.ndarray) -> np.ndarray:  # append the all-categories column
        return np.concatenate([a, a.sum(axis=1, keepdims=True)], axis=1)

    lab_all = with_all(lab)
    scores: dict[str, tuple[np.ndarray, np.ndarray]] = {}  # label -> (draws (D, C+1), point (C+1,))

    def mse_of(name: str, step: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        se = with_all(per_ep[name][:, step])
        d, var_d = _scores(w, se, lab_all)
        p, var_p = _scores(ones, se, lab_all)
        return d, var_d, p[0], var_p[0]

    models = [("baseline", "Baseline"), ("metaverse", "METAVerse")] + [(n, n) for n in extra]
    mses = {}
    for name, label in models:
        for step, tag in ((0, "no"), (n_steps, f"yes ({n_steps} steps)")):
            d, var_d, p, var_p = mse_of(name, step)
            mses[(name, step)] = (d, p)
            scores[f"R^2 {label}, adaptation {tag}"] = (1 - d / var_d, 1 - p / var_p)
    for step, tag in ((0, "no"), (n_steps, f"{n_steps} steps")):
        (dm, pm), (db, pb) = mses[("metaverse", step)], mses[("baseline", step)]
        scores[f"MSE METAVerse - baseline, adaptation {tag}"] = (dm - db, pm - pb)
    (da, pa), (d0, p0) = mses[("metaverse", n_steps)], mses[("metaverse", 0)]
    with np.errstate(divide="ignore", invalid="ignore"):
        scores[f"MSE ratio METAVerse adapted ({n_steps} steps) / unadapted"] = (da / d0, pa / p0)
    rows = {}
    for label, (d, p) in scores.items():
        lo = np.array([np.nanpercentile(c, 2.5) if np.isfinite(c).any() else np.nan for c in d.T])
        hi = np.array([np.nanpercentile(c, 97.5) if np.isfinite(c).any() else np.nan for c in d.T])
        rows[label] = {"point": p.tolist(), "lo": lo.tolist(), "hi": hi.tolist()}
    return {"categories": list(res["categories"]) + ["all"], "episodes": int(E), "draws": int(draws), "rows": rows}


def write_intervals_table(boot: dict, stem) -> list[list[str]]:
    """``boot`` (:func:`episode_bootstrap`) as ``stem.md`` / ``stem.csv``: per row and category
    the point estimate and its 95 % interval, ``0.12 [-0.05, 0.27]``."""
    rows = [["Score (episode bootstrap, 95 %)"] + boot["categories"]]
    for label, r in boot["rows"].items():
        rows.append([label] + [f"{p:.3f} [{lo:.3f}, {hi:.3f}]" for p, lo, hi in zip(r["point"], r["lo"], r["hi"])])
    rows.append([f"({boot['episodes']} episodes, {boot['draws']} draws)"] + ["-"] * len(boot["categories"]))
    write_rows(rows, stem)
    return rows


def contrast_interval(by_episode: np.ndarray, draws: int = 2000, seed: int = 0) -> list[float]:
    """95 % episode-bootstrap interval ``[lo, hi]`` of the map contrast from per-episode sums
    ``by_episode (E, 2, 2)``: [bump cells, bare ground] x [summed predicted cost, cells]."""
    E = len(by_episode)
    if E < 2:
        raise ValueError(f"contrast interval: needs at least 2 episodes, got {E}")
    w = np.random.default_rng(seed).multinomial(E, np.full(E, 1.0 / E), size=draws).astype(np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        mean = (w @ by_episode[:, :, 0]) / (w @ by_episode[:, :, 1])  # (D, 2)
        ratio = mean[:, 0] / mean[:, 1]
    ratio = ratio[np.isfinite(ratio)]
    return [float(np.percentile(ratio, 2.5)), float(np.percentile(ratio, 97.5))] if ratio.size else [float("nan")] * 2

"""The episode collection on the command line, and the one import for all of the dataset code.

    python -m traversability.dataset summary data/sim     # Table I analogue per terrain category

:func:`summarise` computes that table. The dataset code lives in modules of one job each (the
layout is described in docs/DATASET.md); their names are re-exported here, so
``from traversability.dataset import X`` keeps working:

* :mod:`.episode_format`: format name / version, :data:`FOOTPRINT_ROLES`, :data:`EVAL_CATEGORIES`,
  :class:`EpisodeMeta`, :class:`DatasetFormatError`;
* :mod:`.episode_writer`: :class:`EpisodeWriter` (streaming), :func:`write_episode` (one call),
  :func:`episode_labels` (a file's eq. 1 costs and labels); atomic publication of ``<name>.h5``;
* :mod:`.episode_reader`: :class:`Episode`, :func:`open_dataset` (skips ``*.tmp``, reports bad
  files), :func:`split_episodes`;
* :mod:`.windows`: :class:`WindowDataset` (tau(t-M, t) / tau(t, t+K) windows, Sec. III-B, IV-A),
  :class:`FrameDataset` (plain frames), :class:`FrameSet`, :func:`torch_dataset`.
"""
from __future__ import annotations

import argparse
import sys
import warnings
from typing import Sequence

import numpy as np

from .episode_format import (EVAL_CATEGORIES, FOOTPRINT_ROLES, FORMAT_NAME, FORMAT_VERSION, DatasetFormatError,
                             EpisodeMeta)
from .episode_reader import Episode, OpenedDataset, open_dataset, split_episodes
from .episode_writer import EpisodeData, EpisodeWriter, episode_labels, write_episode
from .windows import FrameDataset, FrameSet, WindowConfig, WindowDataset, torch_dataset

__all__ = ["FORMAT_NAME", "FORMAT_VERSION", "EVAL_CATEGORIES", "FOOTPRINT_ROLES", "DatasetFormatError",
           "EpisodeMeta", "EpisodeWriter", "EpisodeData", "write_episode", "episode_labels", "Episode",
           "OpenedDataset", "open_dataset", "split_episodes", "WindowConfig", "FrameSet", "WindowDataset",
           "FrameDataset", "torch_dataset", "summarise", "main"]


def summarise(episodes: Sequence[Episode]) -> dict[str, dict[str, float]]:
    """Table I analogue: per terrain category, total length [s] and std of the cost c_t.
    Each IMU sample takes the class of the latest frame at or before it."""
    acc: dict[str, list[np.ndarray]] = {}
    for ep in episodes:
        k = np.clip(np.searchsorted(ep.t, ep.cost_t, "right") - 1, 0, ep.n_frames - 1)
        names = np.asarray(ep.class_names)[ep.terrain_class[k]]
        for name in np.unique(names):
            acc.setdefault(str(name), []).append(ep.cost[names == name])
    rate = {ep.path: 1.0 / float(np.median(np.diff(ep.cost_t))) for ep in episodes if len(ep.cost_t) > 1}
    r = float(np.median(list(rate.values()))) if rate else 1.0
    out = {}
    for name in list(EVAL_CATEGORIES) + sorted(set(acc) - set(EVAL_CATEGORIES)):
        c = np.concatenate(acc.get(name, [np.empty(0)]))
        out[name] = {"total_len_s": c.size / r, "cost_std": float(np.std(c)) if c.size else float("nan")}
    return out


def main(argv: Sequence[str] | None = None) -> int:
    """``summary DIR``: print the Table I analogue of the collection in ``DIR``; returns 0."""
    ap = argparse.ArgumentParser(prog="python -m traversability.dataset")
    sub = ap.add_subparsers(dest="cmd", required=True)
    sp = sub.add_parser("summary", help="Table I analogue: length and cost std per category")
    sp.add_argument("dir")
    a = ap.parse_args(argv)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # reported below instead
        ds = open_dataset(a.dir)
    for msg in ds.bad:
        print(f"skipped: {msg}", file=sys.stderr)
    s = summarise(ds.episodes)
    print(f"{len(ds.episodes)} episodes in {a.dir}")
    print(f"{'category':<16}{'Total Len (s)':>15}{'STDEV of Cost':>15}")
    for name, v in s.items():
        print(f"{name:<16}{v['total_len_s']:>15.1f}{v['cost_std']:>15.4f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

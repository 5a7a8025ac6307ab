"""What a training run reads: the episode split (80/10/10 by episode), the label normalisation
fitted on the training labels, and the task sources (meta-learning windows or plain frames,
augmented and pillarised per item) in a reproducible per-epoch order.
"""
from __future__ import annotations

import os
import warnings
from dataclasses import dataclass
from typing import Sequence

import numpy as np
import torch

from .augment import AugmentConfig
from .episode_reader import Episode, open_dataset, split_episodes
from .model.batch import frames_to_batch
from .model.config import ModelConfig
from .normalise import CostNormaliser, fit_normaliser
from .train_config import TrainConfig
from .windows import FrameDataset, WindowConfig, WindowDataset


class TaskSource(torch.utils.data.Dataset):
    """Item ``i`` of epoch ``e`` -> (support, query) :class:`FrameBatch` (meta) or one frame's
    batch (baseline), augmented with ``default_rng([seed, e, i])``, pillarised in the worker."""

    def __init__(self, ds: WindowDataset | FrameDataset, cfg: ModelConfig, normaliser: CostNormaliser, seed: int):
        """``ds``'s items as batches of ``cfg`` in ``normaliser``'s units; ``epoch`` is set by the loop."""
        self.ds, self.cfg, self.normaliser, self.seed, self.epoch = ds, cfg, normaliser, seed, 0

    def __len__(self) -> int:
        return len(self.ds)

    def __getitem__(self, i: int):
        out = self.ds.load(int(i), np.random.default_rng([self.seed, self.epoch, int(i)]))
        if isinstance(out, tuple):
            return tuple(frames_to_batch(o, self.cfg, self.normaliser) for o in out)
        return frames_to_batch(out, self.cfg, self.normaliser)


def collate_items(items: list) -> list:
    """A ``DataLoader`` batch as the plain list of its items (clouds are ragged; the step builds
    the batch)."""
    return items


def epoch_order(n: int, seed: int, epoch: int) -> np.ndarray:
    """The permutation of ``n`` items used in ``epoch`` (reproducible from ``seed``)."""
    return np.random.default_rng([seed, 7919, epoch]).permutation(n)


def normaliser_of(episodes: Sequence[Episode], kind: str, q: float) -> CostNormaliser:
    """The label normalisation fitted on the training episodes' label costs."""
    c = np.concatenate([ep.labels.cost for ep in episodes]) if episodes else np.empty(0)
    if c.size == 0:
        raise ValueError("no label costs in the training episodes")
    return fit_normaliser(c, kind, q)


@dataclass
class Splits:
    """The episodes of each split and their file names (stored in the checkpoint)."""

    train: list[Episode]
    val: list[Episode]
    test: list[Episode]
    names: dict[str, list[str]]


def load_splits(data: str | os.PathLike, split_seed: int) -> Splits:
    """The complete episodes of ``data`` split 80/10/10 by episode (bad files skipped silently)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        opened = open_dataset(data)
    if not opened.episodes:
        raise ValueError(f"{data}: no complete episodes (bad files: {len(opened.bad)})")
    by_path = {ep.path: ep for ep in opened.episodes}
    parts = split_episodes(list(by_path), {"train": 0.8, "val": 0.1, "test": 0.1}, split_seed)
    if not parts["val"]:  # tiny collections: borrow one training episode for validation
        parts["val"] = parts["train"][-1:]
    eps = {k: [by_path[p] for p in v] for k, v in parts.items()}
    return Splits(eps["train"], eps["val"], eps["test"], {k: [p.name for p in v] for k, v in parts.items()})


def make_source(episodes: Sequence[Episode], tc: TrainConfig, cfg: ModelConfig,
                augment: AugmentConfig | None) -> WindowDataset | FrameDataset:
    """Meta-learning windows (M = K = ``tc.window_s`` s, ``tc.n_frames`` frames each) or plain
    frames, by ``tc.mode``."""
    if tc.mode == "meta":
        wc = WindowConfig(past_s=tc.window_s, future_s=tc.window_s, n_train=tc.n_frames, n_eval=tc.n_frames)
        return WindowDataset(episodes, wc, cfg.grid, augment)
    return FrameDataset(episodes, cfg.grid, augment)

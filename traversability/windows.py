"""Training samples from episodes (Sec. III-B, IV-A): meta-learning windows and plain frames.

:class:`WindowDataset` gives the tau(t-M, t) meta-train / tau(t, t+K) meta-eval windows of
:class:`WindowConfig` (MAML's tasks), :class:`FrameDataset` single frames for the non-meta
baseline; both return :class:`FrameSet` (clouds and labels augmented with one drawn transform,
labels rasterised into the BEV grid). :func:`torch_dataset` wraps either for a ``DataLoader``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from .augment import IDENTITY, AugmentConfig, Transform2D, sample_transform
from .episode_reader import Episode
from .grid import BevGrid, grid_preset
from .labels import rasterise_labels


@dataclass(frozen=True)
class WindowConfig:
    """Meta-learning window (Sec. III-B, IV-A): tau(t-M, t) meta-train, tau(t, t+K) meta-eval."""

    past_s: float = 8.0  # s, M
    future_s: float = 8.0  # s, K
    n_train: int = 8  # LiDAR frames in meta-train
    n_eval: int = 8  # LiDAR frames in meta-eval
    stride_s: float = 1.0  # s, spacing of reference times t
    label_mode: str = "window"  # "window": labels from driving inside the window's own span; "frame": stored span

    def __post_init__(self) -> None:
        for name in ("past_s", "future_s", "stride_s"):
            if not getattr(self, name) > 0:
                raise ValueError(f"WindowConfig.{name} must be > 0, got {getattr(self, name)}")
        for name in ("n_train", "n_eval"):
            if getattr(self, name) < 1:
                raise ValueError(f"WindowConfig.{name} must be >= 1, got {getattr(self, name)}")
        if self.label_mode not in ("window", "frame"):
            raise ValueError(f"WindowConfig.label_mode must be 'window' or 'frame', got {self.label_mode!r}")


@dataclass
class FrameSet:
    """Frames after augmentation and rasterisation."""

    episode: int  # index into the dataset's episodes
    frames: np.ndarray  # (n,) frame indices
    t: np.ndarray  # (n,) s
    speed: np.ndarray  # (n,) float32 m/s (network input, Sec. III-A)
    points: list[np.ndarray]  # n clouds (N_k, 3) float32, augmented vehicle frame
    label_points: list[np.ndarray]  # n (M_k, 3) float32 [x, y, cost], augmented
    cost: np.ndarray  # (n, H, W) float32 mean label cost
    mask: np.ndarray  # (n, H, W) bool, labelled cells
    transform: Transform2D


def _frameset(ep: Episode, ei: int, idx: np.ndarray, spans: list[tuple[float, float] | None],
              grid: BevGrid, tf: Transform2D) -> FrameSet:
    """Frames ``idx`` of episode ``ep`` (index ``ei``) under transform ``tf``, labelled from the
    driving in each frame's span ``(t0, t1)`` [s] (None: the span stored at write time)."""
    pts, labs, costs, masks = [], [], [], []
    for k, span in zip(idx, spans):
        pts.append(tf.apply(ep.points(int(k))))
        lab = tf.apply(ep.label_points(int(k), *(span or (None, None))))
        c, m = rasterise_labels(lab, grid)
        labs.append(lab), costs.append(c), masks.append(m)
    return FrameSet(ei, idx, ep.t[idx], ep.speed[idx], pts, labs, np.stack(costs), np.stack(masks), tf)


class WindowDataset:
    """Windows of each episode; a window never crosses an episode (sequence) end, nor a frame gap
    longer than 3 frame periods. One augmentation per window (shared by meta-train and meta-eval)."""

    def __init__(self, episodes: Sequence[Episode], cfg: WindowConfig = WindowConfig(),
                 grid: BevGrid = grid_preset("cpu"), augment: AugmentConfig | None = AugmentConfig()):
        """Index every window of ``episodes``: reference times ``t`` every ``cfg.stride_s`` s."""
        self.episodes, self.cfg, self.grid, self.augment = list(episodes), cfg, grid, augment
        self.index: list[tuple[int, np.ndarray, np.ndarray, float]] = []
        for ei, ep in enumerate(self.episodes):
            dt = float(np.median(np.diff(ep.t))) if ep.n_frames > 1 else math.inf
            for t in np.arange(ep.t[0] + cfg.past_s, ep.t[-1] - cfg.future_s + 1e-9, cfg.stride_s):
                tr = self._pick(ep.t, t - cfg.past_s, t, cfg.n_train)
                ev = self._pick(ep.t, t, t + cfg.future_s, cfg.n_eval)
                span = ep.t[(ep.t >= t - cfg.past_s - dt) & (ep.t <= t + cfg.future_s + dt)]
                if tr is not None and ev is not None and np.max(np.diff(span), initial=0) <= 3 * dt:
                    self.index.append((ei, tr, ev, float(t)))

    @staticmethod
    def _pick(t: np.ndarray, t0: float, t1: float, n: int) -> np.ndarray | None:
        """``n`` frames in ``(t0, t1]`` nearest to evenly spaced targets ending at ``t1``."""
        inside = np.flatnonzero((t > t0 - 1e-9) & (t <= t1 + 1e-9))
        if len(inside) < n:
            return None
        targets = t0 + (np.arange(1, n + 1) / n) * (t1 - t0)
        pos = np.clip(np.searchsorted(t[inside], targets), 1, len(inside) - 1)
        near = np.where(np.abs(t[inside][pos - 1] - targets) <= np.abs(t[inside][pos] - targets), pos - 1, pos)
        return inside[near] if len(inside) > 1 else inside[[0] * n]

    def __len__(self) -> int:
        return len(self.index)

    def load(self, i: int, rng: np.random.Generator) -> tuple[FrameSet, FrameSet]:
        """Window ``i`` -> (meta-train, meta-eval), augmented with one transform drawn from ``rng``."""
        ei, tr, ev, t = self.index[i]
        ep, c = self.episodes[ei], self.cfg
        tf = sample_transform(rng, self.augment) if self.augment else IDENTITY
        win = c.label_mode == "window"
        s_tr = [(t - c.past_s, t)] * len(tr) if win else [None] * len(tr)
        s_ev = [(t, t + c.future_s)] * len(ev) if win else [None] * len(ev)
        return _frameset(ep, ei, tr, s_tr, self.grid, tf), _frameset(ep, ei, ev, s_ev, self.grid, tf)


class FrameDataset:
    """Plain frames for the non-meta baseline; labels from the span stored at write time."""

    def __init__(self, episodes: Sequence[Episode], grid: BevGrid = grid_preset("cpu"),
                 augment: AugmentConfig | None = AugmentConfig()):
        """Index every frame of ``episodes``."""
        self.episodes, self.grid, self.augment = list(episodes), grid, augment
        self.index = [(ei, k) for ei, ep in enumerate(self.episodes) for k in range(ep.n_frames)]

    def __len__(self) -> int:
        return len(self.index)

    def load(self, i: int, rng: np.random.Generator) -> FrameSet:
        """Frame ``i``, augmented with one transform drawn from ``rng``."""
        ei, k = self.index[i]
        tf = sample_transform(rng, self.augment) if self.augment else IDENTITY
        return _frameset(self.episodes[ei], ei, np.array([k]), [None], self.grid, tf)


def torch_dataset(ds: WindowDataset | FrameDataset, seed: int):
    """Thin ``torch.utils.data.Dataset`` over ``ds``; item ``i`` of epoch ``e`` (``set_epoch``) draws
    from ``np.random.default_rng([seed, e, i])``, so it is reproducible across workers. Clouds are
    ragged: use ``DataLoader(..., collate_fn=list)`` and stack ``cost``/``mask`` per item."""
    import torch

    def conv(fs: FrameSet) -> dict:
        return {"points": [torch.from_numpy(p) for p in fs.points], "cost": torch.from_numpy(fs.cost),
                "mask": torch.from_numpy(fs.mask), "speed": torch.from_numpy(np.asarray(fs.speed, np.float32))}

    class _Torch(torch.utils.data.Dataset):
        epoch = 0

        def set_epoch(self, e: int) -> None:
            self.epoch = int(e)

        def __len__(self) -> int:
            return len(ds)

        def __getitem__(self, i: int):
            out = ds.load(i, np.random.default_rng([seed, self.epoch, i]))
            return tuple(conv(o) for o in out) if isinstance(out, tuple) else conv(out)

    return _Torch()

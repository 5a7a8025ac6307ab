"""Frames as network input: pillarised clouds, speeds, normalised labels and masks."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np
import torch

from ..normalise import CostNormaliser, as_normaliser
from .config import ModelConfig
from .pillars import PillarInput, pillarize


@dataclass
class FrameBatch:
    """``B`` frames (one task's meta-train or meta-eval window, or a baseline minibatch)."""

    pillars: PillarInput
    speed: torch.Tensor  # (B,) m/s
    cost: torch.Tensor  # (B, H, W) float32, normalised cost (CostNormaliser.forward of the label), 0 where unlabelled
    mask: torch.Tensor  # (B, H, W) bool, labelled (driven) cells

    def __len__(self) -> int:
        return self.pillars.batch_size

    def to(self, device: torch.device | str) -> "FrameBatch":
        return FrameBatch(self.pillars.to(device), self.speed.to(device), self.cost.to(device), self.mask.to(device))


def make_batch(clouds: Sequence[np.ndarray], speed: np.ndarray, cost: np.ndarray, mask: np.ndarray,
               cfg: ModelConfig, normaliser: "CostNormaliser | float") -> FrameBatch:
    """Build a :class:`FrameBatch`; ``cost`` is in label units and is normalised by ``normaliser``
    (a :class:`CostNormaliser`, or a number: the linear ``label_scale`` of earlier checkpoints).
    The label grid must be the model's grid (same shape)."""
    cost, mask = np.asarray(cost, np.float32), np.asarray(mask, bool)
    if cost.shape[1:] != cfg.grid.shape or mask.shape != cost.shape:
        raise ValueError(f"labels of shape {cost.shape} / mask {mask.shape} do not match the model grid "
                         f"{cfg.grid.shape}")
    if not np.all(np.isfinite(cost)):
        raise ValueError("label cost contains non-finite values")
    norm = as_normaliser(normaliser)
    target = np.where(mask, norm.forward(cost), 0.0).astype(np.float32)
    return FrameBatch(pillarize(clouds, cfg), torch.as_tensor(np.asarray(speed, np.float32)).reshape(-1),
                      torch.from_numpy(target), torch.from_numpy(mask))


def frames_to_batch(fs, cfg: ModelConfig, normaliser: "CostNormaliser | float") -> FrameBatch:
    """A :class:`traversability.windows.FrameSet` (clouds, speeds, rasterised labels) as a batch."""
    return make_batch(fs.points, fs.speed, fs.cost, fs.mask, cfg, normaliser)


def concat_batches(batches: Sequence[FrameBatch], cfg: ModelConfig) -> FrameBatch:
    """Stack several batches into one (pillar indices re-based)."""
    cells = cfg.grid.H * cfg.grid.W
    feats, local, idx, occ, off = [], [], [], [], 0
    for b in batches:
        feats.append(b.pillars.features)
        local.append(b.pillars.local)
        idx.append(b.pillars.index + off * cells)
        occ.append(b.pillars.occupied)
        off += b.pillars.batch_size
    rays = [b.pillars.rays for b in batches]
    if any((r is None) != (rays[0] is None) for r in rays):
        raise ValueError("concat_batches: batches with and without ray evidence")
    p = PillarInput(torch.cat(feats), torch.cat(local), torch.cat(idx), torch.cat(occ), off,
                    sum(b.pillars.nonfinite_dropped for b in batches),
                    None if rays[0] is None else torch.cat(rays))
    return FrameBatch(p, torch.cat([b.speed for b in batches]), torch.cat([b.cost for b in batches]),
                      torch.cat([b.mask for b in batches]))

"""Pillarisation and the pillar feature net (metaverse.tex Sec. III-A, after PointPillars).

:func:`pillarize` (data side, no gradients) crops the clouds, assigns every point to its 0.2 m
pillar (``ModelConfig.resolution``), keeps at most N points a pillar and computes the per-point
feature ``(dx, dy, dz, d)``:

* ``dx, dy`` -- offset from the pillar's centre in x and y, divided by the pillar side (in [-0.5, 0.5));
* ``dz`` -- offset from the pillar's vertical centre ``(z_min + z_max) / 2`` (2.5 m), in metres;
* ``d`` -- distance of the point from the sensor origin, in units of 10 m.

(The scaling by constants is ours; the paper names the four quantities only.) A second,
position- and density-free feature feeds the non-traversability branch, which must judge a pillar
by its shape, not by where it lies or how densely the LiDAR sampled it (see :mod:`.network`):
``(z - z_min, z_max - z, z - g, z_max - g)`` in metres, with ``z_min``, ``z_max`` the pillar's lowest
and highest kept point and ``g`` the lowest point of the 3 x 3 pillars around it (the local ground).
Which points of an
over-full pillar are kept: the first N in cloud order. :class:`PillarFeatureNet` is the simplified
PointNet: a point-wise Linear, BatchNorm over the batch's points (batch statistics always, so no
running buffers: safe under ``torch.func`` in MAML's inner loop, and identical in training and
inference), ReLU, then a scatter-max per pillar onto a zero (C, H, W) canvas. No Python loop runs
over pillars or points.

Cell convention as :mod:`traversability.grid`: row ``i`` along x (row 0 nearest), column ``j``
along y (column 0 rightmost).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np
import torch
from torch import nn

from .config import ModelConfig
from .rays import ray_evidence

D_SCALE = 10.0  # m, unit of the distance feature d


@dataclass
class PillarInput:
    """A batch of pillarised clouds, ready for :class:`PillarFeatureNet`."""

    features: torch.Tensor  # (P, 4) float32 per kept point: dx, dy, dz, d (see module doc)
    local: torch.Tensor  # (P, 4) float32 per kept point, heights in m: see module doc
    index: torch.Tensor  # (P,) int64 flat cell index b * H * W + i * W + j
    occupied: torch.Tensor  # (B, H, W) bool, cells with at least one kept point (observed)
    batch_size: int
    nonfinite_dropped: int  # points dropped for NaN / inf coordinates (all frames)
    rays: torch.Tensor | None = None  # (B, 2, H, W) float32 ray evidence (model/rays.py) where ModelConfig.nontrav_rays

    def to(self, device: torch.device | str) -> "PillarInput":
        return PillarInput(self.features.to(device), self.local.to(device), self.index.to(device),
                           self.occupied.to(device), self.batch_size, self.nonfinite_dropped,
                           None if self.rays is None else self.rays.to(device))


def pillarize(clouds: Sequence[np.ndarray | torch.Tensor], cfg: ModelConfig) -> PillarInput:
    """Pillarise ``B`` vehicle-frame clouds ``(N_k, >=3)`` [m] (x forward, y left, z up).

    Non-finite points are dropped and counted; points outside the crop are dropped. An empty or
    all-cropped cloud gives an all-empty canvas (every cell unobserved), not an error.
    """
    g = cfg.grid
    H, W = g.H, g.W
    parts, bidx = [], []
    for b, c in enumerate(clouds):
        t = torch.as_tensor(np.asarray(c) if not isinstance(c, torch.Tensor) else c)
        if t.ndim != 2 or t.shape[1] < 3:
            raise ValueError(f"cloud {b} must have shape (N, >=3), got {tuple(t.shape)}")
        t = t[:, :3].to(torch.float32)
        parts.append(t)
        bidx.append(torch.full((t.shape[0],), b, dtype=torch.int64))
    B = len(parts)
    if B == 0:
        raise ValueError("pillarize needs at least one cloud")
    pts, bi = torch.cat(parts), torch.cat(bidx)
    finite = torch.isfinite(pts).all(dim=1)
    n_bad = int((~finite).sum())
    returns = (pts[finite], bi[finite]) if cfg.nontrav_rays else None
    x, y, z = pts[:, 0], pts[:, 1], pts[:, 2]
    fi = torch.floor((x - g.x_min) / g.resolution)
    fj = torch.floor((y - g.y_min) / g.resolution)
    inside = (finite & (fi >= 0) & (fi < H) & (fj >= 0) & (fj < W) & (z >= cfg.z_min) & (z <= cfg.z_max))
    pts, bi, fi, fj = pts[inside], bi[inside], fi[inside].long(), fj[inside].long()
    flat = bi * (H * W) + fi * W + fj
    # keep the first N points of each pillar in cloud order: rank within the pillar after a stable sort
    order = torch.argsort(flat, stable=True)
    sf = flat[order]
    n = sf.numel()
    new = torch.ones(n, dtype=torch.bool)
    if n > 1:
        new[1:] = sf[1:] != sf[:-1]
    pos = torch.arange(n)
    start = torch.cummax(torch.where(new, pos, torch.zeros_like(pos)), dim=0).values if n else pos
    keep = order[(pos - start) < cfg.max_points_per_pillar]
    keep, _ = torch.sort(keep)
    pts, fi, fj, flat = pts[keep], fi[keep], fj[keep], flat[keep]
    cx = g.x_min + (fi.to(torch.float32) + 0.5) * g.resolution
    cy = g.y_min + (fj.to(torch.float32) + 0.5) * g.resolution
    feats = torch.stack([(pts[:, 0] - cx) / g.resolution, (pts[:, 1] - cy) / g.resolution,
                         pts[:, 2] - 0.5 * (cfg.z_min + cfg.z_max), pts.norm(dim=1) / D_SCALE], dim=1)
    z = pts[:, 2]
    cell_min = torch.full((B * H * W,), float("inf")).scatter_reduce(0, flat, z, "amin")
    cell_max = torch.full((B * H * W,), float("-inf")).scatter_reduce(0, flat, z, "amax")
    # local ground: the lowest point of the 3 x 3 pillars around (empty pillars do not count)
    ground = -torch.nn.functional.max_pool2d(-cell_min.view(B, 1, H, W), 3, stride=1, padding=1).view(-1)
    zmin, zmax, g0 = cell_min[flat], cell_max[flat], ground[flat]
    local = torch.stack([z - zmin, zmax - z, z - g0, zmax - g0], dim=1)
    occupied = torch.zeros(B * H * W, dtype=torch.bool)
    occupied[flat] = True
    rays = None
    if returns is not None:
        top, low = cell_max.view(B, H, W), ground.view(B, H, W)
        rays = torch.stack([ray_evidence(returns[0][returns[1] == b], cfg.sensor_origin, g, top[b], low[b],
                                         cfg.nontrav_min_step) for b in range(B)])
    return PillarInput(feats, local, flat, occupied.view(B, H, W), B, n_bad, rays)


def cell_step(inp: PillarInput, shape: tuple[int, int]) -> torch.Tensor:
    """``(B, H, W)`` float32: each observed cell's highest kept point above its local ground (the
    lowest point of the 3 x 3 pillars around) [m]; 0 on unobserved cells. ``shape`` = (H, W)."""
    H, W = shape
    out = torch.zeros(inp.batch_size * H * W, device=inp.local.device)
    if inp.local.shape[0]:
        out = out.scatter_reduce(0, inp.index, inp.local[:, 3], "amax", include_self=True)
    return out.view(inp.batch_size, H, W)


class PillarFeatureNet(nn.Module):
    """Simplified PointNet: Linear(4, C) -> BatchNorm (batch statistics) -> ReLU -> max per pillar.
    ``local=True`` reads the position-free features instead of (dx, dy, dz, d)."""

    def __init__(self, cfg: ModelConfig, channels: int | None = None, local: bool = False):
        super().__init__()
        self.cfg, self.channels, self.local = cfg, channels or cfg.pillar_channels, local
        self.linear = nn.Linear(4, self.channels, bias=False)
        self.norm = nn.BatchNorm1d(self.channels, track_running_stats=False)

    def forward(self, inp: PillarInput, frame_stats: bool = False) -> torch.Tensor:
        """``(B, C, H, W)`` canvas; empty pillars are zero. The normalisation's statistics span
        every point of the batch (training); ``frame_stats=True`` takes them per frame instead, so
        that each frame of a batch gets the canvas it gets alone (batched inference, e.g. the
        envs of a vector env; the same to float rounding)."""
        g, C = self.cfg.grid, self.channels
        cells = inp.batch_size * g.H * g.W
        if inp.features.shape[0] == 0:
            # still touch the weights so that gradients exist (as zeros) for an empty batch
            return torch.zeros(inp.batch_size, C, g.H, g.W, device=self.linear.weight.device) + 0.0 * self.linear.weight.sum()
        h = self.linear(inp.local if self.local else inp.features)
        if frame_stats and inp.batch_size > 1:
            h = self._frame_norm(h, inp.index // (g.H * g.W), inp.batch_size)
        else:
            h = self.norm(h) if h.shape[0] > 1 else h - h  # one point: batch statistics are undefined
        h = torch.relu(h)
        if not torch.is_grad_enabled():
            # inference: a cell-major canvas, i.e. the channels-last (NHWC) layout the network's
            # inference convolutions take (MetaVerseNet.dense_features), without a transposing copy;
            # the same values (a max is exact), another memory layout
            canvas = torch.zeros(cells, C, dtype=h.dtype, device=h.device)
            canvas = canvas.scatter_reduce(0, inp.index.unsqueeze(1).expand(-1, C), h, "amax", include_self=True)
            return canvas.view(inp.batch_size, g.H, g.W, C).permute(0, 3, 1, 2)
        # channel-major canvas: for one frame the (C, H, W) view needs no copy
        canvas = torch.zeros(C, cells, dtype=h.dtype, device=h.device)
        canvas = canvas.scatter_reduce(1, inp.index.unsqueeze(0).expand(C, -1), h.t(), "amax", include_self=True)
        out = canvas.view(C, inp.batch_size, g.H, g.W).transpose(0, 1)
        return out if inp.batch_size == 1 else out.contiguous()

    def _frame_norm(self, h: torch.Tensor, frame: torch.Tensor, B: int) -> torch.Tensor:
        """The batch normalisation with each frame's own mean and (biased) variance ``(n, C)``;
        a frame of one point gives zeros, as alone."""
        n = torch.zeros(B, dtype=h.dtype, device=h.device).index_add_(0, frame, torch.ones_like(frame, dtype=h.dtype))
        mean = torch.zeros(B, h.shape[1], dtype=h.dtype, device=h.device).index_add_(0, frame, h) / n.clamp_min(1)[:, None]
        dev = h - mean[frame]
        var = torch.zeros(B, h.shape[1], dtype=h.dtype, device=h.device).index_add_(0, frame, dev * dev) / n.clamp_min(1)[:, None]
        out = dev * torch.rsqrt(var[frame] + self.norm.eps)
        if self.norm.affine:
            out = out * self.norm.weight + self.norm.bias
        return torch.where((n[frame] > 1)[:, None], out, torch.zeros_like(out))

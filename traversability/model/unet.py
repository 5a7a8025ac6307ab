"""U-Net over the pillar canvas (metaverse.tex Sec. III-A, IV-A): a stem of two 3x3 convolutions,
then per encoder level a 2x2 max pooling and two 3x3 convolutions, per decoder level a 2x2
transposed convolution, the skip concatenation and two 3x3 convolutions, and a 1x1 projection to
the D dense features. Every 3x3 convolution is followed by normalisation and ReLU.

:class:`PointwiseContext` is its stand-in for the paper's point-wise baseline: the same pillar
features mapped to the D dense features cell by cell (1x1 convolutions, no normalisation, whose
statistics would span the frame), so a cell's cost is judged from its own points alone.

Normalisation is GroupNorm (``ModelConfig.norm``), not the paper's BatchNorm: its statistics are
per sample, so MAML's functional inner loop (``torch.func``) has no running buffers to mutate, a
batch of one frame on the vehicle normalises exactly as in training, and tasks of different
terrain never share statistics.
"""
from __future__ import annotations

import torch
from torch import nn

from .config import ModelConfig


def norm_layer(cfg: ModelConfig, channels: int) -> nn.Module:
    if cfg.norm == "none":
        return nn.Identity()
    groups = 1 if cfg.norm == "layer" else max(1, min(cfg.norm_groups, channels))
    while channels % groups:
        groups -= 1
    return nn.GroupNorm(groups, channels)


def double_conv(cfg: ModelConfig, c_in: int, c_out: int) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(c_in, c_out, 3, padding=1, bias=False), norm_layer(cfg, c_out), nn.ReLU(),
                         nn.Conv2d(c_out, c_out, 3, padding=1, bias=False), norm_layer(cfg, c_out), nn.ReLU())


class UNet(nn.Module):
    """``(B, C, H, W)`` -> ``(B, D, H, W)``; H and W divisible by ``2 ** cfg.levels``."""

    def __init__(self, cfg: ModelConfig):
        super().__init__()
        w = cfg.unet_widths
        self.stem = double_conv(cfg, cfg.pillar_channels, w[0])
        self.down = nn.ModuleList(double_conv(cfg, w[k], w[k + 1]) for k in range(cfg.levels))
        self.upsample = nn.ModuleList(nn.ConvTranspose2d(w[k + 1], w[k], 2, stride=2) for k in range(cfg.levels))
        self.up = nn.ModuleList(double_conv(cfg, 2 * w[k], w[k]) for k in range(cfg.levels))
        self.project = nn.Conv2d(w[0], cfg.dense_channels, 1)
        self.pool = nn.MaxPool2d(2)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        skips = [self.stem(x)]
        for block in self.down:
            skips.append(block(self.pool(skips[-1])))
        h = skips.pop()
        for k in reversed(range(len(self.up))):
            h = self.up[k](torch.cat([self.upsample[k](h), skips.pop()], dim=1))
        return self.project(h)


class PointwiseContext(nn.Module):
    """``(B, C, H, W)`` -> ``(B, D, H, W)`` per cell: C -> w0 -> w0 -> D, ReLU between (no neighbour
    and no frame statistic reaches a cell)."""

    def __init__(self, cfg: ModelConfig):
        super().__init__()
        w = cfg.unet_widths[0]
        self.mlp = nn.Sequential(nn.Conv2d(cfg.pillar_channels, w, 1), nn.ReLU(), nn.Conv2d(w, w, 1), nn.ReLU(),
                                 nn.Conv2d(w, cfg.dense_channels, 1))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.mlp(x)

"""Planar augmentation of LiDAR points and label points (metaverse.tex Sec. IV-A).

Random horizontal flip (``y -> -y``) with p = 0.5, rotation about z in (-pi/4, pi/4) and translation
in (-5, 5) m along x and y. A transform maps vehicle-frame points as ``p' = R(yaw) F p + (tx, ty)``
(F the flip) on the x, y columns; z and any further columns (e.g. the label cost) are unchanged.
The same :class:`Transform2D` is applied to a frame's cloud and to its label points, and labels are
rasterised afterwards, so labels move with the points by construction. The dataset draws one
transform per meta-learning window (a task is one local trajectory segment, so meta-train and
meta-eval frames see the same geometry) and one per frame for the plain-frame baseline.
Speeds are invariant under these transforms; planar velocity vectors are not transformed.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class AugmentConfig:
    flip_p: float = 0.5  # probability of y -> -y
    max_yaw: float = math.pi / 4  # rad, rotation drawn uniformly in (-max_yaw, max_yaw)
    max_shift: float = 5.0  # m, translation drawn uniformly in (-max_shift, max_shift) per axis

    def __post_init__(self) -> None:
        if not 0.0 <= self.flip_p <= 1.0:
            raise ValueError(f"AugmentConfig.flip_p must be in [0, 1], got {self.flip_p}")
        if not (math.isfinite(self.max_yaw) and self.max_yaw >= 0):
            raise ValueError(f"AugmentConfig.max_yaw must be >= 0, got {self.max_yaw}")
        if not (math.isfinite(self.max_shift) and self.max_shift >= 0):
            raise ValueError(f"AugmentConfig.max_shift must be >= 0, got {self.max_shift}")


@dataclass(frozen=True)
class Transform2D:
    flip: bool  # y -> -y first
    yaw: float  # rad, then rotate counter-clockwise about z
    tx: float  # m, then translate
    ty: float  # m

    def apply(self, points: np.ndarray) -> np.ndarray:
        """Transformed copy of ``points (N, >=2)``; columns beyond x, y are kept."""
        points = np.asarray(points)
        if points.ndim != 2 or points.shape[1] < 2:
            raise ValueError(f"points must have shape (N, >=2), got {points.shape}")
        out = points.copy()
        x = points[:, 0]
        y = -points[:, 1] if self.flip else points[:, 1]
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        out[:, 0] = c * x - s * y + self.tx
        out[:, 1] = s * x + c * y + self.ty
        return out


IDENTITY = Transform2D(False, 0.0, 0.0, 0.0)


def sample_transform(rng: np.random.Generator, cfg: AugmentConfig = AugmentConfig()) -> Transform2D:
    """Draw one transform; every draw comes from ``rng``."""
    flip = bool(rng.random() < cfg.flip_p)
    yaw = float(rng.uniform(-cfg.max_yaw, cfg.max_yaw))
    tx, ty = (float(v) for v in rng.uniform(-cfg.max_shift, cfg.max_shift, size=2))
    return Transform2D(flip, yaw, tx, ty)

"""Configuration of the METAVerse network (metaverse.tex Sec. III-A, IV-A) and its presets.

One code path, three sizes chosen by name:

* ``"paper"`` -- exactly the paper's sizes: 0.2 m pillars on x in [0, 51.2), y in [-25.6, 25.6),
  z in [-5, 10] m (256 x 256 cells), N = 20 points a pillar, C = 128 pillar channels, a five-level
  U-Net with D = 64 dense features, P = 10 Fourier features (eq. 2) of the normalised speed
  ``clip(v / 20 m/s, 0, 1)`` with b_i ~ N(0, 2^2) (the paper draws b_i ~ N(0, 5^2) on raw m/s, whose
  cos(2 pi b v) repeats every ~0.2 m/s: a hash of the speed, not a smooth code; see ``speed_scale``).
* ``"cpu"`` -- sized for a 2-core machine: 0.4 m cells (128 x 128), C = 32, U-Net widths 16-32,
  D = 32, head 32 (see docs/METAVERSE.md for the figures that motivated each departure).
* ``"tiny"`` -- for tests: 1.6 m cells (32 x 32), three U-Net levels, a few channels.

The U-Net's per-level widths are not given in the paper (only D); the ``paper`` preset keeps every
level at 64 channels, our choice.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

from ..grid import BevGrid

NORMS = ("group", "layer", "none")
# What gives each cell its dense features: "unet" (the paper's U-Net over the pillar canvas) or
# "pointwise" (a per-pillar MLP that sees no neighbour: the paper's point-wise baseline)
CONTEXTS = ("unet", "pointwise")
# Non-traversability probability at or above which a cell is an obstacle: the one threshold the
# learned map uses (offroad_env's METAVerse providers) and its evaluation scores (docs/METAVERSE.md).
NONTRAV_THRESHOLD = 0.4


@dataclass(frozen=True)
class ModelConfig:
    # input cloud crop and pillar grid (Sec. IV-A)
    x_min: float = 0.0  # m
    x_max: float = 51.2  # m
    y_min: float = -25.6  # m
    y_max: float = 25.6  # m
    z_min: float = -5.0  # m, points below are dropped
    z_max: float = 10.0  # m, points above are dropped
    resolution: float = 0.2  # m, square pillar side
    max_points_per_pillar: int = 20  # N; points past the N-th of a pillar (cloud order) are dropped
    # network widths
    pillar_channels: int = 128  # C, simplified PointNet output
    unet_widths: tuple[int, ...] = (64, 64, 64, 64, 64, 64)  # stem + one per encoder level (5 levels)
    dense_channels: int = 64  # D
    head_hidden: int = 64  # hidden width of the per-cell MLP head
    nontrav_channels: int = 16  # width of the non-traversability branch (our addition, after ScaTE)
    # m; predict() calls a cell traversable outright when its highest point stands lower than this above
    # the local ground (the ground truth's rim-rule height, about a wheel's radius); 0 = the branch alone
    nontrav_min_step: float = 0.3
    # the branch also reads each tall cell's ray evidence, permeability and opacity (model/rays.py):
    # whether the LiDAR's rays pass through it (grass) or stop in it (rock, trunk); False = heights only
    nontrav_rays: bool = False
    sensor_origin: tuple[float, float, float] = (0.6, 0.0, 1.2)  # m, vehicle frame: where the rays start (the LiDAR's mount)
    context: str = "unet"  # "unet" (dense context, the paper's network) or "pointwise" (per pillar, no neighbours)
    norm: str = "group"  # "group" (GroupNorm), "layer" (GroupNorm with one group), "none"
    norm_groups: int = 8  # GroupNorm groups (clipped to the channel count)
    # velocity conditioning (eq. 2)
    fourier_features: int = 10  # P
    fourier_std: float = 2.0  # b_i ~ N(0, fourier_std^2), per unit of the normalised speed (per m/s if speed_scale = 0)
    speed_scale: float = 20.0  # m/s; eq. 2 encodes clip(v / speed_scale, 0, 1) (as HDIF's public code); 0 = raw m/s
    fourier_seed: int = 0  # seed of the b_i draw (stored in the checkpoint with the b_i themselves)
    # head output
    sigma_floor: float = 5e-2  # lower bound of sigma (eq. 3's variance-like sigma, normalised cost^2)

    def __post_init__(self) -> None:
        for name in ("x_min", "x_max", "y_min", "y_max", "z_min", "z_max", "resolution", "fourier_std",
                     "sigma_floor", "nontrav_min_step"):
            if not math.isfinite(getattr(self, name)):
                raise ValueError(f"ModelConfig.{name} must be finite, got {getattr(self, name)!r}")
        if self.z_max <= self.z_min:
            raise ValueError(f"ModelConfig.z_max ({self.z_max}) must exceed z_min ({self.z_min})")
        for name in ("max_points_per_pillar", "pillar_channels", "dense_channels", "head_hidden", "nontrav_channels",
                     "fourier_features", "norm_groups"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"ModelConfig.{name} must be >= 1, got {getattr(self, name)}")
        if len(self.unet_widths) < 2 or min(self.unet_widths) < 1:
            raise ValueError(f"ModelConfig.unet_widths needs >= 2 positive widths, got {self.unet_widths}")
        object.__setattr__(self, "unet_widths", tuple(int(w) for w in self.unet_widths))
        origin = tuple(float(v) for v in self.sensor_origin)
        if len(origin) != 3 or not all(math.isfinite(v) for v in origin):
            raise ValueError(f"ModelConfig.sensor_origin must be 3 finite numbers [m], got {self.sensor_origin!r}")
        object.__setattr__(self, "sensor_origin", origin)
        object.__setattr__(self, "nontrav_rays", bool(self.nontrav_rays))
        if self.context not in CONTEXTS:
            raise ValueError(f"ModelConfig.context must be one of {CONTEXTS}, got {self.context!r}")
        if self.norm not in NORMS:
            raise ValueError(f"ModelConfig.norm must be one of {NORMS}, got {self.norm!r}")
        if self.nontrav_min_step < 0:
            raise ValueError(f"ModelConfig.nontrav_min_step must be >= 0, got {self.nontrav_min_step}")
        if not self.sigma_floor > 0 or not self.fourier_std > 0:
            raise ValueError("ModelConfig.sigma_floor and fourier_std must be > 0")
        if not (math.isfinite(self.speed_scale) and self.speed_scale >= 0):
            raise ValueError(f"ModelConfig.speed_scale must be >= 0 (0 = raw m/s), got {self.speed_scale!r}")
        g = self.grid  # validates the extent / resolution
        levels = len(self.unet_widths) - 1
        if self.context == "unet" and (g.H % 2**levels or g.W % 2**levels):
            raise ValueError(f"ModelConfig: the {g.H} x {g.W} grid must be divisible by 2^{levels} "
                             f"(one halving per U-Net level, unet_widths has {levels} levels)")

    @property
    def grid(self) -> BevGrid:
        return BevGrid(self.x_min, self.x_max, self.y_min, self.y_max, self.resolution)

    @property
    def levels(self) -> int:
        """Encoder (and decoder) levels of the U-Net: one halving each."""
        return len(self.unet_widths) - 1

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "ModelConfig":
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise ValueError(f"ModelConfig: unknown fields {unknown}")
        d = dict(d)
        for name in ("unet_widths", "sensor_origin"):
            if name in d:
                d[name] = tuple(d[name])
        return cls(**d)


PRESETS: dict[str, ModelConfig] = {
    "paper": ModelConfig(),
    "cpu": ModelConfig(resolution=0.4, pillar_channels=32, unet_widths=(16, 16, 32, 32, 32, 32),
                       dense_channels=32, head_hidden=32),
    "tiny": ModelConfig(resolution=1.6, max_points_per_pillar=8, pillar_channels=8,
                        unet_widths=(8, 8, 8, 8), dense_channels=8, head_hidden=8, nontrav_channels=8,
                        norm_groups=2),
}


def model_preset(name: str) -> ModelConfig:
    """A named preset: ``"paper"``, ``"cpu"`` or ``"tiny"``."""
    try:
        return PRESETS[name]
    except KeyError:
        raise ValueError(f"unknown model preset {name!r}; choose from {sorted(PRESETS)}") from None

"""``elevation`` provider: the paper's *Elevation Based* baseline (Sec. IV-B, Table III), after
robot-centric elevation mapping (Fankhauser et al. 2014; Miki et al. 2022).

On the fused elevation grid of :mod:`.elevation_grid` the cost of a known cell is

    step   = max_{n in N(c)} |h_n - h_c|           (N: the ``step_window`` x ``step_window``
                                                     known neighbours, the wheel scale)
    cost   = clip(w_step * step / max_step + w_spread * sqrt(spread) / max_spread_std, 0, 1)

with ``spread`` the fused within-cell variance of point heights (m^2). The std of the cost comes
from the fused height variance ``s^2``: a difference of two heights has std ``sqrt(2) s``, so
``std = w_step * sqrt(2 s^2) / max_step``. Unknown cells are masked (mean 0, std ``std_scale``).

A plane tilted by ``theta`` looks like a step of ``tan(theta) * res`` per cell to this method
(the known weakness of step-based rules on slopes).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from ..sim.config import with_overrides
from .base import CostMapSpec, register_provider
from .elevation_grid import ElevationGridConfig, GridCostProvider

__all__ = ["ElevationCostConfig", "ElevationProvider"]


@dataclass(frozen=True)
class ElevationCostConfig:
    """Cost rule of the elevation baseline."""

    step_window: int = 3  # cells (odd), neighbourhood of the height-step filter (wheel scale)
    max_step: float = 0.3  # m, height step that gives the full step cost
    max_spread_std: float = 0.15  # m, within-cell height std that gives the full spread cost
    w_step: float = 0.8  # weight of the normalised step (dimensionless)
    w_spread: float = 0.2  # weight of the normalised within-cell spread (dimensionless)

    def __post_init__(self) -> None:
        if not isinstance(self.step_window, int) or self.step_window < 3 or self.step_window % 2 == 0:
            raise ValueError(f"step_window must be an odd int >= 3, got {self.step_window!r}")
        for name in ("max_step", "max_spread_std"):
            v = getattr(self, name)
            if not math.isfinite(v) or v <= 0:
                raise ValueError(f"{name} must be finite and > 0, got {v!r}")
        for name in ("w_step", "w_spread"):
            v = getattr(self, name)
            if not math.isfinite(v) or v < 0:
                raise ValueError(f"{name} must be finite and >= 0, got {v!r}")
        if self.w_step + self.w_spread <= 0:
            raise ValueError("w_step + w_spread must be > 0")


class ElevationProvider(GridCostProvider):
    """Elevation-map step/spread cost (see module docstring)."""

    def __init__(self, spec: CostMapSpec, config: ElevationCostConfig | None = None,
                 grid_config: ElevationGridConfig | None = None):
        super().__init__(spec, grid_config)
        self.config = config or ElevationCostConfig()

    def _world_cost(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        cfg, grid = self.config, self.grid
        known, h = grid.known, grid.height
        w = cfg.step_window
        hmax = ndimage.maximum_filter(np.where(known, h, -np.inf), size=w, mode="constant",
                                      cval=-np.inf)
        hmin = ndimage.minimum_filter(np.where(known, h, np.inf), size=w, mode="constant",
                                      cval=np.inf)
        step = np.where(known, np.maximum(hmax - h, h - hmin), 0.0)
        cost = (cfg.w_step * step / cfg.max_step
                + cfg.w_spread * np.sqrt(grid.spread) / cfg.max_spread_std)
        np.clip(cost, 0.0, 1.0, out=cost)
        std = cfg.w_step * np.sqrt(2.0 * grid.var) / cfg.max_step
        return cost, std, known


def _factory(spec: CostMapSpec, config: ElevationCostConfig | dict | None = None, **kwargs) -> ElevationProvider:
    """``config`` may be a dict of ElevationCostConfig fields (e.g. from JSON); unknown names raise."""
    if isinstance(config, dict):
        config = with_overrides(ElevationCostConfig(), config)
    return ElevationProvider(spec, config=config, **kwargs)


register_provider("elevation", _factory)

"""``slope`` provider: the paper's *Slope Based* baseline (Sec. IV-B, Table III), after
Sock et al. 2016 and Kim et al. 2017 (slope and roughness of a local terrain plane).

On the fused elevation grid of :mod:`.elevation_grid`, for each known cell ``c`` a plane
``z = a u + b v + d`` is fitted by least squares to the known cell heights in the
``window x window`` neighbourhood (``u, v`` the offsets in metres of each neighbour's fused point
centroid, so sparse sampling within a cell does not bias the fit; the grid's default reducer here
is the per-cell mean height, which belongs to that centroid). Vectorised: the normal-equation
sums are separable box correlations of the masked fields, and the centred 2x2 system is solved in
closed form per cell. Then

    slope     = atan(sqrt(a^2 + b^2))                       [rad]
    roughness = sqrt(residual sum of squares / n)            [m]  (RMS distance to the plane)
    cost      = clip(slope / max_slope + w_rough * roughness / max_roughness, 0, 1)

so a clean plane tilted by ``theta`` costs ``theta / max_slope``. The cost std propagates the
fused height variance ``s^2`` (window mean) through the fit: ``var(a) + var(b) =
s^2 (C_uu + C_vv) / det C``, ``std = sqrt(.) / max_slope``. A cell is known when it has a
measurement and at least ``min_cells`` known cells in its window (otherwise masked).

Heights are world z when the pose is the 6-vector; with ``(x, y, yaw)`` they are vehicle-frame z,
so slopes are then relative to the vehicle's current attitude.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from ..sim.config import with_overrides
from .base import CostMapSpec, register_provider
from .elevation_grid import ElevationGridConfig, GridCostProvider

__all__ = ["SlopeCostConfig", "SlopeProvider"]


@dataclass(frozen=True)
class SlopeCostConfig:
    """Cost rule of the slope baseline."""

    window: int = 5  # cells (odd), plane-fit neighbourhood
    min_cells: int = 6  # known cells in the window needed for a fit (>= 3)
    max_slope_deg: float = 30.0  # degrees, slope that gives the full slope cost
    max_roughness: float = 0.1  # m, RMS plane residual that gives the full roughness cost
    w_rough: float = 1.0  # weight of the normalised roughness (dimensionless)

    def __post_init__(self) -> None:
        if not isinstance(self.window, int) or self.window < 3 or self.window % 2 == 0:
            raise ValueError(f"window must be an odd int >= 3, got {self.window!r}")
        if not isinstance(self.min_cells, int) or not 3 <= self.min_cells <= self.window ** 2:
            raise ValueError(f"min_cells must be an int in [3, window^2], got {self.min_cells!r}")
        if not math.isfinite(self.max_slope_deg) or not 0 < self.max_slope_deg < 90:
            raise ValueError(f"max_slope_deg must be in (0, 90), got {self.max_slope_deg!r}")
        if not math.isfinite(self.max_roughness) or self.max_roughness <= 0:
            raise ValueError(f"max_roughness must be finite and > 0, got {self.max_roughness!r}")
        if not math.isfinite(self.w_rough) or self.w_rough < 0:
            raise ValueError(f"w_rough must be finite and >= 0, got {self.w_rough!r}")


class SlopeProvider(GridCostProvider):
    """Local-plane slope/roughness cost (see module docstring)."""

    def __init__(self, spec: CostMapSpec, config: SlopeCostConfig | None = None,
                 grid_config: ElevationGridConfig | None = None):
        super().__init__(spec, grid_config or ElevationGridConfig(reducer="mean"))
        self.config = config or SlopeCostConfig()
        w, res = self.config.window, spec.resolution
        self._off = (np.arange(w) - w // 2) * res  # neighbour offsets [m]
        self._one = np.ones(w)

    def _box(self, fields: list[np.ndarray], k0: np.ndarray, k1: np.ndarray) -> np.ndarray:
        """Separable correlation of stacked fields with the kernel ``k0 (axis 0) x k1 (axis 1)``."""
        st = np.stack(fields)
        st = ndimage.correlate1d(st, k0, axis=1, mode="constant", cval=0.0)
        return ndimage.correlate1d(st, k1, axis=2, mode="constant", cval=0.0)

    def _world_cost(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        cfg, grid = self.config, self.grid
        known = grid.known
        m = known.astype(np.float64)
        ref = float(grid.height[known].mean()) if known.any() else 0.0
        z = np.where(known, grid.height - ref, 0.0)  # masked, re-referenced heights [m]
        du, dv = m * grid.du, m * grid.dv  # masked centroid offsets [m]
        # neighbour k of cell c sits at (off_u[k] + du[c+k], off_v[k] + dv[c+k]) from c's centre
        off, one = self._off, self._one
        (n, sdu, sdv, sduu, sdvv, sduv, sz, szz, szu, szv, svar) = self._box(
            [m, du, dv, du * du, dv * dv, du * dv, z, z * z, z * grid.du, z * grid.dv,
             m * grid.var], one, one)
        cu_m, cu_du, cu_dv, cu_z = self._box([m, du, dv, z], off, one)
        cv_m, cv_du, cv_dv, cv_z = self._box([m, du, dv, z], one, off)
        cuu_m = self._box([m], off * off, one)[0]
        cvv_m = self._box([m], one, off * off)[0]
        cuv_m = self._box([m], off, off)[0]
        su, sv = cu_m + sdu, cv_m + sdv
        suu = cuu_m + 2.0 * cu_du + sduu
        svv = cvv_m + 2.0 * cv_dv + sdvv
        suv = cuv_m + cu_dv + cv_du + sduv
        suz, svz = cu_z + szu, cv_z + szv
        nn = np.maximum(n, 1.0)
        cuu = suu - su * su / nn
        cvv = svv - sv * sv / nn
        cuv = suv - su * sv / nn
        cuz = suz - su * sz / nn
        cvz = svz - sv * sz / nn
        czz = szz - sz * sz / nn
        det = cuu * cvv - cuv * cuv
        valid = known & (n >= cfg.min_cells - 0.5) & (det > 1e-9 * grid.resolution ** 4)
        sdet = np.where(valid, det, 1.0)
        a = (cvv * cuz - cuv * cvz) / sdet
        b = (cuu * cvz - cuv * cuz) / sdet
        sse = np.maximum(czz - a * cuz - b * cvz, 0.0)
        rough = np.sqrt(sse / nn)
        slope = np.arctan(np.hypot(a, b))
        max_slope = math.radians(cfg.max_slope_deg)
        cost = slope / max_slope + cfg.w_rough * rough / cfg.max_roughness
        cost = np.where(valid, np.clip(cost, 0.0, 1.0), 0.0)
        std = np.sqrt(np.maximum((svar / nn) * (cuu + cvv) / sdet, 0.0)) / max_slope
        return cost, np.where(valid, std, 0.0), valid


def _factory(spec: CostMapSpec, config: SlopeCostConfig | dict | None = None, **kwargs) -> SlopeProvider:
    """``config`` may be a dict of SlopeCostConfig fields (e.g. from JSON); unknown names raise."""
    if isinstance(config, dict):
        config = with_overrides(SlopeCostConfig(), config)
    return SlopeProvider(spec, config=config, **kwargs)


register_provider("slope", _factory)

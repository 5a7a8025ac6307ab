"""World-frame rolling elevation grid with per-cell Kalman fusion, shared by the rule-based
baselines of the paper's Sec. IV-B (Elevation Based, Slope Based).

Follows robot-centric elevation mapping (Fankhauser et al. 2014; Miki et al. 2022):

* each sweep is binned into world-aligned cells; the per-cell measurement is the max (or mean)
  point height, with a range-dependent measurement variance
  ``sigma_m^2 = sensor_std0^2 + (sensor_std_per_m * r)^2`` (``r`` the point range, m);
* a cell's height ``h`` with variance ``s^2`` is fused with a measurement ``z, sigma_m^2`` by the
  1-D Kalman update ``h' = (sigma_m^2 h + s^2 z) / (s^2 + sigma_m^2)``,
  ``s'^2 = s^2 sigma_m^2 / (s^2 + sigma_m^2)``; a measurement with Mahalanobis distance above
  ``outlier_sigma`` replaces the cell (a changed scene or drifted height);
* before fusing, every known cell's variance grows by ``process_var_per_m * d`` where ``d`` is
  the distance (m) travelled since the previous sweep (pose-estimate drift);
* the within-cell spread of point heights (their variance, m^2) and the offset of the points'
  horizontal centroid from the cell centre (m, used by the slope fit) are fused with the same gain.

The grid is ``G x G`` cells of the output resolution, aligned with the world axes and re-centred
on the vehicle by whole cells (rolling), so it always covers the rotated output square.
:class:`GridCostProvider` turns it into a :class:`~offroad_env.costmaps.base.CostMap`.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from .base import CostMap, CostMapProvider, CostMapSpec, cell_centres
from .raster import centred_origin, parse_pose, raster_cell, shifted, validate_cloud

__all__ = ["ElevationGridConfig", "ElevationGrid", "GridCostProvider"]


@dataclass(frozen=True)
class ElevationGridConfig:
    """Fusion parameters of the rolling elevation grid."""

    reducer: str = "max"  # per-cell height of one sweep: "max" or "mean" of point z
    sensor_std0: float = 0.02  # m, range-independent height noise
    sensor_std_per_m: float = 0.002  # m per m of range, range-proportional height noise
    process_var_per_m: float = 1e-4  # m^2 of height variance added per m travelled
    max_var: float = 1.0  # m^2, cap on a cell's height variance
    outlier_sigma: float = 3.0  # Mahalanobis distance above which a measurement resets a cell
    max_range: float = 60.0  # m, points farther from the sensor are ignored
    margin_cells: int = 4  # cells of grid beyond the output square's circumscribed circle

    def __post_init__(self) -> None:
        if self.reducer not in ("max", "mean"):
            raise ValueError(f"reducer must be 'max' or 'mean', got {self.reducer!r}")
        for name in ("sensor_std0", "max_var", "outlier_sigma", "max_range"):
            v = getattr(self, name)
            if not math.isfinite(v) or v <= 0:
                raise ValueError(f"{name} must be finite and > 0, got {v!r}")
        for name in ("sensor_std_per_m", "process_var_per_m"):
            v = getattr(self, name)
            if not math.isfinite(v) or v < 0:
                raise ValueError(f"{name} must be finite and >= 0, got {v!r}")
        if not isinstance(self.margin_cells, int) or self.margin_cells < 0:
            raise ValueError(f"margin_cells must be an int >= 0, got {self.margin_cells!r}")


class ElevationGrid:
    """Rolling world-frame elevation grid (index ``[a, b]``: a along world x, b along world y).

    Cell ``[a, b]`` covers world ``x in [(ox + a) res, (ox + a + 1) res)``, likewise y with ``oy``.
    Arrays: ``height`` (m), ``var`` (m^2, fused height variance), ``spread`` (m^2, within-cell
    point-height variance), ``du``/``dv`` (m, fused offset of the point centroid from the cell
    centre along world x/y), ``known`` (bool).
    """

    def __init__(self, size: int, resolution: float, config: ElevationGridConfig | None = None):
        if size < 3:
            raise ValueError(f"size must be >= 3, got {size}")
        if not math.isfinite(resolution) or resolution <= 0:
            raise ValueError(f"resolution must be finite and > 0, got {resolution!r}")
        self.size = int(size)
        self.resolution = float(resolution)
        self.config = config or ElevationGridConfig()
        self.reset()

    def reset(self) -> None:
        """Forget every cell and the previous pose."""
        g = self.size
        self.height = np.zeros((g, g))
        self.var = np.full((g, g), self.config.max_var)
        self.spread = np.zeros((g, g))
        self.du = np.zeros((g, g))
        self.dv = np.zeros((g, g))
        self.known = np.zeros((g, g), dtype=bool)
        self.origin: tuple[int, int] | None = None
        self._last_xy: np.ndarray | None = None

    def _recentre(self, x: float, y: float) -> None:
        new = centred_origin(x, y, self.resolution, self.size)
        if self.origin is None:
            self.origin = new
            return
        di, dj = new[0] - self.origin[0], new[1] - self.origin[1]
        if di or dj:
            self.height = shifted(self.height, di, dj, 0.0)
            self.var = shifted(self.var, di, dj, self.config.max_var)
            self.spread = shifted(self.spread, di, dj, 0.0)
            self.du = shifted(self.du, di, dj, 0.0)
            self.dv = shifted(self.dv, di, dj, 0.0)
            self.known = shifted(self.known, di, dj, False)
            self.origin = new

    def cell_index(self, wx: np.ndarray, wy: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """World coordinates [m] -> grid indices (a, b) and an inside mask."""
        assert self.origin is not None
        return raster_cell(wx, wy, self.origin, self.resolution, self.size)

    def integrate(self, cloud: np.ndarray, pose: Any) -> None:
        """Fuse one sweep (vehicle-frame (N, 3) cloud) taken at the estimated ``pose``."""
        cloud = validate_cloud(cloud)
        rot, t = parse_pose(pose)
        cfg, g = self.config, self.size
        if self._last_xy is not None:  # process noise from travelled distance
            d = float(np.hypot(*(t[:2] - self._last_xy)))
            if d > 0 and cfg.process_var_per_m > 0:
                np.minimum(self.var + cfg.process_var_per_m * d, cfg.max_var, out=self.var)
        self._last_xy = t[:2].copy()
        self._recentre(t[0], t[1])
        if cloud.shape[0] == 0:
            return
        pts = cloud.astype(np.float64, copy=False)
        r2 = np.einsum("ij,ij->i", pts, pts)
        pw = pts @ rot.T + t
        a, b, ok = self.cell_index(pw[:, 0], pw[:, 1])
        ok &= r2 <= cfg.max_range ** 2
        if not np.any(ok):
            return
        flat = a[ok] * g + b[ok]
        z = pw[ok, 2]
        n = g * g
        cnt = np.bincount(flat, minlength=n).astype(np.float64)
        hit = cnt > 0
        c = cnt[hit]
        zsum = np.bincount(flat, weights=z, minlength=n)[hit]
        zmean = zsum / c
        zsq = np.bincount(flat, weights=z * z, minlength=n)[hit] / c
        spread_m = np.maximum(zsq - zmean * zmean, 0.0)
        if cfg.reducer == "max":
            zmax = np.full(n, -np.inf)
            np.maximum.at(zmax, flat, z)
            zm = zmax[hit]
        else:
            zm = zmean
        idx = np.flatnonzero(hit)
        res, (ox, oy) = self.resolution, self.origin
        du_m = (np.bincount(flat, weights=pw[ok, 0], minlength=n)[hit] / c
                - (idx // g + ox + 0.5) * res)
        dv_m = (np.bincount(flat, weights=pw[ok, 1], minlength=n)[hit] / c
                - (idx % g + oy + 0.5) * res)
        mean_r2 = np.bincount(flat, weights=r2[ok], minlength=n)[hit] / c
        var_m = cfg.sensor_std0 ** 2 + cfg.sensor_std_per_m ** 2 * mean_r2

        h = self.height.reshape(-1)
        v = self.var.reshape(-1)
        s = self.spread.reshape(-1)
        k_ = self.known.reshape(-1)
        h0, v0, s0, kn = h[idx], v[idx], s[idx], k_[idx]
        tot = v0 + var_m
        outlier = (zm - h0) ** 2 > cfg.outlier_sigma ** 2 * tot
        fresh = ~kn | outlier
        gain = np.where(fresh, 1.0, v0 / tot)
        h[idx] = h0 + gain * (zm - h0)
        v[idx] = np.where(fresh, var_m, v0 * var_m / tot)
        s[idx] = s0 + gain * (spread_m - s0)
        for arr, new in ((self.du.reshape(-1), du_m), (self.dv.reshape(-1), dv_m)):
            arr[idx] = arr[idx] + gain * (new - arr[idx])
        k_[idx] = True


class GridCostProvider(CostMapProvider):
    """Common body of the grid-based providers: fuse, compute a world-grid cost, sample it into
    the vehicle-frame heading-aligned output (nearest cell). Subclasses implement
    :meth:`_world_cost` returning ``(cost, std, valid)`` arrays of the grid's shape.
    """

    saturated_mean_is_obstacle = True  # a rule-based map says "obstacle" only by a saturated cost

    def __init__(self, spec: CostMapSpec, grid_config: ElevationGridConfig | None = None):
        if not isinstance(spec, CostMapSpec):
            raise ValueError(f"spec must be a CostMapSpec, got {type(spec).__name__}")
        self.spec = spec
        cfg = grid_config or ElevationGridConfig()
        g = int(math.ceil(spec.size * math.sqrt(2.0))) + 2 * cfg.margin_cells + 2
        self.grid = ElevationGrid(g, spec.resolution, cfg)
        self._centres = cell_centres(spec).reshape(-1, 2)

    def reset(self, rng: np.random.Generator) -> None:
        """Clear the map; the grid providers draw nothing from ``rng``."""
        if not isinstance(rng, np.random.Generator):
            raise ValueError("rng must be a numpy.random.Generator")
        self.grid.reset()

    def _world_cost(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        raise NotImplementedError

    def update(self, cloud: np.ndarray, pose: Any, speed: float) -> CostMap:
        """Integrate the sweep at ``pose`` and return the cost map (speed is unused here)."""
        if not math.isfinite(float(speed)):
            raise ValueError(f"speed must be finite, got {speed!r}")
        self.grid.integrate(cloud, pose)
        cost, std, valid = self._world_cost()
        rot, t = parse_pose(pose)
        yaw = math.atan2(rot[1, 0], rot[0, 0])
        cy, sy = math.cos(yaw), math.sin(yaw)
        cx, cyy = self._centres[:, 0], self._centres[:, 1]
        a, b, inside = self.grid.cell_index(t[0] + cy * cx - sy * cyy, t[1] + sy * cx + cy * cyy)
        a = np.where(inside, a, 0)
        b = np.where(inside, b, 0)
        known = inside & valid[a, b]
        n = self.spec.size
        mean = np.where(known, cost[a, b], 0.0).reshape(n, n)
        sd = np.where(known, np.minimum(std[a, b], self.spec.std_scale), self.spec.std_scale)
        return CostMap(mean=mean, std=sd.reshape(n, n), known=known.reshape(n, n))

"""Privileged cost maps: from the terrain's true geometry and hidden parameters.

For oracles, tests and fast RL. A :class:`TerrainRaster` is cast once per world (vertical rays on
a ``resolution`` m grid over the whole world, ~0.5 s at 0.5 m for the default 160 m world) and
then sampled in the vehicle frame every step, so no ray is cast per step.

Cost of a cell (dimensionless, [0, 1]), a documented proxy of the ride it gives:
``geometry = clip(relief / relief_max, 0, 1)`` with ``relief`` the height range in a 3 x 3 window
after removing the local mean slope; ``severity = clip((log10 k - 4.5) / 2.5, 0, 1)`` from the
region's hidden contact stiffness ``k`` [N/m] (soft bumps ride softly);
``cost = geometry · (0.3 + 0.7 severity) + 0.3 (1 - friction) + 0.2 · drag / 1500`` (drag only in
vegetation). Obstacle cells get mean 1 and std ``std_scale`` (uncertain: the controller's Track
term avoids them).

Providers: ``privileged`` (everything known, the true pose) and ``fast`` (the same raster, but only
the sensor's forward half-plane within range is known, as a LiDAR would see it).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.ndimage import map_coordinates, maximum_filter, minimum_filter, uniform_filter

from .base import CostMap, CostMapProvider, CostMapSpec, cell_centres, register_provider


@dataclass
class TerrainRaster:
    """World-frame rasters of a built world: rows along y, columns along x."""

    origin: float  # m, world x (= y) of cell (0, 0)'s centre
    resolution: float  # m
    height: np.ndarray  # (n, n) m, what a wheel stands on
    cost: np.ndarray  # (n, n) privileged cost in [0, 1]
    obstacle: np.ndarray  # (n, n) bool

    def sample(self, layer: np.ndarray, xy: np.ndarray, order: int = 1) -> np.ndarray:
        """Sample a layer at world points ``(..., 2)`` (bilinear; outside → edge value)."""
        col = (xy[..., 0] - self.origin) / self.resolution
        row = (xy[..., 1] - self.origin) / self.resolution
        coords = np.stack([row.ravel(), col.ravel()])
        return map_coordinates(layer, coords, order=order, mode="nearest").reshape(xy.shape[:-1])


def cast_terrain_raster(world: Any, resolution: float = 0.5, relief_max: float = 0.3) -> TerrainRaster:
    """Ray-cast the true height and the privileged cost of a :class:`~offroad_env.sim.world.World`."""
    size = world.config.terrain.size
    n = int(round(size / resolution))
    axis = (np.arange(n) + 0.5) * resolution - size / 2
    xx, yy = np.meshgrid(axis, axis)
    xy = np.stack([xx, yy], axis=-1)
    height = world.height_at(xy)
    mean = uniform_filter(height, 3, mode="nearest")
    gy, gx = np.gradient(mean, resolution)
    plane_span = (np.abs(gx) + np.abs(gy)) * 2 * resolution
    relief = np.clip(maximum_filter(height, 3) - minimum_filter(height, 3) - plane_span, 0.0, None)
    geometry = np.clip(relief / relief_max, 0.0, 1.0)
    plan = world.plan
    region = plan.region_raster[plan.raster_index(xx, yy)]
    params = plan.regions
    k = np.array([p.params.contact_stiffness for p in params])[region]
    friction = np.array([p.params.friction for p in params])[region]
    drag = np.array([p.params.vegetation_drag for p in params])[region]
    veg = plan.vegetation_raster[plan.raster_index(xx, yy)]
    severity = np.clip((np.log10(k) - 4.5) / 2.5, 0.0, 1.0)
    cost = geometry * (0.3 + 0.7 * severity) + 0.3 * (1 - friction) + 0.2 * np.where(veg, drag, 0.0) / 1500.0
    obstacle = np.zeros((n, n), dtype=bool)
    for f in plan.features:
        if f.role == "obstacle":
            r = max(f.dims[0], f.dims[1] if f.kind == "cap" else f.dims[0]) + 0.3
            obstacle |= (xx - f.x) ** 2 + (yy - f.y) ** 2 <= r**2
    cost = np.where(obstacle, 1.0, np.clip(cost, 0.0, 1.0))
    return TerrainRaster(float(axis[0]), resolution, height, cost.astype(np.float32), obstacle)


def terrain_raster(world: Any, resolution: float = 0.5) -> TerrainRaster:
    """The world's :class:`TerrainRaster` at ``resolution``, cast on first use and cached on the
    world (the privileged providers and the renderer share it)."""
    cache = world.__dict__.setdefault("_privileged_rasters", {})
    if resolution not in cache:
        cache[resolution] = cast_terrain_raster(world, resolution)
    return cache[resolution]


class PrivilegedProvider(CostMapProvider):
    """The true cost around the vehicle's true pose; bind a world with :meth:`bind_world`."""

    saturated_mean_is_obstacle = False  # obstacles are the std = std_scale cells; mean 1 is a hard bump

    def __init__(self, spec: CostMapSpec, resolution: float = 0.5, visible_only: bool = False,
                 sensor_range: float = 51.2, known_std: float = 0.05) -> None:
        self.spec, self.resolution, self.visible_only = spec, resolution, visible_only
        self.sensor_range, self.known_std = sensor_range, known_std
        self._centres = cell_centres(spec)  # (H, W, 2) vehicle frame
        self._world: Any = None
        self._raster: TerrainRaster | None = None

    def bind_world(self, world: Any) -> None:
        """Use this world's terrain; the raster is cast once per world and cached on it."""
        self._world, self._raster = world, terrain_raster(world, self.resolution)

    @property
    def raster(self) -> TerrainRaster:
        if self._raster is None:
            raise RuntimeError("PrivilegedProvider: call bind_world(world) before update()")
        return self._raster

    def reset(self, rng: np.random.Generator) -> None:
        """Nothing to forget: the map is the truth."""

    def update(self, cloud: np.ndarray, pose: Any, speed: float) -> CostMap:
        """``cloud`` and ``pose`` are ignored: the true pose of the bound world is used."""
        raster = self.raster  # raises a clear error before bind_world
        state = self._world.vehicle_state()
        x, y, yaw = state.position[0], state.position[1], state.yaw
        c, s = np.cos(yaw), np.sin(yaw)
        local = self._centres
        world_xy = np.stack([x + c * local[..., 0] - s * local[..., 1],
                             y + s * local[..., 0] + c * local[..., 1]], axis=-1)
        mean = raster.sample(raster.cost, world_xy).astype(np.float32)
        obstacle = raster.sample(raster.obstacle.astype(np.float32), world_xy, order=0) > 0.5
        std = np.where(obstacle, self.spec.std_scale, self.known_std).astype(np.float32)
        if self.visible_only:
            known = (local[..., 0] >= -1.0) & (np.hypot(local[..., 0], local[..., 1]) <= self.sensor_range)
            std = np.where(known, std, self.spec.std_scale).astype(np.float32)
            mean = np.where(known, mean, 0.0).astype(np.float32)
        else:
            known = np.ones(mean.shape, dtype=bool)
        return CostMap(mean, std, known)


register_provider("privileged", lambda spec, **kw: PrivilegedProvider(spec, **kw), overwrite=True)
register_provider("fast", lambda spec, **kw: PrivilegedProvider(spec, visible_only=True, **kw), overwrite=True)

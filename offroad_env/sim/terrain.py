"""Procedural terrain plans: a smooth base heightfield, regions with hidden properties, features.

This module is pure numpy: it decides *what* the world is (a :class:`TerrainPlan`); the pybullet
builder in :mod:`offroad_env.sim.world` turns a plan into bodies. One seed, one plan.

Regions of different terrain classes are laid along the course (``region_length`` m of arc
length each). Every region draws **hidden properties** from a class-specific distribution:
contact stiffness and damping of its feature bodies (soft vs hard bumps), the friction of the
ground under the tyres, and the drag of its vegetation. LiDAR sees none of them: equal geometry
can give a different ride, which is the aleatoric uncertainty the paper is about (Sec. I, III-B).

Each terrain class is one short pure function ``(rng, course, region) -> list[FeatureSpec]``
placing features in course coordinates (arc length ``s``, lateral offset ``d``), in
:mod:`offroad_env.sim.sub_terrains`; this module assembles the plan from them (base heights,
regions, hidden properties, rasters). Every name of both stays importable from here.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .config import TERRAIN_CLASSES, TerrainConfig
from .roughness import profile_std, roughness_heights
from .sub_terrains import (SUB_TERRAINS, Placer, adaptation_features, carve_potholes, course_placer,
                           grassland_features, large_bump_features, make_feature, obstacle_features,
                           profiled_road_features, rough_features, unpaved_features)
from .terrain_types import FeatureSpec, HiddenParams, Region
from .track import Course

__all__ = ["ADAPTATION_BUMP_PARAMS", "EVALUATION_CLASSES", "SUB_TERRAINS", "FeatureSpec", "HiddenParams", "Placer",
           "Region", "TerrainPlan", "adaptation_features", "base_undulation", "carve_potholes", "class_id",
           "course_placer", "draw_hidden_params", "draw_roughness", "feature_footprints", "grassland_features",
           "ground_roughness", "large_bump_features", "make_feature", "obstacle_features", "plan_terrain",
           "profiled_road_features", "rough_features", "unpaved_features"]


@dataclass
class TerrainPlan:
    """A whole world as data: base heights, regions, feature bodies and their rasters."""

    config: TerrainConfig
    base_heights: np.ndarray  # (n, n) float64 m, row = y index, column = x index
    regions: list[Region]
    features: list[FeatureSpec]
    region_raster: np.ndarray  # (m, m) int16, region index per raster cell
    vegetation_raster: np.ndarray  # (m, m) bool, True inside vegetation
    raster_resolution: float  # m

    @property
    def base_resolution(self) -> float:
        return self.config.base_resolution

    def base_axis(self) -> np.ndarray:
        """World x (= y) coordinates [m] of the base heightfield samples."""
        n = self.base_heights.shape[0]
        return (np.arange(n) - (n - 1) / 2) * self.config.base_resolution

    def base_height(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Bilinear base ground height [m] (without feature bodies) at world (x, y)."""
        res = self.config.base_resolution
        n = self.base_heights.shape[0]
        fx = np.clip(np.asarray(x) / res + (n - 1) / 2, 0, n - 1 - 1e-9)
        fy = np.clip(np.asarray(y) / res + (n - 1) / 2, 0, n - 1 - 1e-9)
        ix, iy = np.floor(fx).astype(int), np.floor(fy).astype(int)
        tx, ty = fx - ix, fy - iy
        h = self.base_heights
        return (
            h[iy, ix] * (1 - tx) * (1 - ty)
            + h[iy, ix + 1] * tx * (1 - ty)
            + h[iy + 1, ix] * (1 - tx) * ty
            + h[iy + 1, ix + 1] * tx * ty
        )

    def raster_index(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(row, column) of world points in ``region_raster`` / ``vegetation_raster``."""
        m = self.region_raster.shape[0]
        ix = np.clip(((np.asarray(x) + self.config.size / 2) / self.raster_resolution).astype(int), 0, m - 1)
        iy = np.clip(((np.asarray(y) + self.config.size / 2) / self.raster_resolution).astype(int), 0, m - 1)
        return iy, ix

    def region_at(self, x: float, y: float) -> Region:
        iy, ix = self.raster_index(x, y)
        return self.regions[int(self.region_raster[iy, ix])]

    def in_vegetation(self, x: float, y: float) -> bool:
        iy, ix = self.raster_index(x, y)
        return bool(self.vegetation_raster[iy, ix])


# ---------------------------------------------------------------- hidden properties per class

def _log_uniform(rng: np.random.Generator, lo: float, hi: float) -> float:
    return float(np.exp(rng.uniform(np.log(lo), np.log(hi))))


# (stiffness range N/m, damping ratio range, friction range, vegetation drag range N/(m/s))
_CLASS_PRIORS: dict[str, tuple[tuple[float, float], tuple[float, float], tuple[float, float], tuple[float, float]]] = {
    "unpaved": ((1.5e5, 3e6), (0.3, 1.2), (0.55, 0.9), (0.0, 100.0)),
    "grassland": ((1e5, 1.5e6), (0.4, 1.5), (0.45, 0.8), (300.0, 1500.0)),
    "profiled_road": ((1e6, 1e7), (0.2, 0.6), (0.85, 1.0), (0.0, 0.0)),
    "rough": ((2e5, 1e7), (0.2, 1.0), (0.6, 1.0), (0.0, 0.0)),
}
_CLASS_ROUGHNESS: dict[str, tuple[float, float]] = {
    "unpaved": (512e-6, 2048e-6),  # ISO 8608 class D (geometric mean 1024e-6): a dirt track
    "grassland": (256e-6, 1024e-6),  # C-D: grass on uneven soil
    "profiled_road": (16e-6, 64e-6),  # A-B: a sealed road between its profiles
    "rough": (2048e-6, 8192e-6),  # E: broken, rutted ground
}
"""Range of each class's ISO 8608 ``G_d(n_0)`` [m^3], drawn log-uniformly per region."""
_EFFECTIVE_MASS = 500.0  # kg, mass scale used to turn a damping ratio into contact damping


def draw_roughness(rng: np.random.Generator, terrain_class: str) -> float:
    """Draw one region's ISO 8608 ``G_d(n_0)`` [m^3] from its class range (log-uniform)."""
    return _log_uniform(rng, *_CLASS_ROUGHNESS[terrain_class])


def draw_hidden_params(rng: np.random.Generator, terrain_class: str) -> HiddenParams:
    """Draw one region's hidden properties from its class prior."""
    (k_lo, k_hi), (z_lo, z_hi), (f_lo, f_hi), (v_lo, v_hi) = _CLASS_PRIORS[terrain_class]
    k = _log_uniform(rng, k_lo, k_hi)
    zeta = rng.uniform(z_lo, z_hi)
    return HiddenParams(
        contact_stiffness=k,
        contact_damping=float(2 * zeta * np.sqrt(k * _EFFECTIVE_MASS)),
        friction=float(rng.uniform(f_lo, f_hi)),
        vegetation_drag=float(rng.uniform(v_lo, v_hi)),
    )


EVALUATION_CLASSES: tuple[str, ...] = ("rough", "profiled_road", "grassland")
"""Ground of the evaluation scene (paper Sec. IV-B2: rough and profiled-road ground, some grassland)."""

ADAPTATION_BUMP_PARAMS: tuple[HiddenParams, ...] = (
    HiddenParams(8e6, 2e4, 0.9, 0.0),  # bump #1: hard
    HiddenParams(6e4, 1.5e4, 0.9, 0.0),  # bump #2: soft, deformable (low impacts)
    HiddenParams(4e6, 5e3, 0.9, 0.0),  # bump #3: hard and springy
)
"""The adaptation scene's three bump types: one look, three hidden severities (Sec. IV-B3)."""


# ------------------------------------------------------------------------------- the plan

def base_undulation(rng: np.random.Generator, config: TerrainConfig) -> np.ndarray:
    """Smooth ground: a sum of random plane waves of about ``undulation_wavelength`` m."""
    n = int(round(config.size / config.base_resolution)) + 1
    axis = (np.arange(n) - (n - 1) / 2) * config.base_resolution
    xx, yy = np.meshgrid(axis, axis)
    h = np.zeros((n, n))
    for _ in range(6):
        k = 2 * np.pi / (config.undulation_wavelength * rng.uniform(0.6, 1.6))
        a = rng.uniform(0, 2 * np.pi)
        h += np.cos(k * (np.cos(a) * xx + np.sin(a) * yy) + rng.uniform(0, 2 * np.pi))
    return config.undulation_amplitude * h / np.sqrt(6 / 2)


def _rasterise(config: TerrainConfig, course: Course, regions: list[Region],
               features: list[FeatureSpec], resolution: float) -> tuple[np.ndarray, np.ndarray]:
    """(m, m) int16 region index and bool vegetation mask on ``resolution`` m cells over the world."""
    m = int(np.ceil(config.size / resolution))
    centres = (np.arange(m) + 0.5) * resolution - config.size / 2
    xx, yy = np.meshgrid(centres, centres)
    _, idx = course.nearest(np.stack([xx.ravel(), yy.ravel()], axis=1))
    ends = np.array([r.arc_end for r in regions])
    region_raster = np.minimum(np.searchsorted(ends, course.arc[idx], side="right"), len(regions) - 1)
    veg = np.zeros((m, m), dtype=bool)
    for f in features:
        if f.role == "vegetation":
            i = int((f.y + config.size / 2) / resolution)
            j = int((f.x + config.size / 2) / resolution)
            veg[max(i - 1, 0): i + 2, max(j - 1, 0): j + 2] = True
    return region_raster.reshape(m, m).astype(np.int16), veg


def ground_roughness(rng: np.random.Generator, config: TerrainConfig, course: Course,
                     regions: list[Region], axis: np.ndarray) -> np.ndarray:
    """Stationary roughness [m] on the base grid: each sample takes the ISO 8608 class of the region
    of its nearest course point (:mod:`offroad_env.sim.roughness`), blended over 3 m at borders.
    The adaptation scene's regions have none (its bump fields are the only excitation)."""
    if not any(r.roughness > 0 for r in regions):
        return np.zeros((axis.size, axis.size))
    lo, hi = config.roughness_wavelengths
    lo = max(lo, 2 * config.base_resolution)  # the heightfield resolves nothing shorter
    xx, yy = np.meshgrid(axis, axis)
    _, idx = course.nearest(np.stack([xx.ravel(), yy.ravel()], axis=1))
    ends = np.array([r.arc_end for r in regions])
    region = np.minimum(np.searchsorted(ends, course.arc[idx], side="right"), len(regions) - 1)
    sigma = np.array([profile_std(r.roughness, lo, hi) for r in regions])[region].reshape(xx.shape)
    return roughness_heights(rng, axis, sigma, lo, hi, blend=3.0)


def plan_terrain(config: TerrainConfig, course: Course, rng: np.random.Generator,
                 raster_resolution: float = 0.5) -> TerrainPlan:
    """Draw a whole world: base heights, regions with hidden properties, and feature bodies."""
    heights = base_undulation(rng, config)
    n_regions = max(int(course.length // config.region_length), 1)
    bounds = np.linspace(0.0, course.length, n_regions + 1)
    regions: list[Region] = []
    if config.scene == "adaptation":
        for i in range(n_regions):
            regions.append(Region(i, "rough", bounds[i], bounds[i + 1], ADAPTATION_BUMP_PARAMS[i % 3]))
    else:
        classes = EVALUATION_CLASSES if config.scene == "evaluation" else config.classes
        order = list(classes) * (n_regions // len(classes) + 1)
        order = [order[k] for k in rng.permutation(n_regions)] if len(classes) > 1 else order
        for i in range(n_regions):
            cls = order[i]
            params = draw_hidden_params(rng, cls)
            regions.append(Region(i, cls, bounds[i], bounds[i + 1], params,
                                  draw_roughness(rng, cls) * config.roughness_scale))
    axis = (np.arange(heights.shape[0]) - (heights.shape[0] - 1) / 2) * config.base_resolution
    features: list[FeatureSpec] = []
    for region in regions:
        if config.scene == "adaptation":
            features += adaptation_features(rng, course, region, config.feature_density)
            continue
        features += SUB_TERRAINS[region.terrain_class](rng, course, region, config.feature_density)
        if config.scene == "evaluation":
            features += large_bump_features(rng, course, region, config.feature_density)
        if region.terrain_class == "profiled_road":
            carve_potholes(rng, heights, axis, course, region, config.feature_density)
    heights += ground_roughness(rng, config, course, regions, axis)
    features += obstacle_features(rng, course, regions, config)
    plan = TerrainPlan(config, heights, regions, [], np.zeros((1, 1), np.int16), np.zeros((1, 1), bool),
                       raster_resolution)
    features = [FeatureSpec(f.kind, f.x, f.y, float(plan.base_height(f.x, f.y)), f.yaw, f.dims, f.region,
                            f.role, f.sink) for f in features]
    plan.features = features
    plan.region_raster, plan.vegetation_raster = _rasterise(config, course, regions, features, raster_resolution)
    return plan


def class_id(name: str) -> int:
    """Index of a terrain class name in :data:`TERRAIN_CLASSES`."""
    return TERRAIN_CLASSES.index(name)


def feature_footprints(features: list[FeatureSpec]) -> tuple[np.ndarray, list[str]]:
    """Ground-truth footprints of the feature bodies, for evaluating learned maps.

    Returns ``(n, 7)`` world-frame rows ``[x, y, yaw, a, b, height, ellipse]``: centre [m], heading
    [rad], half-extents along the body's own x and y [m], height above its ground [m], and 1.0 for an
    ellipse footprint (caps, cylinders) or 0.0 for a rectangle (boxes, prisms, humps); and each
    body's role ("bump", "vegetation", "obstacle", "puddle").
    """
    rows, roles = [], []
    for f in features:
        d = f.dims
        if f.kind == "cap":
            a, b, h, ell = d[0], d[1], d[2], 1.0
        elif f.kind == "cylinder":
            a, b, h, ell = d[0], d[0], d[1], 1.0
        elif f.kind == "box":
            a, b, h, ell = d[0] / 2, d[1] / 2, d[2], 0.0
        elif f.kind == "prism":
            a, b, h, ell = d[0] / 2, d[2] / 2, d[3], 0.0
        elif f.kind == "hump":
            a, b, h, ell = d[0] / 2, d[1] / 2, d[2], 0.0
        else:
            raise ValueError(f"FeatureSpec.kind: unknown kind {f.kind!r}")
        rows.append([f.x, f.y, f.yaw, a, b, h - f.sink, ell])
        roles.append(f.role)
    return np.asarray(rows, np.float64).reshape(-1, 7), roles

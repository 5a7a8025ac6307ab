"""Procedural terrain plans: a smooth base heightfield, regions with hidden properties, features.

This module is pure numpy: it decides *what* the world is (a :class:`TerrainPlan`); the pybullet
builder in :mod:`offroad_env.sim.world` turns a plan into bodies. One seed, one plan.

Regions of different terrain classes are laid along the course (``region_length`` m of arc
length each). Every region draws **hidden properties** from a class-specific distribution:
contact stiffness and damping of its feature bodies (soft vs hard bumps), the friction of the
ground under the tyres, and the drag of its vegetation. LiDAR sees none of them: equal geometry
can give a different ride, which is the aleatoric uncertainty the paper is about (Sec. I, III-B).

Each terrain class is one short pure function ``(rng, course, region) -> list[FeatureSpec]``
placing features in course coordinates (arc length ``s``, lateral offset ``d``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from .config import TERRAIN_CLASSES, TerrainConfig
from .roughness import profile_std, roughness_heights
from .track import Course


@dataclass(frozen=True)
class HiddenParams:
    """Per-region physical properties that LiDAR cannot see."""

    contact_stiffness: float  # N/m, contact stiffness of the region's feature bodies
    contact_damping: float  # N s/m, contact damping of the region's feature bodies
    friction: float  # multiplier on tyre friction while a wheel is in the region
    vegetation_drag: float  # N per (m/s), drag on the chassis while inside vegetation


@dataclass(frozen=True)
class Region:
    index: int
    terrain_class: str
    arc_start: float  # m
    arc_end: float  # m
    params: HiddenParams
    roughness: float = 0.0  # m^3, ISO 8608 G_d(n_0) of the ground between the features (0 = smooth)


@dataclass(frozen=True)
class FeatureSpec:
    """One body of the terrain. ``kind`` picks the shape; ``dims`` its sizes in metres.

    kinds: ``cap`` (mound: footprint radii rx, ry, height h), ``box`` (lx, ly, lz),
    ``prism`` (trapezoid bump across the road: base length, top length, width, height),
    ``hump`` (half-sine hump: length, width, height), ``cylinder`` (radius, height).
    ``z`` is the ground height under the feature centre; shapes rest on it (``sink`` m below).
    """

    kind: str
    x: float
    y: float
    z: float
    yaw: float
    dims: tuple[float, ...]
    region: int
    role: str  # "bump", "vegetation", "obstacle", "puddle"
    sink: float = 0.0  # m, how far the shape's base lies below the ground


@dataclass
class TerrainPlan:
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


# ------------------------------------------------------------------- sub-terrain functions

Placer = Callable[[float, float], tuple[float, float, float]]


def _placer(course: Course) -> Placer:
    """Map course coordinates (s [m], d [m], + = left) to world (x, y, tangent yaw)."""

    def place(s: float, d: float) -> tuple[float, float, float]:
        x, y, yaw = course.pose_at(s)
        return x - np.sin(yaw) * d, y + np.cos(yaw) * d, yaw

    return place


def _feature(place: Placer, kind: str, s: float, d: float, dims: tuple[float, ...], region: int,
             role: str, yaw_offset: float = 0.0, sink: float = 0.0) -> FeatureSpec:
    x, y, yaw = place(s, d)
    return FeatureSpec(kind, float(x), float(y), 0.0, float(yaw + yaw_offset),
                       tuple(float(v) for v in dims), region, role, sink)


def unpaved_features(rng: np.random.Generator, course: Course, region: Region, density: float) -> list[FeatureSpec]:
    """Dirt track: scattered mounds of varied size and shallow slippery puddles."""
    place, hw, out = _placer(course), course.half_width, []
    length = region.arc_end - region.arc_start
    for _ in range(int(density * length / 2.5)):
        r = rng.uniform(0.4, 1.2)
        out.append(_feature(place, "cap", rng.uniform(region.arc_start, region.arc_end),
                            rng.uniform(-hw, hw), (r, r * rng.uniform(0.6, 1.0), rng.uniform(0.06, 0.22)),
                            region.index, "bump", rng.uniform(0, np.pi)))
    for _ in range(int(density * length / 15)):
        out.append(_feature(place, "box", rng.uniform(region.arc_start, region.arc_end),
                            rng.uniform(-hw, hw), (rng.uniform(1.5, 3.5), rng.uniform(1.0, 2.5), 0.04),
                            region.index, "puddle", rng.uniform(0, np.pi), sink=0.02))
    return out


def grassland_features(rng: np.random.Generator, course: Course, region: Region, density: float) -> list[FeatureSpec]:
    """Grassy road: vegetation clumps that rays hit but the vehicle drives through, and cobblestones."""
    place, hw, out = _placer(course), course.half_width, []
    length = region.arc_end - region.arc_start
    for _ in range(int(density * length / 6)):
        # most clumps line the road (edges and verges); one in five stands on the track
        s0 = rng.uniform(region.arc_start, region.arc_end)
        d0 = rng.uniform(-hw + 1.0, hw - 1.0) if rng.random() < 0.2 else rng.choice([-1.0, 1.0]) * rng.uniform(hw - 1.0, hw + 3.0)
        for _ in range(int(rng.integers(4, 10))):
            out.append(_feature(place, "cylinder", s0 + rng.normal(0, 0.6), d0 + rng.normal(0, 0.6),
                                (rng.uniform(0.04, 0.1), rng.uniform(0.5, 1.3)), region.index, "vegetation"))
    for _ in range(int(density * length / 1.5)):
        size = rng.uniform(0.15, 0.35)
        out.append(_feature(place, "box", rng.uniform(region.arc_start, region.arc_end), rng.uniform(-hw, hw),
                            (size, size * rng.uniform(0.7, 1.0), rng.uniform(0.08, 0.18)), region.index, "bump",
                            rng.uniform(0, np.pi), sink=0.04))
    return out


def profiled_road_features(rng: np.random.Generator, course: Course, region: Region, density: float) -> list[FeatureSpec]:
    """Road profiles across the full width: sinusoid humps, trapezoid speed bumps, washboard, steps.

    Potholes are carved into the base heightfield by :func:`carve_potholes`.
    """
    place, out = _placer(course), []
    if density <= 0:
        return out
    width = 2 * course.half_width + 1.0
    gap = (4.0 / density, 8.0 / density)  # m, free road between profiles
    s = region.arc_start + 4.0
    kinds = ["sinusoid", "trapezoid", "washboard", "step"]
    while s < region.arc_end - 6.0:
        kind = kinds[int(rng.integers(len(kinds)))]
        if kind == "sinusoid":
            length, h = rng.uniform(2.0, 5.0), rng.uniform(0.06, 0.2)
            out.append(_feature(place, "hump", s, 0.0, (length, width, h), region.index, "bump"))
            s += length + rng.uniform(*gap)
        elif kind == "trapezoid":
            base, h = rng.uniform(1.2, 3.0), rng.uniform(0.05, 0.15)
            out.append(_feature(place, "prism", s, 0.0, (base, base * rng.uniform(0.3, 0.6), width, h),
                                region.index, "bump"))
            s += base + rng.uniform(*gap)
        elif kind == "washboard":
            pitch, h = rng.uniform(0.5, 0.9), rng.uniform(0.02, 0.05)
            for k in range(int(rng.integers(6, 12))):
                out.append(_feature(place, "hump", s + k * pitch, 0.0, (pitch, width, h), region.index, "bump"))
            s += 12 * pitch + rng.uniform(*gap)
        else:  # a raised slab: a step up, a plateau, a step down
            length, h = rng.uniform(2.0, 4.0), rng.uniform(0.04, 0.1)
            out.append(_feature(place, "box", s, 0.0, (length, width, h), region.index, "bump"))
            s += length + rng.uniform(*gap)
    return out


def rough_features(rng: np.random.Generator, course: Course, region: Region, density: float) -> list[FeatureSpec]:
    """Randomly patterned rough ground (dense small mounds) and large irregular bumps."""
    place, hw, out = _placer(course), course.half_width, []
    length = region.arc_end - region.arc_start
    for _ in range(int(density * length * 2 * hw / 3.0)):
        r = rng.uniform(0.25, 0.6)
        out.append(_feature(place, "cap", rng.uniform(region.arc_start, region.arc_end), rng.uniform(-hw, hw),
                            (r, r * rng.uniform(0.5, 1.0), rng.uniform(0.04, 0.12)), region.index, "bump",
                            rng.uniform(0, np.pi)))
    for _ in range(int(density * length / 9)):
        r = rng.uniform(1.2, 2.5)
        out.append(_feature(place, "cap", rng.uniform(region.arc_start, region.arc_end), rng.uniform(-hw, hw),
                            (r, r * rng.uniform(0.5, 0.9), rng.uniform(0.2, 0.45)), region.index, "bump",
                            rng.uniform(0, np.pi)))
    return out


def large_bump_features(rng: np.random.Generator, course: Course, region: Region, density: float) -> list[FeatureSpec]:
    """The evaluation scene's addition to every region: large, irregularly patterned bumps across
    the track (elongated caps of 1-3 m radius and 0.12-0.4 m height at random headings, about one
    every 5 m of course), where a map that only classifies the ground is not enough."""
    place, hw, out = _placer(course), course.half_width, []
    length = region.arc_end - region.arc_start
    for _ in range(int(density * length / 5.0)):
        r = rng.uniform(1.0, 3.0)
        out.append(_feature(place, "cap", rng.uniform(region.arc_start, region.arc_end), rng.uniform(-hw, hw),
                            (r, r * rng.uniform(0.35, 0.9), rng.uniform(0.12, 0.4)), region.index, "bump",
                            rng.uniform(0, np.pi)))
    return out


EVALUATION_CLASSES: tuple[str, ...] = ("rough", "profiled_road", "grassland")
"""Ground of the evaluation scene (paper Sec. IV-B2: rough and profiled-road ground, some grassland)."""

SUB_TERRAINS: dict[str, Callable[..., list[FeatureSpec]]] = {
    "unpaved": unpaved_features,
    "grassland": grassland_features,
    "profiled_road": profiled_road_features,
    "rough": rough_features,
}

ADAPTATION_BUMP_PARAMS: tuple[HiddenParams, ...] = (
    HiddenParams(8e6, 2e4, 0.9, 0.0),  # bump #1: hard
    HiddenParams(6e4, 1.5e4, 0.9, 0.0),  # bump #2: soft, deformable (low impacts)
    HiddenParams(4e6, 5e3, 0.9, 0.0),  # bump #3: hard and springy
)
"""The adaptation scene's three bump types: one look, three hidden severities (Sec. IV-B3)."""


def adaptation_features(rng: np.random.Generator, course: Course, region: Region, density: float) -> list[FeatureSpec]:
    """Bump fields of one footprint and look; the hidden severity is the region's (bump #1..#3)."""
    place, hw, out = _placer(course), course.half_width, []
    if density <= 0:
        return out
    s = region.arc_start + 6.0
    side = 1.0 if rng.random() < 0.5 else -1.0
    while s < region.arc_end - 6.0:
        for d in np.linspace(-hw * 0.1, hw * 0.9, 3) * side:
            out.append(_feature(place, "cap", s, float(d), (0.9, 0.9, 0.18), region.index, "bump"))
        s += 3.0 / density
        side = -side
    return out


def carve_potholes(rng: np.random.Generator, heights: np.ndarray, axis: np.ndarray, course: Course,
                   region: Region, density: float) -> None:
    """Lower the base heightfield in round potholes (in place) along a profiled-road region."""
    xx, yy = np.meshgrid(axis, axis)
    place = _placer(course)
    for _ in range(int(density * (region.arc_end - region.arc_start) / 12)):
        x, y, _ = place(rng.uniform(region.arc_start, region.arc_end), rng.uniform(-course.half_width, course.half_width))
        radius, depth = rng.uniform(0.6, 1.2), rng.uniform(0.08, 0.2)
        r2 = ((xx - x) ** 2 + (yy - y) ** 2) / radius**2
        heights -= depth * np.clip(1 - r2, 0, None) ** 0.5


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


def _obstacles(rng: np.random.Generator, course: Course, regions: list[Region], config: TerrainConfig) -> list[FeatureSpec]:
    """Rocks and trees: some on the course (to be steered around), some just off its edges."""
    place, hw, out = _placer(course), course.half_width, []
    for k in range(config.obstacle_count):
        s = rng.uniform(10.0, course.length - 5.0)  # keep the start line clear
        region = int(np.searchsorted([r.arc_end for r in regions], s % course.length, side="right"))
        region = min(region, len(regions) - 1)
        if k % 2 == 0:  # on course near one edge, leaving the rest of the width free
            d = rng.choice([-1.0, 1.0]) * (hw - config.obstacle_clearance - rng.uniform(0.0, 1.0))
        else:  # off the edge
            d = rng.choice([-1.0, 1.0]) * (hw + rng.uniform(1.0, 4.0))
        if rng.random() < 0.5:
            r = rng.uniform(0.5, 0.9)
            out.append(_feature(place, "cap", s, d, (r, r * rng.uniform(0.7, 1.0), rng.uniform(0.9, 1.5)), region,
                                "obstacle", rng.uniform(0, np.pi), sink=0.1))
        else:
            out.append(_feature(place, "cylinder", s, d, (rng.uniform(0.2, 0.4), rng.uniform(4.0, 8.0)), region,
                                "obstacle"))
    return out


def _rasterise(config: TerrainConfig, course: Course, regions: list[Region],
               features: list[FeatureSpec], resolution: float) -> tuple[np.ndarray, np.ndarray]:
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
    features += _obstacles(rng, course, regions, config)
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

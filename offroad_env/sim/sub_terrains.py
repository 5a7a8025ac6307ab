"""Sub-terrain generators: one short pure function per terrain class (Isaac Lab style).

Each ``<class>_features(rng, course, region, density) -> list[FeatureSpec]`` places the bodies
of one region in course coordinates (arc length ``s`` m, lateral offset ``d`` m, + = left), all
draws from ``rng`` in a fixed order; :data:`SUB_TERRAINS` maps a class name to its function.
Beside them: the evaluation scene's large bumps, the adaptation scene's bump fields, the
profiled road's potholes (carved into the base heightfield) and the course-wide obstacles. The
plan that calls them (in that order, one generator for the whole world): offroad_env/sim/terrain.py.
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from .config import TerrainConfig
from .terrain_types import FeatureSpec, Region
from .track import Course

Placer = Callable[[float, float], tuple[float, float, float]]


def course_placer(course: Course) -> Placer:
    """Map course coordinates (s [m], d [m], + = left) to world (x, y, tangent yaw)."""

    def place(s: float, d: float) -> tuple[float, float, float]:
        x, y, yaw = course.pose_at(s)
        return x - np.sin(yaw) * d, y + np.cos(yaw) * d, yaw

    return place


def make_feature(place: Placer, kind: str, s: float, d: float, dims: tuple[float, ...], region: int,
                 role: str, yaw_offset: float = 0.0, sink: float = 0.0) -> FeatureSpec:
    """A ``kind`` body at course coordinates (``s`` m, ``d`` m), heading the course tangent plus
    ``yaw_offset`` rad, ``dims`` m, base ``sink`` m below the ground; ``z`` is set by the plan."""
    x, y, yaw = place(s, d)
    return FeatureSpec(kind, float(x), float(y), 0.0, float(yaw + yaw_offset),
                       tuple(float(v) for v in dims), region, role, sink)


def unpaved_features(rng: np.random.Generator, course: Course, region: Region, density: float) -> list[FeatureSpec]:
    """Dirt track: scattered mounds of varied size and shallow slippery puddles."""
    place, hw, out = course_placer(course), course.half_width, []
    length = region.arc_end - region.arc_start
    for _ in range(int(density * length / 2.5)):
        r = rng.uniform(0.4, 1.2)
        out.append(make_feature(place, "cap", rng.uniform(region.arc_start, region.arc_end),
                                rng.uniform(-hw, hw), (r, r * rng.uniform(0.6, 1.0), rng.uniform(0.06, 0.22)),
                                region.index, "bump", rng.uniform(0, np.pi)))
    for _ in range(int(density * length / 15)):
        out.append(make_feature(place, "box", rng.uniform(region.arc_start, region.arc_end),
                                rng.uniform(-hw, hw), (rng.uniform(1.5, 3.5), rng.uniform(1.0, 2.5), 0.04),
                                region.index, "puddle", rng.uniform(0, np.pi), sink=0.02))
    return out


def grassland_features(rng: np.random.Generator, course: Course, region: Region, density: float) -> list[FeatureSpec]:
    """Grassy road: vegetation clumps that rays hit but the vehicle drives through, and cobblestones."""
    place, hw, out = course_placer(course), course.half_width, []
    length = region.arc_end - region.arc_start
    for _ in range(int(density * length / 6)):
        # most clumps line the road (edges and verges); one in five stands on the track
        s0 = rng.uniform(region.arc_start, region.arc_end)
        d0 = rng.uniform(-hw + 1.0, hw - 1.0) if rng.random() < 0.2 else rng.choice([-1.0, 1.0]) * rng.uniform(hw - 1.0, hw + 3.0)
        for _ in range(int(rng.integers(4, 10))):
            out.append(make_feature(place, "cylinder", s0 + rng.normal(0, 0.6), d0 + rng.normal(0, 0.6),
                                    (rng.uniform(0.04, 0.1), rng.uniform(0.5, 1.3)), region.index, "vegetation"))
    for _ in range(int(density * length / 1.5)):
        size = rng.uniform(0.15, 0.35)
        out.append(make_feature(place, "box", rng.uniform(region.arc_start, region.arc_end), rng.uniform(-hw, hw),
                                (size, size * rng.uniform(0.7, 1.0), rng.uniform(0.08, 0.18)), region.index, "bump",
                                rng.uniform(0, np.pi), sink=0.04))
    return out


def profiled_road_features(rng: np.random.Generator, course: Course, region: Region, density: float) -> list[FeatureSpec]:
    """Road profiles across the full width: sinusoid humps, trapezoid speed bumps, washboard, steps.

    Potholes are carved into the base heightfield by :func:`carve_potholes`.
    """
    place, out = course_placer(course), []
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
            out.append(make_feature(place, "hump", s, 0.0, (length, width, h), region.index, "bump"))
            s += length + rng.uniform(*gap)
        elif kind == "trapezoid":
            base, h = rng.uniform(1.2, 3.0), rng.uniform(0.05, 0.15)
            out.append(make_feature(place, "prism", s, 0.0, (base, base * rng.uniform(0.3, 0.6), width, h),
                                    region.index, "bump"))
            s += base + rng.uniform(*gap)
        elif kind == "washboard":
            pitch, h = rng.uniform(0.5, 0.9), rng.uniform(0.02, 0.05)
            for k in range(int(rng.integers(6, 12))):
                out.append(make_feature(place, "hump", s + k * pitch, 0.0, (pitch, width, h), region.index, "bump"))
            s += 12 * pitch + rng.uniform(*gap)
        else:  # a raised slab: a step up, a plateau, a step down
            length, h = rng.uniform(2.0, 4.0), rng.uniform(0.04, 0.1)
            out.append(make_feature(place, "box", s, 0.0, (length, width, h), region.index, "bump"))
            s += length + rng.uniform(*gap)
    return out


def rough_features(rng: np.random.Generator, course: Course, region: Region, density: float) -> list[FeatureSpec]:
    """Randomly patterned rough ground (dense small mounds) and large irregular bumps."""
    hw, length = course.half_width, region.arc_end - region.arc_start
    mounds = scattered_caps(rng, course, region, int(density * length * 2 * hw / 3.0), (0.25, 0.6), (0.5, 1.0),
                            (0.04, 0.12))
    return mounds + scattered_caps(rng, course, region, int(density * length / 9), (1.2, 2.5), (0.5, 0.9), (0.2, 0.45))


def scattered_caps(rng: np.random.Generator, course: Course, region: Region, count: int, radius: tuple[float, float],
                   aspect: tuple[float, float], height: tuple[float, float]) -> list[FeatureSpec]:
    """``count`` elliptic caps ("bump") at uniform places across the region's track: semi-axes
    ``r`` ~ U(radius) [m] and ``r`` x U(aspect), height ~ U(height) [m], heading ~ U(0, pi)."""
    place, hw, out = course_placer(course), course.half_width, []
    for _ in range(count):
        r = rng.uniform(*radius)
        out.append(make_feature(place, "cap", rng.uniform(region.arc_start, region.arc_end), rng.uniform(-hw, hw),
                                (r, r * rng.uniform(*aspect), rng.uniform(*height)), region.index, "bump",
                                rng.uniform(0, np.pi)))
    return out


def large_bump_features(rng: np.random.Generator, course: Course, region: Region, density: float) -> list[FeatureSpec]:
    """The evaluation scene's addition to every region: large, irregularly patterned bumps across
    the track (elongated caps of 1-3 m radius and 0.12-0.4 m height at random headings, about one
    every 5 m of course), where a map that only classifies the ground is not enough."""
    length = region.arc_end - region.arc_start
    return scattered_caps(rng, course, region, int(density * length / 5.0), (1.0, 3.0), (0.35, 0.9), (0.12, 0.4))


SUB_TERRAINS: dict[str, Callable[..., list[FeatureSpec]]] = {
    "unpaved": unpaved_features,
    "grassland": grassland_features,
    "profiled_road": profiled_road_features,
    "rough": rough_features,
}


def adaptation_features(rng: np.random.Generator, course: Course, region: Region, density: float) -> list[FeatureSpec]:
    """Bump fields of one footprint and look; the hidden severity is the region's (bump #1..#3)."""
    place, hw, out = course_placer(course), course.half_width, []
    if density <= 0:
        return out
    s = region.arc_start + 6.0
    side = 1.0 if rng.random() < 0.5 else -1.0
    while s < region.arc_end - 6.0:
        for d in np.linspace(-hw * 0.1, hw * 0.9, 3) * side:
            out.append(make_feature(place, "cap", s, float(d), (0.9, 0.9, 0.18), region.index, "bump"))
        s += 3.0 / density
        side = -side
    return out


def carve_potholes(rng: np.random.Generator, heights: np.ndarray, axis: np.ndarray, course: Course,
                   region: Region, density: float) -> None:
    """Lower the base heightfield in round potholes (in place) along a profiled-road region."""
    xx, yy = np.meshgrid(axis, axis)
    place = course_placer(course)
    for _ in range(int(density * (region.arc_end - region.arc_start) / 12)):
        x, y, _ = place(rng.uniform(region.arc_start, region.arc_end), rng.uniform(-course.half_width, course.half_width))
        radius, depth = rng.uniform(0.6, 1.2), rng.uniform(0.08, 0.2)
        r2 = ((xx - x) ** 2 + (yy - y) ** 2) / radius**2
        heights -= depth * np.clip(1 - r2, 0, None) ** 0.5


def obstacle_features(rng: np.random.Generator, course: Course, regions: list[Region], config: TerrainConfig) -> list[FeatureSpec]:
    """Rocks and trees: some on the course (to be steered around), some just off its edges."""
    place, hw, out = course_placer(course), course.half_width, []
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
            out.append(make_feature(place, "cap", s, d, (r, r * rng.uniform(0.7, 1.0), rng.uniform(0.9, 1.5)), region,
                                    "obstacle", rng.uniform(0, np.pi), sink=0.1))
        else:
            out.append(make_feature(place, "cylinder", s, d, (rng.uniform(0.2, 0.4), rng.uniform(4.0, 8.0)), region,
                                    "obstacle"))
    return out

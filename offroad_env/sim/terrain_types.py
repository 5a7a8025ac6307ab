"""The parts of a terrain plan (offroad_env/sim/terrain.py), as plain frozen data.

:class:`Region`: a stretch of the course with one terrain class and its :class:`HiddenParams`
(what LiDAR cannot see); :class:`FeatureSpec`: one body placed on the ground. Shared by the
sub-terrain generators (offroad_env/sim/sub_terrains.py), the plan and the pybullet builder.
"""

from __future__ import annotations

from dataclasses import dataclass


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

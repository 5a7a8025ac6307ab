"""Raster helpers shared by the map providers: input checks, poses, world-aligned rolling rasters.

A rolling raster is a ``size`` x ``size`` grid of square cells of ``resolution`` metres, aligned
with the world axes, whose integer origin ``(ox, oy)`` (in cells) moves with the vehicle by whole
cells: cell ``[a, b]`` covers world ``x in [(ox + a) res, (ox + a + 1) res)``, likewise y. The
rule-based maps' elevation grid (:mod:`.elevation_grid`) and the learned map's fused raster
(:mod:`.metaverse`) are both such rasters.
"""
from __future__ import annotations

import math
from typing import Any

import numpy as np

__all__ = ["centred_origin", "parse_pose", "raster_cell", "shifted", "validate_cloud"]


def validate_cloud(cloud: Any) -> np.ndarray:
    """Return ``cloud`` as a finite (N, 3) array or raise ``ValueError``."""
    c = np.asarray(cloud)
    if c.ndim != 2 or c.shape[1] != 3:
        raise ValueError(f"cloud must have shape (N, 3), got {c.shape}")
    if not np.all(np.isfinite(c)):
        raise ValueError("cloud has non-finite values")
    return c


def parse_pose(pose: Any) -> tuple[np.ndarray, np.ndarray]:
    """Pose ``(x, y, yaw)`` or ``[x, y, z, roll, pitch, yaw]`` -> (rotation (3,3), translation (3,)).

    With the 3-vector the vehicle is taken as level at z = 0, so heights stay in the vehicle
    frame's z (see the module's limitations in the provider docs).
    """
    p = np.asarray(pose, dtype=np.float64).reshape(-1)
    if p.shape not in ((3,), (6,)):
        raise ValueError(f"pose must be (x, y, yaw) or [x, y, z, roll, pitch, yaw], got {p.shape}")
    if not np.all(np.isfinite(p)):
        raise ValueError("pose has non-finite values")
    if p.size == 3:
        x, y, yaw = p
        z = roll = pitch = 0.0
    else:
        x, y, z, roll, pitch, yaw = p
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    rot = np.array([
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
        [-sp, cp * sr, cp * cr],
    ])
    return rot, np.array([x, y, z])


def centred_origin(x: float, y: float, resolution: float, size: int) -> tuple[int, int]:
    """Integer world-cell origin of a ``size`` x ``size`` world-aligned raster centred on (x, y) [m]."""
    return math.floor(x / resolution) - size // 2, math.floor(y / resolution) - size // 2


def raster_cell(wx: np.ndarray, wy: np.ndarray, origin: tuple[int, int], resolution: float,
                size: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """World coordinates [m] -> indices (a, b) of the raster with ``origin``, and an inside mask;
    cell ``[a, b]`` covers ``x in [(ox + a) res, (ox + a + 1) res)``, likewise y."""
    a = np.floor(wx / resolution).astype(np.int64) - origin[0]
    b = np.floor(wy / resolution).astype(np.int64) - origin[1]
    return a, b, (a >= 0) & (a < size) & (b >= 0) & (b < size)


def shifted(a: np.ndarray, di: int, dj: int, fill: Any) -> np.ndarray:
    """``a`` moved so that new[i, j] = old[i + di, j + dj]; uncovered cells get ``fill``."""
    g0, g1 = a.shape
    out = np.full_like(a, fill)
    if abs(di) >= g0 or abs(dj) >= g1:
        return out
    src_i = slice(max(di, 0), g0 + min(di, 0))
    dst_i = slice(max(-di, 0), g0 + min(-di, 0))
    src_j = slice(max(dj, 0), g1 + min(dj, 0))
    dst_j = slice(max(-dj, 0), g1 + min(-dj, 0))
    out[dst_i, dst_j] = a[src_i, src_j]
    return out

"""The world's ground truth on a frame's BEV grid, for evaluating non-traversability.

Episode files written by the collector carry the footprints of every body of the world
(``Episode.footprints``, ``Episode.footprint_role``; docs/DATASET.md). This module rasterises them
onto the vehicle-frame grid of one frame: a cell takes a role if its centre lies inside a
footprint, or if a footprint's centre lies in the cell (so that 5-10 cm grass stems still mark the
cell they stand in). Where bodies overlap, obstacle wins over vegetation over bump over puddle.
Pure numpy; never a network input.
"""
from __future__ import annotations

import numpy as np

from .dataset import FOOTPRINT_ROLES
from .grid import BevGrid

GROUND = -1  # cell value where no body stands
PRIORITY = ("puddle", "bump", "vegetation", "obstacle")  # later wins


def role_grid(footprints: np.ndarray, roles: np.ndarray, pose: np.ndarray, grid: BevGrid) -> np.ndarray:
    """``(H, W)`` int array of role indices into :data:`FOOTPRINT_ROLES` (``GROUND`` = no body) for
    a frame at world ``pose`` [x, y, z, roll, pitch, yaw] (planar part used)."""
    out = np.full(grid.shape, GROUND, np.int64)
    if len(footprints) == 0:
        return out
    px, py, yaw = float(pose[0]), float(pose[1]), float(pose[5])
    c, s = np.cos(yaw), np.sin(yaw)
    # footprint centres in the vehicle frame
    dx, dy = footprints[:, 0] - px, footprints[:, 1] - py
    fx, fy = c * dx + s * dy, -s * dx + c * dy
    reach = np.hypot(footprints[:, 3], footprints[:, 4]) + grid.resolution
    near = ((fx > grid.x_min - reach) & (fx < grid.x_max + reach) & (fy > grid.y_min - reach)
            & (fy < grid.y_max + reach))
    xc, yc = grid.cell_centres()
    X, Y = np.meshgrid(xc, yc, indexing="ij")
    for role in PRIORITY:
        rid = FOOTPRINT_ROLES.index(role)
        for k in np.flatnonzero(near & (roles == rid)):
            a, b, ell = footprints[k, 3], footprints[k, 4], footprints[k, 6] > 0.5
            rel = footprints[k, 2] - yaw  # body heading in the vehicle frame
            # window of candidate cells around the body
            r = max(a, b)
            i0, i1 = np.searchsorted(xc, [fx[k] - r - grid.resolution, fx[k] + r + grid.resolution])
            j0, j1 = np.searchsorted(yc, [fy[k] - r - grid.resolution, fy[k] + r + grid.resolution])
            if i1 > i0 and j1 > j0:
                lx, ly = X[i0:i1, j0:j1] - fx[k], Y[i0:i1, j0:j1] - fy[k]
                u = np.cos(rel) * lx + np.sin(rel) * ly
                v = -np.sin(rel) * lx + np.cos(rel) * ly
                inside = (u / a) ** 2 + (v / b) ** 2 <= 1.0 if ell else (np.abs(u) <= a) & (np.abs(v) <= b)
                out[i0:i1, j0:j1][inside] = rid
            i, j, valid = grid.cell_index(np.array([[fx[k], fy[k]]]))
            if valid[0]:
                out[i[0], j[0]] = rid
    return out

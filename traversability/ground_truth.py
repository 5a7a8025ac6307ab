"""The world's ground truth on a frame's BEV grid, for evaluating non-traversability.

Episode files written by the collector carry the footprints of every body of the world
(``Episode.footprints``, ``Episode.footprint_role``; docs/DATASET.md). This module rasterises them
onto the vehicle-frame grid of one frame: a cell takes a role if its centre lies inside a
footprint, or if a footprint's centre lies in the cell (so that 5-10 cm grass stems still mark the
cell they stand in). Where bodies overlap, obstacle wins over vegetation over bump over puddle.
Pure numpy; never a network input.

**The rim rule.** A rock is a dome: its surface falls to the ground at the footprint's edge, where
no vehicle would call it an obstacle. A cell inside an obstacle's footprint counts as ``obstacle``
only where the body stands at least ``min_obstacle_height`` (0.3 m, about a wheel's radius) above
its ground; the rest of the footprint is ``RIM`` and is scored as nothing (neither obstacle nor
ground). Domes are the ellipse footprints at least 0.45 m across their longer half-axis (the
world's rock caps; its tree trunks are ellipses of radius <= 0.4 m with vertical sides), with the
height ``h (1 - rho^2)`` of the generator's paraboloid cap (``rho`` the normalised radius); every
other body stands at its full height over the whole footprint.
"""
from __future__ import annotations

import numpy as np

from .episode_format import FOOTPRINT_ROLES
from .grid import BevGrid

GROUND = -1  # cell value where no body stands
RIM = -2  # cell value on an obstacle's low rim (the rim rule): scored as no role
PRIORITY = ("puddle", "bump", "vegetation", "obstacle")  # later wins
MIN_OBSTACLE_HEIGHT = 0.3  # m, the rim rule's height
DOME_MIN_HALF_AXIS = 0.45  # m, ellipse footprints this wide (longer half-axis) are domes


def role_grid(footprints: np.ndarray, roles: np.ndarray, pose: np.ndarray, grid: BevGrid,
              min_obstacle_height: float = MIN_OBSTACLE_HEIGHT) -> np.ndarray:
    """``(H, W)`` int array of role indices into :data:`FOOTPRINT_ROLES` (``GROUND`` = no body,
    ``RIM`` = an obstacle's rim under the rim rule; ``min_obstacle_height`` [m], 0 = no rim) for a
    frame at world ``pose`` [x, y, z, roll, pitch, yaw] (planar part used)."""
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
                rho2 = (u / a) ** 2 + (v / b) ** 2
                inside = rho2 <= 1.0 if ell else (np.abs(u) <= a) & (np.abs(v) <= b)
                code = np.full(inside.shape, rid)
                if role == "obstacle" and min_obstacle_height > 0:
                    dome = ell and max(a, b) >= DOME_MIN_HALF_AXIS
                    height = footprints[k, 5] * (1.0 - rho2) if dome else np.full(rho2.shape, footprints[k, 5])
                    code = np.where(height >= min_obstacle_height, rid, RIM)
                window = out[i0:i1, j0:j1]
                window[inside] = code[inside]
            i, j, valid = grid.cell_index(np.array([[fx[k], fy[k]]]))
            if valid[0]:
                out[i[0], j[0]] = rid
    return out

"""Ray evidence for the non-traversability branch: does the LiDAR see *through* a tall cell?

A rock or a trunk stops every ray that meets it below its top; a grass clump of 5-20 cm stems lets
most of them through to the ground behind. Point heights cannot tell the two apart (a tuft and a
rock of the same height give pillars of the same height), and point density depends on range. The
rays can: for a cell whose highest point stands at least ``min_step`` above its local ground, count

* ``n_pass``: rays from the sensor (``ModelConfig.sensor_origin``) whose azimuth falls inside the
  cell's angular width as seen from the sensor, which end beyond the cell, and which cross the
  cell's range between ``margin`` above the cell's local ground and the cell's highest point;
* ``n_hit``: points in the cell more than ``margin`` above its local ground (returns it stopped),

and give the cell ``permeability = n_pass / (n_pass + n_hit)`` and ``opacity = n_hit / (n_pass +
n_hit)``; both are 0 where the cell is not tall or no ray tells (so "no evidence" is (0, 0),
"seen through" (1, 0), "stops rays" (0, 1)). Both are ratios, so they do not grow with the LiDAR's
density near the vehicle. The rays are straight lines from the sensor origin to each return in the
vehicle frame (one sweep, no motion compensation); a cell's range and azimuth are those of its
centre. Measured on the default collection (three episodes, 150 frames, cpu preset's 0.4 m cells):
on tall cells, permeability alone ranks obstacle against vegetation cells with an AUC of 0.84
within 12 m (the shipped heights-only branch 0.86), and the two together 0.94 (docs/METAVERSE.md).

Pure torch on the CPU, no Python loop over points or cells (one over frames).
"""
from __future__ import annotations

import torch

from ..grid import BevGrid

RAY_CHANNELS = 2  # permeability, opacity


def ray_evidence(points: torch.Tensor, origin: tuple[float, float, float], grid: BevGrid,
                 cell_max: torch.Tensor, ground: torch.Tensor, min_step: float,
                 margin: float = 0.1) -> torch.Tensor:
    """``(2, H, W)`` float32 [permeability, opacity] of one frame (see module doc).

    ``points`` (N, 3) [m, vehicle frame]: the sweep's finite returns (every return, also those
    outside the grid: a ray ending beyond the grid still crossed the cells before); ``origin`` the
    sensor's position [m, vehicle frame]; ``cell_max`` and ``ground`` (H, W) [m]: each cell's
    highest point and its local ground (+inf / -inf where unobserved), as
    :func:`traversability.model.pillars.pillarize` computes them; ``min_step`` [m]: cells standing
    lower than this get (0, 0); ``margin`` [m]: a ray or point this close to the ground is ground.
    """
    H, W = grid.H, grid.W
    out = torch.zeros(RAY_CHANNELS, H, W, dtype=torch.float32)
    step = cell_max - ground
    tall = torch.nonzero(torch.isfinite(step) & (step >= min_step))
    if tall.numel() == 0 or points.shape[0] == 0:
        return out
    ox, oy, oz = (float(v) for v in origin)
    pts = points[:, :3].to(torch.float32)
    rx, ry = pts[:, 0] - ox, pts[:, 1] - oy
    reach, azimuth = torch.hypot(rx, ry), torch.atan2(ry, rx)
    order = torch.argsort(azimuth)
    az, reach, ze = azimuth[order], reach[order], pts[order, 2]
    i, j = tall[:, 0], tall[:, 1]
    cx = grid.x_min + (i.to(torch.float32) + 0.5) * grid.resolution - ox
    cy = grid.y_min + (j.to(torch.float32) + 0.5) * grid.resolution - oy
    rc, theta = torch.hypot(cx, cy), torch.atan2(cy, cx)
    half = 0.5 * grid.resolution / rc.clamp_min(grid.resolution)  # rad, the cell's half-width seen from the sensor
    lo, hi = torch.searchsorted(az, theta - half), torch.searchsorted(az, theta + half)
    count = hi - lo
    width = int(count.max())
    g, top = ground[i, j], cell_max[i, j]
    n_pass = torch.zeros(len(i))
    if width:
        k = lo[:, None] + torch.arange(width)[None, :]
        valid = torch.arange(width)[None, :] < count[:, None]
        k = k.clamp_max(az.numel() - 1)
        r_end, z_end = reach[k], ze[k]
        z_at = oz + (z_end - oz) * rc[:, None] / r_end.clamp_min(1e-6)  # the ray's height at the cell's range
        passing = (valid & (r_end > rc[:, None] + 0.5 * grid.resolution)
                   & (z_at > g[:, None] + margin) & (z_at < top[:, None]))
        n_pass = passing.sum(dim=1).to(torch.float32)
    # returns inside each tall cell above its ground
    fi = torch.floor((pts[:, 0] - grid.x_min) / grid.resolution).long()
    fj = torch.floor((pts[:, 1] - grid.y_min) / grid.resolution).long()
    inside = (fi >= 0) & (fi < H) & (fj >= 0) & (fj < W)
    fi, fj, z = fi[inside], fj[inside], pts[inside, 2]
    above = (z > ground[fi, fj] + margin).to(torch.float32)
    hits = torch.zeros(H * W).index_add_(0, fi * W + fj, above).view(H, W)
    n_hit = hits[i, j]
    total = n_pass + n_hit
    seen = total > 0
    out[0, i[seen], j[seen]] = n_pass[seen] / total[seen]
    out[1, i[seen], j[seen]] = n_hit[seen] / total[seen]
    return out

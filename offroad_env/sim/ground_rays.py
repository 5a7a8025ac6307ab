"""Rays against the base ground heightfield, in numpy, as Bullet triangulates it.

Bullet's ``rayTestBatch`` spends ~10 us a ray on the heightfield (about 50 ms of a 6,400-ray
sweep on one core), while the feature bodies cost little.  :class:`HeightfieldRays` intersects
the rays with the same surface: the heights ``h[j, i]`` at ``x_i, y_j`` (the plan's base grid),
each cell split into two triangles along the diagonal from ``(i + 1, j)`` to ``(i, j + 1)``, which
is how ``btHeightfieldTerrainShape`` splits a cell by default (measured: heights under vertical
rays agree with Bullet's to 4e-8 m; the other diagonal is off by up to 3 cm).

A ray can only meet the ground where its height lies between the grid's lowest and highest
sample.  Within that stretch a coarse pass (steps of half a 4 x 4-cell block) skips ahead to the
first place where the ray comes down to the highest ground of the blocks around it; from there
one window is marched in steps of ``step`` m (at most half a cell), and the first step that ends
below the ground is narrowed by bisection and false position to ``tolerance``; rays still above the ground go round again.  A crossing in and out again within one
step (a ray grazing a crest) is missed; the LiDAR's range noise (2 cm) is far larger than what
that changes.
"""
from __future__ import annotations

import numpy as np


class HeightfieldRays:
    """``HeightfieldRays(heights, resolution)``; ``fractions(origin, directions, max_range)``."""

    def __init__(self, heights: np.ndarray, resolution: float, step: float | None = None,
                 tolerance: float = 1e-4) -> None:
        h = np.asarray(heights, dtype=np.float64)
        if h.ndim != 2 or h.shape[0] < 2 or h.shape[1] < 2 or not np.all(np.isfinite(h)):
            raise ValueError(f"heights must be a finite (n, m) grid with n, m >= 2, got shape {h.shape}")
        if not resolution > 0:
            raise ValueError(f"resolution must be > 0, got {resolution!r}")
        self.h, self.res = h, float(resolution)
        self.rows, self.cols = h.shape
        self._flat = np.ascontiguousarray(h).ravel()  # h[j, i] = _flat[j * cols + i]
        self.lo, self.hi = float(h.min()), float(h.max())
        self.step = min(0.5 * self.res, step) if step else 0.5 * self.res
        self.tolerance = float(tolerance)
        # coarse skipping: the maximum of every block x block cells, dilated by one block, so a
        # coarse step (half a block) cannot pass over ground higher than the ray
        self.block = 4
        self.coarse = 0.5 * self.block * self.res
        self.window = 2.0 * self.coarse
        nb_r, nb_c = -(-(self.rows - 1) // self.block), -(-(self.cols - 1) // self.block)
        pad = np.full((nb_r * self.block + 1, nb_c * self.block + 1), -np.inf)
        pad[:self.rows, :self.cols] = h
        bmax = np.full((nb_r, nb_c), -np.inf)
        for a in range(self.block + 1):  # a block's cells and its far edge (the triangles' corners)
            for b in range(self.block + 1):
                bmax = np.maximum(bmax, pad[a:a + nb_r * self.block:self.block, b:b + nb_c * self.block:self.block])
        dil = np.pad(bmax, 1, constant_values=-np.inf)
        self._bmax = np.max([dil[i:i + nb_r, j:j + nb_c] for i in range(3) for j in range(3)], axis=0)

    def height(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Ground height [m] at world (x, y) on the triangulated grid; NaN off the grid."""
        return self._surface(x, y, np.nan)

    def _surface(self, x: np.ndarray, y: np.ndarray, off: float) -> np.ndarray:
        """:meth:`height` with ``off`` off the grid (one gather per corner from the flat grid)."""
        fx = x / self.res + (self.cols - 1) / 2
        fy = y / self.res + (self.rows - 1) / 2
        inside = (fx >= 0) & (fx <= self.cols - 1) & (fy >= 0) & (fy <= self.rows - 1)
        ix = np.clip(np.floor(fx).astype(np.int64), 0, self.cols - 2)
        iy = np.clip(np.floor(fy).astype(np.int64), 0, self.rows - 2)
        tx, ty = fx - ix, fy - iy
        k = iy * self.cols + ix
        f = self._flat
        h00, h10 = f.take(k), f.take(k + 1)
        k += self.cols
        h01, h11 = f.take(k), f.take(k + 1)
        lower = tx + ty <= 1.0
        z = np.where(lower, h00 + tx * (h10 - h00) + ty * (h01 - h00),
                     h11 + (1 - tx) * (h01 - h11) + (1 - ty) * (h10 - h11))
        z[~inside] = off
        return z

    def fractions(self, origin: np.ndarray, directions: np.ndarray, max_range: float) -> np.ndarray:
        """Hit fraction of ``max_range`` (1 = no hit) of rays from ``origin`` (3,) along unit
        ``directions`` (R, 3), world frame."""
        o = np.asarray(origin, dtype=np.float64).reshape(3)
        d = np.asarray(directions, dtype=np.float64).reshape(-1, 3)
        frac = np.ones(len(d))
        dz = d[:, 2]
        # the stretch [t0, t1] of each ray whose height lies within the grid's [lo, hi]
        with np.errstate(divide="ignore", invalid="ignore"):
            ta, tb = (self.hi - o[2]) / dz, (self.lo - o[2]) / dz
        level = (self.lo <= o[2]) & (o[2] <= self.hi)
        t0 = np.where(dz < 0, ta, np.where(dz > 0, tb, np.where(level, 0.0, np.inf)))
        t1 = np.where(dz < 0, tb, np.where(dz > 0, ta, np.where(level, max_range, -np.inf)))
        t0, t1 = np.maximum(t0, 0.0), np.minimum(t1, max_range)
        rays = np.flatnonzero(t1 > t0)
        t0, t1 = t0[rays], t1[rays]
        while rays.size:
            # coarse pass: skip the stretch where the ray is above every block it passes
            t0 = self._first_candidate(o, d[rays], t0, t1)
            go = t0 < t1
            rays, t0, t1 = rays[go], t0[go], t1[go]
            if not rays.size:
                break
            # fine pass over one window from there; rays that stay above go round again
            end = np.minimum(t0 + self.window, t1)
            hit_t, hit = self._march(o, d[rays], t0, end)
            frac[rays[hit]] = hit_t[hit] / max_range
            more = ~hit & (end < t1)
            rays, t0, t1 = rays[more], end[more], t1[more]
        return frac

    def _ragged(self, t0: np.ndarray, t1: np.ndarray, step: float):
        """Samples ``t0, t0 + step, ..., t1`` of each ray, flattened: (ray index, sample index
        within the ray, t) and each ray's first position."""
        n = np.ceil((t1 - t0) / step).astype(np.int64) + 1
        first = np.concatenate([[0], np.cumsum(n)[:-1]])
        which = np.repeat(np.arange(len(t0)), n)
        k = np.arange(which.size) - first[which]
        return which, k, np.minimum(t0[which] + k * step, t1[which]), first

    def _first_candidate(self, o: np.ndarray, d: np.ndarray, t0: np.ndarray, t1: np.ndarray) -> np.ndarray:
        """Per ray, the start of the first coarse step after which the ray is at or under the
        dilated block maximum where the step began (``t1`` where there is none)."""
        which, k, t, first = self._ragged(t0, t1, self.coarse)
        top = self._block_max(o[0] + d[which, 0] * t, o[1] + d[which, 1] * t)
        z_next = np.empty_like(t)  # ray height at the end of each coarse step
        z_next[:-1] = (o[2] + d[which, 2] * t)[1:]
        last = np.append(first[1:], which.size) - 1
        z_next[last] = o[2] + d[:, 2] * t1
        cand = np.where(z_next <= top, np.arange(which.size), which.size)
        at = np.minimum.reduceat(cand, first)
        found = at < which.size
        return np.where(found, t[np.minimum(at, which.size - 1)], t1)

    def _march(self, o: np.ndarray, d: np.ndarray, t0: np.ndarray, t1: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """First crossing under the ground in [t0, t1] (fine steps, then bisection): (t, hit)."""
        which, k, t, first = self._ragged(t0, t1, self.step)
        below = self._below(o, d[which], t)
        idx = np.where(below, np.arange(which.size), which.size)
        at = np.minimum.reduceat(idx, first)
        hit = at < which.size
        out = np.zeros(len(t0))
        if not hit.any():
            return out, hit
        at = at[hit]
        dh = d[hit]
        hi = t[at]
        lo = np.where(k[at] == 0, hi, t[np.maximum(at - 1, 0)])
        for _ in range(3):  # bisection to 1/8 of a step (a bracket on one or two triangles)
            mid = 0.5 * (lo + hi)
            b = self._below(o, dh, mid)
            hi, lo = np.where(b, mid, hi), np.where(b, lo, mid)
        # then false position on the gap g(t) = ray height - ground height, linear on a triangle
        # (the Illinois variant: an end kept twice has its gap halved, so both ends move)
        g_lo, g_hi = self._gap(o, dh, lo), self._gap(o, dh, hi)
        side = np.zeros(len(lo), np.int8)
        for _ in range(12):
            if np.max(hi - lo, initial=0.0) <= self.tolerance:
                break
            with np.errstate(divide="ignore", invalid="ignore"):
                w = np.where(np.isfinite(g_lo) & (g_lo - g_hi > 0), g_lo / (g_lo - g_hi), 0.5)
            mid = lo + np.clip(w, 0.0, 1.0) * (hi - lo)
            g = self._gap(o, dh, mid)
            b = g <= 0
            g_lo = np.where(b & (side == 1), 0.5 * g_lo, g_lo)
            g_hi = np.where(~b & (side == -1), 0.5 * g_hi, g_hi)
            side = np.where(b, 1, -1).astype(np.int8)
            hi, g_hi = np.where(b, mid, hi), np.where(b, g, g_hi)
            lo, g_lo = np.where(b, lo, mid), np.where(b, g_lo, g)
            exact = np.abs(g) < 1e-9
            lo, hi = np.where(exact, mid, lo), np.where(exact, mid, hi)
        out[hit] = hi
        return out, hit

    def _block_max(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Highest ground within a block and its neighbours at world (x, y); -inf off the grid."""
        bx = np.floor((x / self.res + (self.cols - 1) / 2) / self.block).astype(np.int64)
        by = np.floor((y / self.res + (self.rows - 1) / 2) / self.block).astype(np.int64)
        ok = (bx >= 0) & (bx < self._bmax.shape[1]) & (by >= 0) & (by < self._bmax.shape[0])
        return np.where(ok, self._bmax[np.clip(by, 0, self._bmax.shape[0] - 1),
                                       np.clip(bx, 0, self._bmax.shape[1] - 1)], -np.inf)

    def _gap(self, o: np.ndarray, d: np.ndarray, t: np.ndarray) -> np.ndarray:
        """Ray height minus ground height [m] at ``t`` (+inf off the grid)."""
        # per coordinate (the same arithmetic as o + d * t, without the (n, 3) temporaries)
        x, y, z = o[0] + d[:, 0] * t, o[1] + d[:, 1] * t, o[2] + d[:, 2] * t
        return z - self._surface(x, y, -np.inf)

    def _below(self, o: np.ndarray, d: np.ndarray, t: np.ndarray) -> np.ndarray:
        return self._gap(o, d, t) <= 0

"""Top-down ``rgb_array`` frames: terrain, course, cost-map overlay, vehicle and trail.

The background is the world's privileged raster (height shading tinted by terrain class,
obstacles dark), drawn once per world; each frame adds the cost map (red = costly, blended where
known), the trail and the vehicle. Pure numpy, so it works headless and under RecordVideo.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .costmaps.base import CostMap, CostMapSpec
from .costmaps.privileged import terrain_raster

CLASS_TINT = {  # RGB in [0, 1]
    "unpaved": (0.72, 0.58, 0.42), "grassland": (0.45, 0.68, 0.38),
    "profiled_road": (0.62, 0.62, 0.66), "rough": (0.60, 0.48, 0.40),
}


class TopDownRenderer:
    """Draws frames of one world; ``pixels`` per side (the whole world)."""

    def __init__(self, world: Any, spec: CostMapSpec, pixels: int = 480) -> None:
        self.world, self.spec, self.pixels = world, spec, pixels
        raster = terrain_raster(world, 0.5)
        size = world.config.terrain.size
        self.m_per_px = size / pixels
        axis = (np.arange(pixels) + 0.5) * self.m_per_px - size / 2
        xx, yy = np.meshgrid(axis, axis[::-1])  # image row 0 = north
        xy = np.stack([xx, yy], axis=-1)
        h = raster.sample(raster.height, xy)
        gy, gx = np.gradient(h, self.m_per_px)
        shade = np.clip(0.8 + 2.0 * (gx - gy), 0.35, 1.15)[..., None]
        region = world.plan.region_raster[world.plan.raster_index(xx, yy)]
        tints = np.array([CLASS_TINT[r.terrain_class] for r in world.plan.regions])
        img = tints[region] * shade
        img[raster.sample(raster.obstacle.astype(float), xy, order=0) > 0.5] = (0.15, 0.12, 0.1)
        self.background = (np.clip(img, 0, 1) * 255).astype(np.uint8)
        self._draw_polyline(self.background, world.course.points, (250, 250, 250), closed=True)
        off = world.course.half_width
        for sign in (-1, 1):
            yaw = world.course.tangent_yaw
            edge = world.course.points + sign * off * np.stack([-np.sin(yaw), np.cos(yaw)], axis=1)
            self._draw_polyline(self.background, edge, (40, 40, 40), closed=True)

    def to_px(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        size = self.world.config.terrain.size
        col = ((xy[..., 0] + size / 2) / self.m_per_px).astype(int)
        row = ((size / 2 - xy[..., 1]) / self.m_per_px).astype(int)
        return np.clip(row, 0, self.pixels - 1), np.clip(col, 0, self.pixels - 1)

    def _draw_polyline(self, img: np.ndarray, pts: np.ndarray, color: tuple[int, int, int], closed: bool = False) -> None:
        if len(pts) < 2:
            return
        pts = np.vstack([pts, pts[:1]]) if closed else pts
        seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
        n = max(int(seg.sum() / (0.5 * self.m_per_px)), 2)
        s = np.concatenate([[0], np.cumsum(seg)])
        u = np.linspace(0, s[-1], n)
        dense = np.stack([np.interp(u, s, pts[:, 0]), np.interp(u, s, pts[:, 1])], axis=1)
        r, c = self.to_px(dense)
        img[r, c] = color

    def draw(self, state: Any, trail: np.ndarray, cost_map: CostMap | None) -> np.ndarray:
        img = self.background.copy()
        x, y, yaw = state.position[0], state.position[1], state.yaw
        c, s = np.cos(yaw), np.sin(yaw)
        if cost_map is not None:
            self._overlay(img, cost_map, x, y, c, s)
        self._draw_polyline(img, trail, (30, 90, 220))
        cfg = self.world.config.vehicle
        body = np.array([[dx, dy] for dx in np.linspace(-cfg.chassis_length / 2, cfg.chassis_length / 2, 12)
                         for dy in np.linspace(-cfg.chassis_width / 2, cfg.chassis_width / 2, 5)])
        pts = np.stack([x + c * body[:, 0] - s * body[:, 1], y + s * body[:, 0] + c * body[:, 1]], 1)
        r, col = self.to_px(pts)
        img[r, col] = (20, 20, 200)
        return img

    def _overlay(self, img: np.ndarray, cost_map: CostMap, x: float, y: float, c: float, s: float) -> None:
        """Blend the cost map (red = costly) into every pixel it covers, where it is known."""
        spec = self.spec
        half = spec.size * spec.resolution / 2
        r0, c0 = self.to_px(np.array([x, y]))
        reach = int(np.ceil(half * np.sqrt(2) / self.m_per_px))
        rows = np.arange(max(int(r0) - reach, 0), min(int(r0) + reach + 1, self.pixels))
        cols = np.arange(max(int(c0) - reach, 0), min(int(c0) + reach + 1, self.pixels))
        rr, cc = np.meshgrid(rows, cols, indexing="ij")
        size = self.world.config.terrain.size
        wx = (cc + 0.5) * self.m_per_px - size / 2 - x
        wy = size / 2 - (rr + 0.5) * self.m_per_px - y
        lx, ly = c * wx + s * wy, -s * wx + c * wy  # vehicle frame
        i = np.floor(spec.size / 2 - lx / spec.resolution).astype(int)
        j = np.floor(spec.size / 2 - ly / spec.resolution).astype(int)
        inside = (i >= 0) & (i < spec.size) & (j >= 0) & (j < spec.size)
        i, j, rr, cc = i[inside], j[inside], rr[inside], cc[inside]
        known = cost_map.known[i, j]
        mean = np.clip(cost_map.mean[i, j][known] / spec.cost_scale, 0, 1)[:, None]
        red = np.concatenate([np.full_like(mean, 255.0), 255 * (1 - mean), 255 * (1 - mean)], 1)
        pix = img[rr[known], cc[known]].astype(float)
        img[rr[known], cc[known]] = (0.5 * pix + 0.5 * red).astype(np.uint8)

    def close(self) -> None:
        """Close the "human" window, if one was opened."""
        if hasattr(self, "_fig"):
            import matplotlib.pyplot as plt

            plt.close(self._fig)
            del self._fig

    def show(self, frame: np.ndarray) -> None:
        """Display a frame in a matplotlib window (render_mode="human")."""
        import matplotlib.pyplot as plt

        if not hasattr(self, "_fig"):
            plt.ion()
            self._fig, ax = plt.subplots(figsize=(6, 6))
            self._im = ax.imshow(frame)
            ax.set_axis_off()
        self._im.set_data(frame)
        self._fig.canvas.draw_idle()
        plt.pause(0.001)


def cost_map_panels(cost_map: CostMap, spec: CostMapSpec, plan: np.ndarray | None = None,
                    pixels: int = 240) -> np.ndarray:
    """What the controller sees, as two ``pixels`` x ``pixels`` panels side by side (uint8 RGB):

    * left: the mean cost (white 0 -> red ``cost_scale``);
    * right: the std (white 0 -> purple ``std_scale``), lethal cells (std = ``std_scale``, the
      non-traversable and most uncertain ones) black;

    unknown cells grey in both, forward up, the vehicle a blue mark at the centre, and ``plan``
    ``(T, 2)`` (vehicle-frame x, y in m, e.g. the controller's chosen rollout) drawn in cyan.
    """
    n = spec.size
    k = np.minimum((np.arange(pixels) * n) // pixels, n - 1)
    ii, jj = np.meshgrid(k, k, indexing="ij")  # image row = map row (forward up), col = map col (left at 0)
    known = cost_map.known[ii, jj]
    m = np.clip(cost_map.mean[ii, jj] / spec.cost_scale, 0, 1)[..., None]
    sd = np.clip(cost_map.std[ii, jj] / spec.std_scale, 0, 1)[..., None]
    left = np.concatenate([np.ones_like(m), 1 - m, 1 - m], -1)
    right = np.concatenate([1 - 0.4 * sd, 1 - sd, 1 - 0.2 * sd], -1)
    right[(cost_map.std[ii, jj] >= spec.std_scale - 1e-6)] = 0.0
    for panel in (left, right):
        panel[~known] = 0.6
    out = (np.concatenate([left, np.full((pixels, 4, 3), 1.0), right], axis=1) * 255).astype(np.uint8)
    px = pixels / n  # pixels per cell
    c0 = pixels // 2
    for off in (0, pixels + 4):
        out[c0 - 3:c0 + 3, off + c0 - 2:off + c0 + 2] = (20, 20, 200)
    if plan is not None and len(plan):
        plan = np.asarray(plan, np.float64)
        rows = np.clip(((n / 2 - plan[:, 0] / spec.resolution) * px).astype(int), 0, pixels - 1)
        cols = np.clip(((n / 2 - plan[:, 1] / spec.resolution) * px).astype(int), 0, pixels - 1)
        for off in (0, pixels + 4):
            out[rows, off + cols] = (0, 200, 220)
    return out


__all__ = ["TopDownRenderer", "cost_map_panels"]

"""The course: a closed spline centreline with a width, and progress along it.

The centreline is a periodic cubic spline through radii ``r(θ) = R (1 + Σ a_k cos(kθ + φ_k))``
around the world centre, resampled at equal arc length. Queries (nearest point, lateral offset,
heading error, progress) work on the resampled polyline.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.interpolate import CubicSpline
from scipy.spatial import cKDTree

from .config import CourseConfig


def wrap_angle(angle: np.ndarray | float) -> np.ndarray | float:
    """Wrap angles [rad] to [-π, π)."""
    return (np.asarray(angle) + np.pi) % (2 * np.pi) - np.pi


@dataclass(frozen=True)
class CourseQuery:
    """Where a point lies relative to the course."""

    index: int  # index of the nearest centreline sample
    arc_length: float  # m, arc length of that sample from the start
    lateral_offset: float  # m, signed distance from the centreline (+ = left of travel)
    heading_error: float  # rad, yaw minus the tangent yaw, wrapped
    on_course: bool  # |lateral_offset| <= half_width


class Course:
    """A closed-loop course of a given half-width, seeded through ``rng``."""

    def __init__(self, config: CourseConfig, rng: np.random.Generator) -> None:
        self.config = config
        n_ctrl = 64
        theta = np.linspace(0.0, 2 * np.pi, n_ctrl, endpoint=False)
        radius = np.ones(n_ctrl)
        if config.n_harmonics > 0:
            amps = rng.uniform(0.3, 1.0, config.n_harmonics)
            amps *= config.radius_variation / amps.sum()
            phases = rng.uniform(0, 2 * np.pi, config.n_harmonics)
            for k, (a, p) in enumerate(zip(amps, phases), start=2):
                radius += a * np.cos(k * theta + p)
        radius *= config.mean_radius
        ctrl = np.stack([radius * np.cos(theta), radius * np.sin(theta)], axis=1)
        ctrl = np.vstack([ctrl, ctrl[:1]])
        spline = CubicSpline(np.linspace(0, 1, n_ctrl + 1), ctrl, bc_type="periodic")
        dense_u = np.linspace(0, 1, 20000)
        dense = spline(dense_u)
        seg = np.linalg.norm(np.diff(dense, axis=0), axis=1)
        s_dense = np.concatenate([[0.0], np.cumsum(seg)])
        self.length = float(s_dense[-1])  # m
        n = max(int(round(self.length / config.sample_spacing)), 16)
        s = np.linspace(0.0, self.length, n, endpoint=False)
        u = np.interp(s, s_dense, dense_u)
        self.points = spline(u)  # (n, 2) m, world frame
        d = spline(u, 1)
        self.tangent_yaw = np.arctan2(d[:, 1], d[:, 0])  # (n,) rad
        self.arc = s  # (n,) m
        self.half_width = config.half_width
        self._tree = cKDTree(self.points)

    @property
    def spacing(self) -> float:
        return self.length / len(self.points)

    def start_pose(self) -> tuple[float, float, float]:
        """(x, y, yaw) of the start line, facing along the course."""
        return float(self.points[0, 0]), float(self.points[0, 1]), float(self.tangent_yaw[0])

    def pose_at(self, arc_length: float) -> tuple[float, float, float]:
        """(x, y, yaw) on the centreline at an arc length (wrapped to the loop)."""
        i = int(round((arc_length % self.length) / self.spacing)) % len(self.points)
        return float(self.points[i, 0]), float(self.points[i, 1]), float(self.tangent_yaw[i])

    def nearest(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Distance [m] and index of the nearest centreline sample for points ``(..., 2)``."""
        dist, idx = self._tree.query(np.asarray(xy, dtype=float))
        return dist, idx

    def signed_offset(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Signed lateral offset [m] (+ = left of the direction of travel) and nearest index."""
        xy = np.asarray(xy, dtype=float)
        _, idx = self.nearest(xy)
        rel = xy - self.points[idx]
        yaw = self.tangent_yaw[idx]
        offset = -np.sin(yaw) * rel[..., 0] + np.cos(yaw) * rel[..., 1]
        return offset, idx

    def query(self, x: float, y: float, yaw: float) -> CourseQuery:
        offset, idx = self.signed_offset(np.array([x, y]))
        i = int(idx)
        return CourseQuery(
            index=i,
            arc_length=float(self.arc[i]),
            lateral_offset=float(offset),
            heading_error=float(wrap_angle(yaw - self.tangent_yaw[i])),
            on_course=bool(abs(offset) <= self.half_width),
        )

    def progress_delta(self, prev_index: int, index: int) -> float:
        """Signed arc length [m] travelled from sample ``prev_index`` to ``index`` (wraps)."""
        n = len(self.points)
        d = (index - prev_index + n // 2) % n - n // 2
        return float(d * self.spacing)

    def waypoints_ahead(self, index: int, count: int, spacing: float) -> np.ndarray:
        """World-frame ``(count, 2)`` centreline points every ``spacing`` m from ``index`` on."""
        step = spacing / self.spacing
        idx = (index + np.round(np.arange(count) * step).astype(int)) % len(self.points)
        return self.points[idx]

    def distance_to_centreline(self, xy: np.ndarray) -> np.ndarray:
        """Unsigned distance [m] of points ``(..., 2)`` from the centreline polyline samples."""
        return self.nearest(xy)[0]

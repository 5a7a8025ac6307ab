"""Eq. 1 costs onto the ground: wheel contact patches, per-axle attribution, BEV rasterisation.

Sec. III-A: the costs are "assigned to BEV grids along the positions of the trajectory". Every
cost sample (block-averaged to ``LabelConfig.label_rate_hz``) is attached to points sampling the
four wheel contact patches at its time, giving world-frame labelled ground points. A LiDAR frame's
labels are those points (over a chosen time span) in the frame's vehicle coordinates, rasterised
(mean per cell + mask) only after augmentation, so augmentation moves labels with the points by
construction. The BEV projection uses the planar pose (x, y, yaw); roll and pitch are ignored.

**Axle attribution** (``LabelConfig.attribution``). The IMU sits between the axles and feels a
front-wheel impact at the moment the *rear* wheels are a wheelbase behind the feature, so giving
every sample to all four patches ("all") puts a ghost of each bump one wheelbase before it and one
after it. Every ground point on the wheel tracks is met twice, first by the front axle and, one
wheelbase of travel later, by the rear axle; ``"axle_min"`` (default) labels each patch point with
the smaller of the two costs felt at those two moments (the front patch at time t pairs with the
cost when the reference point has travelled one wheelbase further, the rear patch with the cost one
wheelbase earlier; arc length of the planar trajectory). A feature is felt at both passages, a ghost
at only one, so the ghost takes the low cost. Where the pair lies outside the recorded trajectory
the sample keeps its own cost.

**Where the cost is felt** (``LabelConfig.cost_at``). ``"wheels"`` (default): eq. 1 of the z
specific force at the chassis point above each wheel, transferred from the IMU by rigid-body
kinematics (:func:`traversability.labels.wheel_specific_force`: the roll and pitch rates tell a
left-wheel impact from a right-wheel one and a front one from a rear one), so each wheel's patches
get their own corner's cost and the axle pairing runs per side (front-left with rear-left). ``"imu"``
(the earlier labels): one cost at the IMU shared by the four wheels (the IMU's z alone cannot tell left
from right). On the default training collection (``python -m traversability.diagnose``, 100
episodes, 0.5 m cells, within-category R^2 in normalised units, unpaved / grassland / profiled road
/ rough) the privileged speed x class x body predictor reaches 0.13 / 0.04 / 0.13 / 0.15 with
``"imu"`` and 0.24 / 0.05 / 0.19 / 0.22 with ``"wheels"``; with the distance to the nearest bump
0.29 / 0.15 / 0.17 / 0.16 and 0.39 / 0.21 / 0.23 / 0.25; labels inside a bump / beside it 2.1x and
2.9x.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .grid import BevGrid

ATTRIBUTIONS = ("axle_min", "all")
COST_POINTS = ("wheels", "imu")


@dataclass(frozen=True)
class VehicleGeometry:
    """Wheel layout; the vehicle reference point is midway between the axles (docs/INTERFACES.md)."""

    wheelbase: float = 2.9  # m, front-to-rear axle distance
    track: float = 1.65  # m, left-to-right wheel centre distance
    patch_length: float = 0.3  # m, contact patch extent along x
    patch_width: float = 0.25  # m, contact patch extent along y
    patch_step: float = 0.15  # m, spacing of the points sampling a patch (<= grid cell)

    def __post_init__(self) -> None:
        for name in ("wheelbase", "track", "patch_step"):
            if not getattr(self, name) > 0:
                raise ValueError(f"VehicleGeometry.{name} must be > 0, got {getattr(self, name)}")
        for name in ("patch_length", "patch_width"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"VehicleGeometry.{name} must be >= 0, got {getattr(self, name)}")

    def patch_offsets(self) -> np.ndarray:
        """Vehicle-frame points ``(P, 2)`` [m] sampling the four contact patches: ``P / 4`` rows per
        wheel in the order front-left, front-right, rear-left, rear-right."""

        def axis(extent: float) -> np.ndarray:
            n = int(math.ceil(extent / self.patch_step)) + 1 if extent > 0 else 1
            return np.linspace(-extent / 2, extent / 2, n)

        dx, dy = np.meshgrid(axis(self.patch_length), axis(self.patch_width), indexing="ij")
        local = np.stack([dx.ravel(), dy.ravel()], axis=1)
        wheels = np.array(
            [[sx * self.wheelbase / 2, sy * self.track / 2] for sx in (1, -1) for sy in (1, -1)]
        )
        return (wheels[:, None, :] + local[None, :, :]).reshape(-1, 2)


@dataclass(frozen=True)
class LabelConfig:
    """How cost samples become labelled ground points."""

    label_rate_hz: float = 50.0  # Hz, cost samples are block-averaged to this rate before projection
    past_s: float = 2.0  # s, default per-frame label span before the frame time
    future_s: float = 12.0  # s, default per-frame label span after the frame time
    attribution: str = "axle_min"  # "axle_min" (see module docstring) or "all" (every patch, every sample)
    cost_at: str = "wheels"  # "wheels" (eq. 1 above each wheel, rigid body) or "imu" (one cost for all four)

    def __post_init__(self) -> None:
        if not self.label_rate_hz > 0:
            raise ValueError(f"LabelConfig.label_rate_hz must be > 0, got {self.label_rate_hz}")
        for name in ("past_s", "future_s"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"LabelConfig.{name} must be >= 0, got {getattr(self, name)}")
        if self.attribution not in ATTRIBUTIONS:
            raise ValueError(f"LabelConfig.attribution must be one of {ATTRIBUTIONS}, got {self.attribution!r}")
        if self.cost_at not in COST_POINTS:
            raise ValueError(f"LabelConfig.cost_at must be one of {COST_POINTS}, got {self.cost_at!r}")


@dataclass(frozen=True)
class LabelPoints:
    """World-frame labelled ground points of an episode, sorted by time."""

    xy: np.ndarray  # (L, 2) float64, world m
    cost: np.ndarray  # (L,) float32, eq. 1
    t: np.ndarray  # (L,) float64, s, time the wheel was there
    speed: np.ndarray  # (L,) float32, m/s, vehicle speed at that time

    def span(self, t0: float, t1: float) -> slice:
        """Index range of points with ``t0 <= t <= t1``."""
        return slice(int(np.searchsorted(self.t, t0, "left")), int(np.searchsorted(self.t, t1, "right")))


def interpolate_planar(traj_t: np.ndarray, traj_pose: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Planar poses ``(n, 3)`` [x, y, yaw] at times ``t`` from a ``(S, 6)`` pose trajectory."""
    yaw = np.unwrap(traj_pose[:, 5])
    return np.stack(
        [np.interp(t, traj_t, traj_pose[:, 0]), np.interp(t, traj_t, traj_pose[:, 1]), np.interp(t, traj_t, yaw)],
        axis=1,
    )


def axle_paired_costs(arc: np.ndarray, cost: np.ndarray, wheelbase: float,
                      rear_cost: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Per-axle labels of samples at travelled arc lengths ``arc (n,)`` [m, non-decreasing].

    ``cost (n,)`` is felt at the front wheel, ``rear_cost (n,)`` (default: ``cost``) at the rear wheel
    of the same side. Returns ``(front (n,), rear (n,))``: ``front[i] = min(cost[i], rear_cost at
    arc[i] + wheelbase)`` (when the rear axle reaches the ground the front axle is on now) and
    ``rear[i] = min(rear_cost[i], cost at arc[i] - wheelbase)``; a pair outside ``[arc[0], arc[-1]]``
    leaves the sample's own cost.
    """
    rear_cost = cost if rear_cost is None else rear_cost
    n = arc.size
    if n == 0:
        return cost.copy(), rear_cost.copy()
    a = arc + 1e-9 * np.arange(n)  # strictly increasing where the vehicle stood still
    ahead, behind = arc + wheelbase, arc - wheelbase
    front = np.where(ahead <= a[-1], np.minimum(cost, np.interp(ahead, a, rear_cost)), cost)
    rear = np.where(behind >= a[0], np.minimum(rear_cost, np.interp(behind, a, cost)), rear_cost)
    return front, rear


def make_label_points(
    traj_t: np.ndarray,
    traj_pose: np.ndarray,
    cost_t: np.ndarray,
    cost: np.ndarray,
    vehicle: VehicleGeometry = VehicleGeometry(),
    cfg: LabelConfig = LabelConfig(),
) -> LabelPoints:
    """Attach cost samples to the wheel contact patches along the trajectory (world frame).

    ``traj_t (S,)`` s and ``traj_pose (S, 6)`` world poses; ``cost_t (T,)`` s and ``cost`` either
    ``(T,)`` (one cost for the four wheels, :func:`traversability.labels.cost_from_imu`) or ``(4, T)``
    (front-left, front-right, rear-left, rear-right: :func:`traversability.labels.wheel_costs_from_imu`).
    Samples outside the trajectory's time span are dropped. ``cfg.attribution`` decides which cost
    each patch gets (module docstring); ``cfg.cost_at`` is the caller's choice of ``cost``.
    """
    traj_t, traj_pose = np.asarray(traj_t, np.float64), np.asarray(traj_pose, np.float64)
    cost_t, cost = np.asarray(cost_t, np.float64), np.asarray(cost, np.float64)
    for name, arr in (("traj_t", traj_t), ("traj_pose", traj_pose), ("cost_t", cost_t), ("cost", cost)):
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"{name} contains non-finite values")
    if traj_pose.shape != (traj_t.size, 6) or traj_t.size < 2 or np.any(np.diff(traj_t) <= 0):
        raise ValueError("trajectory needs >= 2 strictly increasing times and (S, 6) poses")
    wheels = np.broadcast_to(cost, (4, cost.shape[-1])) if cost.ndim == 1 else cost
    if wheels.shape != (4, cost_t.size):
        raise ValueError(f"cost must have shape (T,) or (4, T) with T = {cost_t.size}, got {cost.shape}")
    keep = (cost_t >= traj_t[0]) & (cost_t <= traj_t[-1])
    cost_t, wheels = cost_t[keep], wheels[:, keep]
    if cost_t.size == 0:
        return LabelPoints(np.empty((0, 2)), np.empty(0, np.float32), np.empty(0), np.empty(0, np.float32))
    b = np.floor((cost_t - cost_t[0]) * cfg.label_rate_hz).astype(np.int64)
    n = np.bincount(b)
    nz = n > 0
    tb = (np.bincount(b, weights=cost_t)[nz] / n[nz])
    cb = np.stack([np.bincount(b, weights=w)[nz] / n[nz] for w in wheels])  # (4, n) per wheel
    pose = interpolate_planar(traj_t, traj_pose, tb)
    vxy = np.gradient(traj_pose[:, :2], traj_t, axis=0)
    speed = np.interp(tb, traj_t, np.hypot(vxy[:, 0], vxy[:, 1]))
    off = vehicle.patch_offsets()
    p = off.shape[0]
    if cfg.attribution == "axle_min":
        step = np.hypot(*np.diff(traj_pose[:, :2], axis=0).T)
        arc = np.interp(tb, traj_t, np.concatenate([[0.0], np.cumsum(step)]))
        (fl, rl), (fr, rr) = (axle_paired_costs(arc, cb[side], vehicle.wheelbase, cb[side + 2]) for side in (0, 1))
        cb = np.stack([fl, fr, rl, rr])
    per_point = np.repeat(cb.T, p // 4, axis=1)  # patch_offsets: p / 4 points per wheel, FL FR RL RR
    c, s = np.cos(pose[:, 2]), np.sin(pose[:, 2])
    wx = pose[:, None, 0] + c[:, None] * off[None, :, 0] - s[:, None] * off[None, :, 1]
    wy = pose[:, None, 1] + s[:, None] * off[None, :, 0] + c[:, None] * off[None, :, 1]
    return LabelPoints(
        xy=np.stack([wx.ravel(), wy.ravel()], axis=1),
        cost=per_point.ravel().astype(np.float32),
        t=np.repeat(tb, p),
        speed=np.repeat(speed, p).astype(np.float32),
    )


def world_to_vehicle(xy: np.ndarray, pose: np.ndarray) -> np.ndarray:
    """World points ``(n, 2)`` into the vehicle frame of ``pose`` [x, y, z, roll, pitch, yaw]."""
    c, s = math.cos(pose[5]), math.sin(pose[5])
    d = xy - np.asarray(pose[:2])[None, :]
    return np.stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]], axis=1)


def frame_label_points(labels: LabelPoints, pose: np.ndarray, t0: float, t1: float) -> np.ndarray:
    """Labelled ground points driven over in ``[t0, t1]``, in ``pose``'s vehicle frame: ``(M, 3)``
    float32 ``[x, y, cost]``."""
    sl = labels.span(t0, t1)
    out = np.empty((sl.stop - sl.start, 3), np.float32)
    out[:, :2] = world_to_vehicle(labels.xy[sl], pose)
    out[:, 2] = labels.cost[sl]
    return out


def rasterise_labels(points: np.ndarray, grid: BevGrid) -> tuple[np.ndarray, np.ndarray]:
    """Mean label cost per cell: ``(cost (H, W) float32, mask (H, W) bool)``; unlabelled cells 0."""
    points = np.asarray(points)
    if points.ndim != 2 or points.shape[1] < 3:
        raise ValueError(f"label points must have shape (M, 3), got {points.shape}")
    if not np.all(np.isfinite(points[:, :3])):
        raise ValueError("label points contain non-finite values")
    i, j, valid = grid.cell_index(points)
    flat = (i * grid.W + j)[valid]
    n = np.bincount(flat, minlength=grid.H * grid.W)
    s = np.bincount(flat, weights=points[valid, 2], minlength=grid.H * grid.W)
    mask = n > 0
    cost = np.zeros(grid.H * grid.W, np.float32)
    cost[mask] = s[mask] / n[mask]
    return cost.reshape(grid.shape), mask.reshape(grid.shape)

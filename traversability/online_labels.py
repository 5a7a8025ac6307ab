"""Self-labelling on the vehicle (metaverse.tex Sec. III-B): the queues the adaptation learns from.

:class:`SelfLabelQueues` keeps, while the vehicle drives,

* a queue of recent LiDAR frames ``(t, cloud, pose, speed)`` (one every ``frame_period_s``), and
* the IMU rows and the pose trajectory of the last ``buffer_s`` seconds,

and gives the *settled* labels of that buffer: the eq. 1 wavelet cost of the IMU's z specific
force (:class:`~traversability.labels.OnlineCost`; above each wheel where ``cfg.labels.cost_at`` is
``"wheels"``, as in the offline dataset), dropping the newest ``settle_s`` seconds that
still lie in the cone of influence of the buffer end, attached to the wheel contact patches along
the trajectory (:func:`~traversability.labels.make_label_points`). :func:`build_update_batch`
rasterises them into the BEV grids of the frames of one window (the same
:func:`~traversability.labels.rasterise_labels` as the offline dataset's ``window`` labels);
:class:`UpdateJob` is the snapshot one update works on. The worker that adapts on it is
:class:`traversability.online_worker.OnlineAdapter`.
"""
from __future__ import annotations

import math
import threading
from collections import deque
from dataclasses import dataclass

import numpy as np

from .labels import LabelPoints, OnlineCost, frame_label_points, make_label_points, rasterise_labels
from .model.batch import FrameBatch, make_batch
from .model.config import ModelConfig
from .normalise import CostNormaliser
from .online_config import OnlineConfig


@dataclass
class UpdateJob:
    """What one update adapts on: a snapshot of the queues taken when it is submitted."""

    now: float  # driving clock at submission
    label_end: float  # newest settled label time
    frames: list  # (t, cloud, pose6, speed)
    labels: LabelPoints


class SelfLabelQueues:
    """Frame queue, IMU cost buffer and pose trajectory of one episode; see the module docstring.

    ``lock``: the adapter's lock, which guards the frame queue, the trajectory and the driving
    clock ``now`` [s] (the worker thread reads them); the IMU cost buffer is touched by the
    caller's thread only. ``imu_rate``: Hz of the IMU rows passed to :meth:`push_motion`.
    Built empty (a reset builds a new one, under ``lock``)."""

    def __init__(self, cfg: OnlineConfig, imu_rate: float, lock: threading.Lock) -> None:
        self.cfg, self.lock = cfg, lock
        self.frames: deque = deque(maxlen=max(2, int(math.ceil(cfg.window_s / cfg.frame_period_s)) + 8))
        self.cost = OnlineCost(imu_rate, buffer_s=cfg.buffer_s)
        self.imu_pushes = 0  # IMU pushes so far: the key of the settled-cost cache
        self.settled: tuple[int, np.ndarray, np.ndarray] | None = None
        n = int(round(cfg.buffer_s * imu_rate))
        self.traj_t: deque = deque(maxlen=n)
        self.traj_pose: deque = deque(maxlen=n)
        self.last_frame_t = -math.inf
        self.now = 0.0

    def push_motion(self, imu: np.ndarray, poses: np.ndarray) -> None:
        """IMU rows ``(n, 7)`` [t, ax, ay, az, wx, wy, wz] (specific force m/s^2, rad/s) and poses
        ``(m, 7)`` [t, x, y, z, roll, pitch, yaw] (world, m / rad) of one control period."""
        imu, poses = np.asarray(imu, np.float64), np.asarray(poses, np.float64)
        if poses.ndim != 2 or poses.shape[1] != 7 or not np.all(np.isfinite(poses)):
            raise ValueError(f"poses must be finite with shape (m, 7), got {poses.shape}")
        if len(imu):
            self.cost.push(imu)
            self.imu_pushes += 1
        with self.lock:
            for row in poses:
                if not self.traj_t or row[0] > self.traj_t[-1]:
                    self.traj_t.append(row[0])
                    self.traj_pose.append(row[1:])
            if len(poses):
                self.now = max(self.now, float(poses[-1, 0]))

    def push_frame(self, t: float, cloud: np.ndarray, pose: np.ndarray, speed: float) -> None:
        """A LiDAR sweep ``cloud (N, 3)`` [m, vehicle frame] at time ``t`` [s], vehicle pose
        ``[x, y, z, roll, pitch, yaw]`` and speed [m/s]; kept if ``frame_period_s`` has passed."""
        if t - self.last_frame_t < self.cfg.frame_period_s - 1e-9:
            return
        pose = np.asarray(pose, np.float64).reshape(-1)
        if pose.shape != (6,) or not np.all(np.isfinite(pose)) or not math.isfinite(speed):
            raise ValueError("push_frame: pose must be a finite 6-vector and speed finite")
        with self.lock:
            self.frames.append((float(t), np.array(cloud, np.float32, copy=True), pose, float(speed)))
            self.last_frame_t = float(t)

    def settled_labels(self, since: float = -math.inf) -> LabelPoints:
        """Self-labelled world points of the buffer whose cost has settled (time > ``since`` [s])."""
        if self.settled is None or self.settled[0] != self.imu_pushes:
            # the wavelet transform of the whole buffer (~10 ms): once per IMU push, however
            # many callers (the update and the provider's online MSE) ask in one step
            g = self.cfg.geometry
            wheels = (g.wheelbase, g.track) if self.cfg.labels.cost_at == "wheels" else None
            self.settled = (self.imu_pushes, *self.cost.recent(self.cfg.buffer_s, self.cfg.settle_s, wheels))
        _, t, c = self.settled
        with self.lock:
            traj_t, traj_pose = np.asarray(self.traj_t), np.asarray(self.traj_pose)
        keep = t > since
        if keep.sum() < 2 or len(traj_t) < 2:
            return LabelPoints(np.empty((0, 2)), np.empty(0, np.float32), np.empty(0), np.empty(0, np.float32))
        return make_label_points(traj_t, traj_pose.reshape(-1, 6), t[keep], c[..., keep], self.cfg.geometry,
                                 self.cfg.labels)


def build_update_batch(frames: list, labels: LabelPoints, label_end: float, cfg: OnlineConfig,
                       model_cfg: ModelConfig, normaliser: CostNormaliser) -> FrameBatch | None:
    """The update's batch: frames of ``(label_end - M, label_end]`` [s] labelled with the driving
    of that span (the ``window`` labels of meta-training); None if too few cells are labelled."""
    c, grid = cfg, model_cfg.grid
    t0 = label_end - c.window_s
    inside = [f for f in frames if t0 < f[0] <= label_end]
    if not inside:
        return None
    pick = np.unique(np.linspace(0, len(inside) - 1, min(c.frames, len(inside))).round().astype(int))
    clouds, speeds, costs, masks = [], [], [], []
    for k in pick:
        t, cloud, pose, speed = inside[k]
        cost, mask = rasterise_labels(frame_label_points(labels, pose, t0, label_end), grid)
        if mask.any():
            clouds.append(cloud), speeds.append(speed), costs.append(cost), masks.append(mask)
    if not clouds or sum(int(m.sum()) for m in masks) < c.min_labelled_cells:
        return None
    return make_batch(clouds, np.asarray(speeds), np.stack(costs), np.stack(masks), model_cfg, normaliser)

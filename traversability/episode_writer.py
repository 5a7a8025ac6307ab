"""Writing the on-disk episode format (one HDF5 file per episode, Sec. III-B; docs/DATASET.md).

:class:`EpisodeWriter` (streaming, for a collector) or :func:`write_episode` (one call). Both
write ``<name>.h5.tmp`` and publish it onto ``<name>.h5`` through :func:`~traversability.atomic.atomic_path`
(fsync, ``os.replace``) only after the costs (eq. 1) and labels are computed and the file is
flagged complete, so an interrupted run never leaves a ``.h5`` that a loader would take for whole.
:func:`episode_labels` is the one computation of a file's costs and labels (also used by
:mod:`traversability.relabel`).
"""
from __future__ import annotations

import dataclasses
import json
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import h5py
import numpy as np

from .atomic import atomic_path
from .episode_format import FOOTPRINT_ROLES, FORMAT_NAME, FORMAT_VERSION, EpisodeMeta
from .labels import (CostConfig, LabelConfig, LabelPoints, VehicleGeometry, cost_from_imu, make_label_points,
                     wheel_costs_from_imu)


def _finite(name: str, a: np.ndarray, shape: tuple) -> np.ndarray:
    """float64 copy of ``a`` checked for ``shape`` (``-1`` matches any length) and finiteness."""
    a = np.asarray(a, dtype=np.float64)
    if a.ndim != len(shape) or any(s not in (-1, n) for s, n in zip(shape, a.shape)):
        raise ValueError(f"{name} must have shape {shape}, got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} contains non-finite values")
    return a


def episode_labels(imu: np.ndarray, traj_t: np.ndarray, traj_pose: np.ndarray, frame_t: np.ndarray,
                   cost_cfg: CostConfig, label_cfg: LabelConfig, geometry: VehicleGeometry
                   ) -> tuple[np.ndarray, np.ndarray, LabelPoints, np.ndarray]:
    """An episode's eq. 1 cost ``(cost_t, cost)`` from its IMU, its labelled ground points and each
    frame's default label span ``(F, 2)`` (index range into the points), as stored in a file. The
    stored cost is the one at the IMU; the labels take the one above each wheel where
    ``label_cfg.cost_at == "wheels"``."""
    cost_t, cost = cost_from_imu(imu, cost_cfg)
    at_wheels = (wheel_costs_from_imu(imu, geometry.wheelbase, geometry.track, cost_cfg)[1]
                 if label_cfg.cost_at == "wheels" else cost)
    lab = make_label_points(traj_t, traj_pose, cost_t, at_wheels, geometry, label_cfg)
    spans = np.stack([np.searchsorted(lab.t, frame_t - label_cfg.past_s, "left"),
                      np.searchsorted(lab.t, frame_t + label_cfg.future_s, "right")], axis=1)
    return cost_t, cost, lab, spans


class EpisodeWriter:
    """Streaming writer. ``add_frame`` per LiDAR sweep, ``add_imu`` / ``add_pose`` as samples come,
    then ``close()`` computes the cost and labels from the whole episode and publishes atomically.
    As a context manager, an exception aborts (the ``.tmp`` is removed, nothing is published)."""

    def __init__(self, path: str | os.PathLike, meta: EpisodeMeta, compression: str | None = None):
        """``compression``: None (fastest reads) or an h5py filter such as ``"lzf"`` for the clouds."""
        self.path = Path(path)
        if self.path.suffix != ".h5":
            raise ValueError(f"episode path must end in .h5, got {self.path}")
        self.meta, self.tmp = meta, self.path.with_name(self.path.name + ".tmp")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._f = h5py.File(self.tmp, "w")
        self._pts = self._f.create_dataset("lidar/points", (0, 3), np.float32, maxshape=(None, 3), chunks=(16384, 3),
                                          compression=compression)
        self._offsets, self._frames = [0], {k: [] for k in ("t", "pose", "speed", "velocity", "terrain_class",
                                                               "region")}
        self._imu: list[np.ndarray] = []
        self._traj_t: list[np.ndarray] = []
        self._traj_pose: list[np.ndarray] = []
        self._ctrl_t: list[np.ndarray] = []
        self._ctrl: list[np.ndarray] = []
        self._footprints: np.ndarray | None = None
        self._footprint_roles: np.ndarray | None = None

    def add_frame(self, t: float, pose: np.ndarray, velocity: np.ndarray, points: np.ndarray,
                  terrain_class: int, speed: float | None = None, region: int = -1) -> None:
        """One sweep: time [s], world pose [x,y,z,roll,pitch,yaw], vehicle-frame planar velocity
        [vx, vy] m/s, cloud (N, 3) vehicle frame, class id of the terrain under the vehicle, and the
        index of the world region under it (-1 = unknown; the local-consistency report uses it)."""
        pose, velocity = _finite("pose", pose, (6,)), _finite("velocity", velocity, (2,))
        pts = _finite("points", points, (-1, 3)).astype(np.float32)
        if not math.isfinite(t) or (self._frames["t"] and t <= self._frames["t"][-1]):
            raise ValueError(f"frame time must be finite and increasing, got {t}")
        if not 0 <= int(terrain_class) < len(self.meta.terrain_classes):
            raise ValueError(f"terrain_class {terrain_class} outside 0..{len(self.meta.terrain_classes) - 1}")
        speed = float(np.hypot(*velocity)) if speed is None else float(speed)
        if not math.isfinite(speed):
            raise ValueError("speed must be finite")
        n0 = self._offsets[-1]
        self._pts.resize((n0 + len(pts), 3))
        self._pts[n0:] = pts
        self._offsets.append(n0 + len(pts))
        for k, v in (("t", float(t)), ("pose", pose), ("speed", speed), ("velocity", velocity),
                     ("terrain_class", int(terrain_class)), ("region", int(region))):
            self._frames[k].append(v)

    def add_imu(self, rows: np.ndarray) -> None:
        """IMU rows ``(n, 7)`` [t, fx, fy, fz, wx, wy, wz] (docs/INTERFACES.md)."""
        self._imu.append(_finite("imu", np.atleast_2d(rows), (-1, 7)))

    def add_pose(self, t: np.ndarray, pose: np.ndarray) -> None:
        """High-rate ground-truth poses: times ``(n,)`` s and ``(n, 6)`` world poses."""
        t = np.atleast_1d(np.asarray(t, np.float64))
        self._traj_t.append(_finite("trajectory t", t, (-1,)))
        self._traj_pose.append(_finite("trajectory pose", np.atleast_2d(pose), (t.size, 6)))

    def add_control(self, t: np.ndarray, action: np.ndarray) -> None:
        """Driver's actions: times ``(n,)`` s at which each command starts (increasing, also across
        calls) and ``(n, 2)`` normalised actions in [-1, 1] (docs/INTERFACES.md: ``a0 = steer /
        max_steer``, ``a1 = 2 target_speed / max_speed - 1``). Stored under ``control/`` (optional)."""
        t = _finite("control t", np.atleast_1d(np.asarray(t, np.float64)), (-1,))
        a = _finite("control action", np.atleast_2d(action), (t.size, 2))
        if np.any(np.abs(a) > 1.0):
            raise ValueError(f"control action must lie in [-1, 1], got range [{a.min()}, {a.max()}]")
        prev = self._ctrl_t[-1][-1:] if self._ctrl_t and self._ctrl_t[-1].size else np.empty(0)
        if np.any(np.diff(np.concatenate([prev, t])) <= 0):
            raise ValueError("control times must be strictly increasing")
        self._ctrl_t.append(t)
        self._ctrl.append(a)

    def add_footprints(self, footprints: np.ndarray, roles: Sequence[str]) -> None:
        """Ground truth of the world's bodies, for evaluation only (never a network input):
        ``(n, 7)`` world-frame footprints ``[x, y, yaw, a, b, height, ellipse]`` -- centre [m],
        heading [rad], half-extents along the body's own x and y [m], height above ground [m],
        1.0 for an ellipse footprint and 0.0 for a rectangle -- and each body's role, one of
        :data:`FOOTPRINT_ROLES`. Stored under ``world/`` (optional; one call per episode)."""
        fp = _finite("footprints", np.asarray(footprints, np.float64).reshape(-1, 7), (-1, 7))
        roles = list(roles)
        if len(roles) != len(fp):
            raise ValueError(f"footprint roles: {len(roles)} roles for {len(fp)} footprints")
        unknown = sorted(set(roles) - set(FOOTPRINT_ROLES))
        if unknown:
            raise ValueError(f"footprint roles {unknown} not in {FOOTPRINT_ROLES}")
        if np.any(fp[:, 3:5] <= 0):
            raise ValueError("footprint half-extents (columns 3, 4) must be > 0")
        self._footprints = fp
        self._footprint_roles = np.array([FOOTPRINT_ROLES.index(r) for r in roles], np.int8)

    @property
    def is_open(self) -> bool:
        return self._f.id.valid

    def abort(self) -> None:
        """Discard everything written so far (idempotent)."""
        if self._f.id.valid:
            self._f.close()
        self.tmp.unlink(missing_ok=True)

    def close(self) -> Path:
        """Compute cost and labels, flag complete, fsync, ``os.replace`` onto ``path``
        (:func:`~traversability.atomic.atomic_path` on the writer's ``.h5.tmp``)."""
        if not self.is_open:
            raise ValueError(f"writer for {self.path} is already closed or aborted")
        with atomic_path(self.path, mode=None, tmp=self.tmp):
            try:
                self._finish()
            except BaseException:
                self.abort()
                raise
        return self.path

    def _finish(self) -> None:
        """Write the episode's costs, labels and attributes into the temporary file and close it
        (flagged complete last); :meth:`close` then fsyncs and publishes it."""
        fr = {k: np.asarray(v) for k, v in self._frames.items()}
        if len(fr["t"]) < 1 or not self._imu:
            raise ValueError("an episode needs at least one frame and an IMU stream")
        imu = np.concatenate(self._imu)
        if self._traj_t:
            traj_t, traj_pose = np.concatenate(self._traj_t), np.concatenate(self._traj_pose)
        else:
            traj_t, traj_pose = fr["t"], fr["pose"]
        cost_t, cost, lab, lr = episode_labels(imu, traj_t, traj_pose, fr["t"], self.meta.cost, self.meta.labels,
                                               self.meta.geometry)
        f = self._f
        f["lidar/offsets"] = np.asarray(self._offsets, np.int64)
        f["frames/t"], f["frames/pose"] = fr["t"].astype(np.float64), fr["pose"]
        f["frames/speed"], f["frames/velocity"] = fr["speed"].astype(np.float32), fr["velocity"].astype(np.float32)
        f["frames/terrain_class"], f["frames/label_range"] = fr["terrain_class"].astype(np.int16), lr.astype(np.int64)
        if np.any(fr["region"] >= 0):
            f["frames/region"] = fr["region"].astype(np.int16)
        f["imu"], f["trajectory/t"], f["trajectory/pose"] = imu, traj_t, traj_pose
        f["cost/t"], f["cost/value"] = cost_t, cost.astype(np.float32)
        if self._ctrl_t:
            f["control/t"], f["control/action"] = np.concatenate(self._ctrl_t), np.concatenate(self._ctrl).astype(np.float32)
        f["labels/xy"], f["labels/cost"], f["labels/t"], f["labels/speed"] = lab.xy, lab.cost, lab.t, lab.speed
        if self._footprints is not None:
            f["world/footprints"], f["world/role"] = self._footprints, self._footprint_roles
            f["world"].attrs["roles"] = json.dumps(list(FOOTPRINT_ROLES))
        m = self.meta
        for k, v in (("format", FORMAT_NAME), ("version", FORMAT_VERSION), ("seed", int(m.seed)),
                     ("scene", m.scene), ("terrain_classes", json.dumps(list(m.terrain_classes))),
                     ("class_mix", json.dumps(m.class_mix)), ("vehicle", json.dumps(m.vehicle)),
                     ("geometry", json.dumps(dataclasses.asdict(m.geometry))),
                     ("cost_config", json.dumps(dataclasses.asdict(m.cost))),
                     ("label_config", json.dumps(dataclasses.asdict(m.labels)))):
            f.attrs[k] = v
        f.attrs["complete"] = True  # last: a file without it is never loaded
        f.flush()
        f.close()

    def __enter__(self) -> "EpisodeWriter":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None and self.is_open:
            self.close()
        elif exc_type is not None:
            self.abort()


@dataclass
class EpisodeData:
    """A whole episode as numpy arrays, for :func:`write_episode`."""

    frame_t: np.ndarray  # (F,) s
    frame_pose: np.ndarray  # (F, 6) world [x, y, z, roll, pitch, yaw]
    frame_velocity: np.ndarray  # (F, 2) m/s, vehicle-frame [vx, vy]
    frame_class: np.ndarray  # (F,) int, index into EpisodeMeta.terrain_classes
    points: Sequence[np.ndarray]  # F clouds (N_k, 3) float32, vehicle frame
    imu: np.ndarray  # (T, 7) [t, fx, fy, fz, wx, wy, wz]
    traj_t: np.ndarray | None = None  # (S,) s, high-rate trajectory (default: frame poses)
    traj_pose: np.ndarray | None = None  # (S, 6)


def write_episode(path: str | os.PathLike, episode: EpisodeData, meta: EpisodeMeta) -> Path:
    """Write a whole episode in one call through :class:`EpisodeWriter`; returns the published path."""
    with EpisodeWriter(path, meta) as w:
        for k in range(len(episode.frame_t)):
            w.add_frame(float(episode.frame_t[k]), episode.frame_pose[k], episode.frame_velocity[k],
                        episode.points[k], int(episode.frame_class[k]))
        w.add_imu(episode.imu)
        if episode.traj_t is not None:
            w.add_pose(episode.traj_t, episode.traj_pose)
    return w.path

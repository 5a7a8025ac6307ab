"""On-disk episode format (one HDF5 file per episode) and meta-learning windows (Sec. III-B, IV-A).

Writing: :class:`EpisodeWriter` (streaming, for a collector) or :func:`write_episode` (one call).
Both write ``<name>.h5.tmp`` and ``os.replace`` it onto ``<name>.h5`` only after the costs (eq. 1)
and labels are computed and the file is flagged complete, so an interrupted run never leaves a
``.h5`` that a loader would take for whole. Reading: :func:`open_dataset` (skips ``*.tmp``, reports
bad files), :class:`Episode`, :class:`WindowDataset` (tau(t-M, t) / tau(t, t+K) windows),
:class:`FrameDataset` (plain frames), :func:`split_episodes`, :func:`summarise`. The layout is
described in docs/DATASET.md.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import sys
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import h5py
import numpy as np

from .augment import IDENTITY, AugmentConfig, Transform2D, sample_transform
from .grid import BevGrid, grid_preset
from .labels import (CostConfig, LabelConfig, LabelPoints, VehicleGeometry, cost_from_imu,
                     frame_label_points, make_label_points, rasterise_labels)

FORMAT_NAME = "offroad-metaverse-episode"
FORMAT_VERSION = 1
EVAL_CATEGORIES = ("unpaved", "grassland", "profiled_road", "rough")
FOOTPRINT_ROLES = ("bump", "vegetation", "obstacle", "puddle")  # ground-truth body roles (world/role)


class DatasetFormatError(ValueError):
    """A file that is not a complete episode of this format; the message starts with its path."""


@dataclass(frozen=True)
class EpisodeMeta:
    """Per-episode metadata stored as file attributes."""

    terrain_classes: tuple[str, ...]  # names indexed by the per-frame class id
    seed: int = 0  # seed the episode was generated with
    scene: str = ""  # scene / course name
    class_mix: dict[str, float] = field(default_factory=dict)  # terrain class -> fraction
    vehicle: dict[str, Any] = field(default_factory=dict)  # vehicle parameters (JSON-able)
    geometry: VehicleGeometry = VehicleGeometry()  # wheel layout used for the labels
    cost: CostConfig = CostConfig()
    labels: LabelConfig = LabelConfig()

    def __post_init__(self) -> None:
        if not self.terrain_classes or not all(isinstance(c, str) for c in self.terrain_classes):
            raise ValueError("EpisodeMeta.terrain_classes must be a non-empty sequence of str")
        object.__setattr__(self, "terrain_classes", tuple(self.terrain_classes))
        json.dumps(self.vehicle), json.dumps(self.class_mix)  # must be JSON-able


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
    frame's default label span ``(F, 2)`` (index range into the points), as stored in a file."""
    cost_t, cost = cost_from_imu(imu, cost_cfg)
    lab = make_label_points(traj_t, traj_pose, cost_t, cost, geometry, label_cfg)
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
        """Compute cost and labels, flag complete, fsync, ``os.replace`` onto ``path``."""
        if not self.is_open:
            raise ValueError(f"writer for {self.path} is already closed or aborted")
        try:
            self._finish()
        except BaseException:
            self.abort()
            raise
        os.replace(self.tmp, self.path)
        return self.path

    def _finish(self) -> None:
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
        with open(self.tmp, "rb+") as fh:
            os.fsync(fh.fileno())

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
    with EpisodeWriter(path, meta) as w:
        for k in range(len(episode.frame_t)):
            w.add_frame(float(episode.frame_t[k]), episode.frame_pose[k], episode.frame_velocity[k],
                        episode.points[k], int(episode.frame_class[k]))
        w.add_imu(episode.imu)
        if episode.traj_t is not None:
            w.add_pose(episode.traj_t, episode.traj_pose)
    return w.path


class Episode:
    """A validated episode; small arrays in memory, LiDAR read lazily (handle reopened per process)."""

    _REQUIRED = ("lidar/points", "lidar/offsets", "frames/t", "frames/pose", "frames/speed", "frames/velocity",
                 "frames/terrain_class", "frames/label_range", "imu", "cost/t", "cost/value",
                 "labels/xy", "labels/cost", "labels/t", "labels/speed")

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)
        self._f: h5py.File | None = None
        try:
            with h5py.File(self.path, "r") as f:
                if f.attrs.get("format") != FORMAT_NAME:
                    raise DatasetFormatError(f"{self.path}: not an {FORMAT_NAME} file (format attr "
                                             f"{f.attrs.get('format')!r})")
                if int(f.attrs.get("version", -1)) != FORMAT_VERSION:
                    raise DatasetFormatError(f"{self.path}: unsupported version {f.attrs.get('version')}")
                if not bool(f.attrs.get("complete", False)):
                    raise DatasetFormatError(f"{self.path}: episode not flagged complete")
                missing = [k for k in self._REQUIRED if k not in f]
                if missing:
                    raise DatasetFormatError(f"{self.path}: missing datasets {missing}")
                self._load(f)
        except DatasetFormatError:
            raise
        except (OSError, KeyError, ValueError, TypeError, json.JSONDecodeError) as e:
            raise DatasetFormatError(f"{self.path}: unreadable or truncated episode ({e})") from e

    def _load(self, f: h5py.File) -> None:
        self.attrs = {k: f.attrs[k] for k in f.attrs}
        self.class_names: tuple[str, ...] = tuple(json.loads(self.attrs["terrain_classes"]))
        self.t, self.pose = f["frames/t"][:], f["frames/pose"][:]
        self.speed, self.velocity = f["frames/speed"][:], f["frames/velocity"][:]
        self.terrain_class, self.label_range = f["frames/terrain_class"][:], f["frames/label_range"][:]
        # optional world region under the vehicle per frame (-1 where the file has none)
        self.region = (f["frames/region"][:].astype(np.int64) if "frames/region" in f
                       else np.full(len(self.t), -1, np.int64))
        self.offsets, self.imu = f["lidar/offsets"][:], f["imu"][:]
        self.cost_t, self.cost = f["cost/t"][:], f["cost/value"][:]
        self.labels = LabelPoints(f["labels/xy"][:], f["labels/cost"][:], f["labels/t"][:], f["labels/speed"][:])
        # optional control stream (files written before it existed have none): empty arrays
        self.control_t = f["control/t"][:] if "control/t" in f else np.empty(0, np.float64)
        self.control = f["control/action"][:] if "control/action" in f else np.empty((0, 2), np.float32)
        if self.control.shape != (len(self.control_t), 2):
            raise DatasetFormatError(f"{self.path}: control/action shape {self.control.shape} does not match "
                                     f"control/t {self.control_t.shape}")
        # optional ground-truth footprints of the world's bodies (evaluation only)
        self.footprints = f["world/footprints"][:] if "world/footprints" in f else np.empty((0, 7))
        self.footprint_role = f["world/role"][:].astype(np.int64) if "world/role" in f else np.empty(0, np.int64)
        if "world/footprints" in f:
            roles = json.loads(f["world"].attrs.get("roles", "[]"))
            if tuple(roles) != FOOTPRINT_ROLES or self.footprints.shape != (len(self.footprint_role), 7):
                raise DatasetFormatError(f"{self.path}: world/footprints or world/role malformed")
        n = len(self.t)
        ok = (self.pose.shape == (n, 6) and self.offsets.shape == (n + 1,) and self.offsets[0] == 0
              and np.all(np.diff(self.offsets) >= 0) and self.offsets[-1] == f["lidar/points"].shape[0]
              and self.label_range.shape == (n, 2) and len(self.speed) == n and len(self.terrain_class) == n)
        if not ok or n == 0:
            raise DatasetFormatError(f"{self.path}: inconsistent array shapes")
        if self.terrain_class.min() < 0 or self.terrain_class.max() >= len(self.class_names):
            raise DatasetFormatError(f"{self.path}: terrain class ids outside the class names")

    @property
    def n_frames(self) -> int:
        return len(self.t)

    def points(self, k: int) -> np.ndarray:
        """LiDAR cloud of frame ``k``: ``(N, 3)`` float32, vehicle frame."""
        try:
            if self._f is None:
                self._f = h5py.File(self.path, "r")
            return self._f["lidar/points"][self.offsets[k] : self.offsets[k + 1]]
        except OSError as e:
            raise DatasetFormatError(f"{self.path}: cannot read frame {k} ({e})") from e

    def label_points(self, k: int, t0: float | None = None, t1: float | None = None) -> np.ndarray:
        """Labels of frame ``k`` in its vehicle frame ``(M, 3)`` [x, y, cost], from driving in
        ``[t0, t1]`` (default: the span stored at write time, LabelConfig past_s / future_s)."""
        if t0 is None or t1 is None:
            a, b = self.label_range[k]
            t0, t1 = self.labels.t[a] if b > a else 0.0, self.labels.t[b - 1] if b > a else -1.0
        return frame_label_points(self.labels, self.pose[k], t0, t1)

    def __getstate__(self) -> dict:
        return {**self.__dict__, "_f": None}

    def close(self) -> None:
        if self._f is not None:
            self._f.close()
            self._f = None


@dataclass
class OpenedDataset:
    episodes: list[Episode]
    bad: list[str]  # one message per file that failed to load, each naming the file


def open_dataset(directory: str | os.PathLike) -> OpenedDataset:
    """Load every ``*.h5`` episode under ``directory`` (``*.h5.tmp`` ignored); bad files are
    reported in ``.bad`` and by ``warnings.warn``, never raised."""
    if not Path(directory).is_dir():
        raise FileNotFoundError(f"dataset directory {directory} does not exist")
    episodes, bad = [], []
    for p in sorted(Path(directory).glob("*.h5")):
        try:
            episodes.append(Episode(p))
        except DatasetFormatError as e:
            bad.append(str(e))
            warnings.warn(str(e), stacklevel=2)
    return OpenedDataset(episodes, bad)


def split_episodes(paths: Sequence[str | os.PathLike], fractions: dict[str, float], seed: int) -> dict[str, list[Path]]:
    """Split by episode (never a frame of one episode in two splits), reproducible from ``seed``."""
    if not fractions or any(v < 0 for v in fractions.values()) or sum(fractions.values()) <= 0:
        raise ValueError(f"fractions must be non-negative with a positive sum, got {fractions}")
    names = sorted(Path(p) for p in paths)
    order = np.random.default_rng(seed).permutation(len(names))
    total = sum(fractions.values())
    bounds = np.round(np.cumsum([v / total for v in fractions.values()]) * len(names)).astype(int)
    out, start = {}, 0
    for name, stop in zip(fractions, bounds):
        out[name] = [names[i] for i in order[start:stop]]
        start = stop
    return out


@dataclass(frozen=True)
class WindowConfig:
    """Meta-learning window (Sec. III-B, IV-A): tau(t-M, t) meta-train, tau(t, t+K) meta-eval."""

    past_s: float = 8.0  # s, M
    future_s: float = 8.0  # s, K
    n_train: int = 8  # LiDAR frames in meta-train
    n_eval: int = 8  # LiDAR frames in meta-eval
    stride_s: float = 1.0  # s, spacing of reference times t
    label_mode: str = "window"  # "window": labels from driving inside the window's own span; "frame": stored span

    def __post_init__(self) -> None:
        for name in ("past_s", "future_s", "stride_s"):
            if not getattr(self, name) > 0:
                raise ValueError(f"WindowConfig.{name} must be > 0, got {getattr(self, name)}")
        for name in ("n_train", "n_eval"):
            if getattr(self, name) < 1:
                raise ValueError(f"WindowConfig.{name} must be >= 1, got {getattr(self, name)}")
        if self.label_mode not in ("window", "frame"):
            raise ValueError(f"WindowConfig.label_mode must be 'window' or 'frame', got {self.label_mode!r}")


@dataclass
class FrameSet:
    """Frames after augmentation and rasterisation."""

    episode: int  # index into the dataset's episodes
    frames: np.ndarray  # (n,) frame indices
    t: np.ndarray  # (n,) s
    speed: np.ndarray  # (n,) float32 m/s (network input, Sec. III-A)
    points: list[np.ndarray]  # n clouds (N_k, 3) float32, augmented vehicle frame
    label_points: list[np.ndarray]  # n (M_k, 3) float32 [x, y, cost], augmented
    cost: np.ndarray  # (n, H, W) float32 mean label cost
    mask: np.ndarray  # (n, H, W) bool, labelled cells
    transform: Transform2D


def _frameset(ep: Episode, ei: int, idx: np.ndarray, spans: list[tuple[float, float] | None],
              grid: BevGrid, tf: Transform2D) -> FrameSet:
    pts, labs, costs, masks = [], [], [], []
    for k, span in zip(idx, spans):
        pts.append(tf.apply(ep.points(int(k))))
        lab = tf.apply(ep.label_points(int(k), *(span or (None, None))))
        c, m = rasterise_labels(lab, grid)
        labs.append(lab), costs.append(c), masks.append(m)
    return FrameSet(ei, idx, ep.t[idx], ep.speed[idx], pts, labs, np.stack(costs), np.stack(masks), tf)


class WindowDataset:
    """Windows of each episode; a window never crosses an episode (sequence) end, nor a frame gap
    longer than 3 frame periods. One augmentation per window (shared by meta-train and meta-eval)."""

    def __init__(self, episodes: Sequence[Episode], cfg: WindowConfig = WindowConfig(),
                 grid: BevGrid = grid_preset("cpu"), augment: AugmentConfig | None = AugmentConfig()):
        self.episodes, self.cfg, self.grid, self.augment = list(episodes), cfg, grid, augment
        self.index: list[tuple[int, np.ndarray, np.ndarray, float]] = []
        for ei, ep in enumerate(self.episodes):
            dt = float(np.median(np.diff(ep.t))) if ep.n_frames > 1 else math.inf
            for t in np.arange(ep.t[0] + cfg.past_s, ep.t[-1] - cfg.future_s + 1e-9, cfg.stride_s):
                tr = self._pick(ep.t, t - cfg.past_s, t, cfg.n_train)
                ev = self._pick(ep.t, t, t + cfg.future_s, cfg.n_eval)
                span = ep.t[(ep.t >= t - cfg.past_s - dt) & (ep.t <= t + cfg.future_s + dt)]
                if tr is not None and ev is not None and np.max(np.diff(span), initial=0) <= 3 * dt:
                    self.index.append((ei, tr, ev, float(t)))

    @staticmethod
    def _pick(t: np.ndarray, t0: float, t1: float, n: int) -> np.ndarray | None:
        """``n`` frames in ``(t0, t1]`` nearest to evenly spaced targets ending at ``t1``."""
        inside = np.flatnonzero((t > t0 - 1e-9) & (t <= t1 + 1e-9))
        if len(inside) < n:
            return None
        targets = t0 + (np.arange(1, n + 1) / n) * (t1 - t0)
        pos = np.clip(np.searchsorted(t[inside], targets), 1, len(inside) - 1)
        near = np.where(np.abs(t[inside][pos - 1] - targets) <= np.abs(t[inside][pos] - targets), pos - 1, pos)
        return inside[near] if len(inside) > 1 else inside[[0] * n]

    def __len__(self) -> int:
        return len(self.index)

    def load(self, i: int, rng: np.random.Generator) -> tuple[FrameSet, FrameSet]:
        """Window ``i`` -> (meta-train, meta-eval), augmented with one transform drawn from ``rng``."""
        ei, tr, ev, t = self.index[i]
        ep, c = self.episodes[ei], self.cfg
        tf = sample_transform(rng, self.augment) if self.augment else IDENTITY
        win = c.label_mode == "window"
        s_tr = [(t - c.past_s, t)] * len(tr) if win else [None] * len(tr)
        s_ev = [(t, t + c.future_s)] * len(ev) if win else [None] * len(ev)
        return _frameset(ep, ei, tr, s_tr, self.grid, tf), _frameset(ep, ei, ev, s_ev, self.grid, tf)


class FrameDataset:
    """Plain frames for the non-meta baseline; labels from the span stored at write time."""

    def __init__(self, episodes: Sequence[Episode], grid: BevGrid = grid_preset("cpu"),
                 augment: AugmentConfig | None = AugmentConfig()):
        self.episodes, self.grid, self.augment = list(episodes), grid, augment
        self.index = [(ei, k) for ei, ep in enumerate(self.episodes) for k in range(ep.n_frames)]

    def __len__(self) -> int:
        return len(self.index)

    def load(self, i: int, rng: np.random.Generator) -> FrameSet:
        ei, k = self.index[i]
        tf = sample_transform(rng, self.augment) if self.augment else IDENTITY
        return _frameset(self.episodes[ei], ei, np.array([k]), [None], self.grid, tf)


def torch_dataset(ds: WindowDataset | FrameDataset, seed: int):
    """Thin ``torch.utils.data.Dataset`` over ``ds``; item ``i`` of epoch ``e`` (``set_epoch``) draws
    from ``np.random.default_rng([seed, e, i])``, so it is reproducible across workers. Clouds are
    ragged: use ``DataLoader(..., collate_fn=list)`` and stack ``cost``/``mask`` per item."""
    import torch

    def conv(fs: FrameSet) -> dict:
        return {"points": [torch.from_numpy(p) for p in fs.points], "cost": torch.from_numpy(fs.cost),
                "mask": torch.from_numpy(fs.mask), "speed": torch.from_numpy(np.asarray(fs.speed, np.float32))}

    class _Torch(torch.utils.data.Dataset):
        epoch = 0

        def set_epoch(self, e: int) -> None:
            self.epoch = int(e)

        def __len__(self) -> int:
            return len(ds)

        def __getitem__(self, i: int):
            out = ds.load(i, np.random.default_rng([seed, self.epoch, i]))
            return tuple(conv(o) for o in out) if isinstance(out, tuple) else conv(out)

    return _Torch()


def summarise(episodes: Sequence[Episode]) -> dict[str, dict[str, float]]:
    """Table I analogue: per terrain category, total length [s] and std of the cost c_t.
    Each IMU sample takes the class of the latest frame at or before it."""
    acc: dict[str, list[np.ndarray]] = {}
    for ep in episodes:
        k = np.clip(np.searchsorted(ep.t, ep.cost_t, "right") - 1, 0, ep.n_frames - 1)
        names = np.asarray(ep.class_names)[ep.terrain_class[k]]
        for name in np.unique(names):
            acc.setdefault(str(name), []).append(ep.cost[names == name])
    rate = {ep.path: 1.0 / float(np.median(np.diff(ep.cost_t))) for ep in episodes if len(ep.cost_t) > 1}
    r = float(np.median(list(rate.values()))) if rate else 1.0
    out = {}
    for name in list(EVAL_CATEGORIES) + sorted(set(acc) - set(EVAL_CATEGORIES)):
        c = np.concatenate(acc.get(name, [np.empty(0)]))
        out[name] = {"total_len_s": c.size / r, "cost_std": float(np.std(c)) if c.size else float("nan")}
    return out


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m traversability.dataset")
    sub = ap.add_subparsers(dest="cmd", required=True)
    sp = sub.add_parser("summary", help="Table I analogue: length and cost std per category")
    sp.add_argument("dir")
    a = ap.parse_args(argv)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # reported below instead
        ds = open_dataset(a.dir)
    for msg in ds.bad:
        print(f"skipped: {msg}", file=sys.stderr)
    s = summarise(ds.episodes)
    print(f"{len(ds.episodes)} episodes in {a.dir}")
    print(f"{'category':<16}{'Total Len (s)':>15}{'STDEV of Cost':>15}")
    for name, v in s.items():
        print(f"{name:<16}{v['total_len_s']:>15.1f}{v['cost_std']:>15.4f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

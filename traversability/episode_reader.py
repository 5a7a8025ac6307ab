"""Reading the on-disk episode format (docs/DATASET.md): :class:`Episode` (one validated file;
small arrays in memory, LiDAR read lazily), :func:`open_dataset` (every ``*.h5`` of a folder,
``*.tmp`` skipped, bad files reported, never raised) and :func:`split_episodes` (train / val /
test by episode, reproducible from a seed).
"""
from __future__ import annotations

import json
import os
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import h5py
import numpy as np

from .episode_format import FOOTPRINT_ROLES, FORMAT_NAME, FORMAT_VERSION, DatasetFormatError
from .labels import LabelPoints, frame_label_points


class Episode:
    """A validated episode; small arrays in memory, LiDAR read lazily (handle reopened per process)."""

    _REQUIRED = ("lidar/points", "lidar/offsets", "frames/t", "frames/pose", "frames/speed", "frames/velocity",
                 "frames/terrain_class", "frames/label_range", "imu", "cost/t", "cost/value",
                 "labels/xy", "labels/cost", "labels/t", "labels/speed")

    def __init__(self, path: str | os.PathLike):
        """Open and validate ``path``; raises :class:`DatasetFormatError` naming it if it is not a
        complete episode of this format."""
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
        """Read the small arrays (times [s], poses [m, rad], speeds [m/s], costs, labels) and check
        their shapes."""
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
        """Number of LiDAR frames."""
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
        """Pickled without the open file handle (it is reopened in the receiving process)."""
        return {**self.__dict__, "_f": None}

    def close(self) -> None:
        """Close the lazily opened LiDAR handle (reopened on the next :meth:`points`)."""
        if self._f is not None:
            self._f.close()
            self._f = None


@dataclass
class OpenedDataset:
    """What :func:`open_dataset` found in a folder."""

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

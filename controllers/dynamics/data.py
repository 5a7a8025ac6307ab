"""Planar 10 Hz (state, action) sequences for the dynamics models, from recorded driving episodes.

``sequences_from_episodes(episodes, dt, terrain_filter)`` turns episodes of the traversability
dataset (``traversability.dataset.Episode``, HDF5, docs/DATASET.md) that carry a control stream
(``control/t``, ``control/action``: the driver's normalised action, docs/INTERFACES.md, applied
from ``control_t[k]`` for one control period) into the sequences ``train_ensemble`` takes:

* ``states[k] = [x m, y m, yaw rad, v m/s]`` at ``t_k = control_t[k]``: x, y, yaw linearly
  interpolated in the high-rate ground-truth pose trajectory (``trajectory/t``, ``/pose``; yaw
  unwrapped first); ``v`` the forward speed, the central difference of the planar position over
  ``t_k +- dt / 2`` projected on the heading at ``t_k`` (what a speed sensor on the body reads;
  negative when reversing). The planar state is the one of controllers/dynamics/base.py.
* ``actions[k]``: the action recorded at ``t_k`` (applied over ``[t_k, t_k + dt)``).
* Sequences are split where consecutive control times are not ``dt`` apart (a gap), where the
  pose trajectory does not cover ``t_k +- dt / 2``, and (with ``terrain_filter``) where the
  terrain class leaves the filter; pieces shorter than ``min_steps`` are dropped.
* ``meta.terrain_class[k]``: id (into ``meta.class_names``) of the terrain under the vehicle at
  ``t_k``, from the nearest LiDAR frame's class, or ``-1`` when no frame lies within
  ``class_tolerance`` s (the collector's lead-in / lead-out).

This module reads files only through ``Episode`` plus the trajectory datasets of the same file
(h5py); it knows nothing of the simulator.
"""
from __future__ import annotations

from dataclasses import dataclass
import os
from typing import Iterable, Optional, Sequence

import h5py
import numpy as np

UNKNOWN_CLASS = -1


@dataclass
class SequenceMeta:
    """Where a sequence comes from and what it drove on (one entry per step)."""

    episode: str  # path of the episode file
    t: np.ndarray  # (T,) s, control times of the steps
    terrain_class: np.ndarray  # (T,) int16, index into class_names, -1 unknown
    class_names: tuple[str, ...]  # the episode's terrain class names

    def class_of(self, k: int) -> str:
        """Name of the terrain class at step ``k`` (``"unknown"`` for -1)."""
        c = int(self.terrain_class[k])
        return self.class_names[c] if c >= 0 else "unknown"


Sequence3 = tuple[np.ndarray, np.ndarray, SequenceMeta]


def _trajectory(ep) -> tuple[np.ndarray, np.ndarray]:
    """High-rate ``(S,)`` times and ``(S, 6)`` poses of ``ep`` (frame poses if none stored)."""
    with h5py.File(ep.path, "r") as f:
        if "trajectory/t" in f:
            return f["trajectory/t"][:], f["trajectory/pose"][:]
    return np.asarray(ep.t, np.float64), np.asarray(ep.pose, np.float64)


def planar_states(traj_t: np.ndarray, traj_pose: np.ndarray, t: np.ndarray, dt: float) -> np.ndarray:
    """``(n, 4)`` [x, y, yaw, v] at times ``t`` (all inside ``[traj_t[0] + dt/2, traj_t[-1] - dt/2]``)."""
    yaw_u = np.unwrap(traj_pose[:, 5])
    x, y = np.interp(t, traj_t, traj_pose[:, 0]), np.interp(t, traj_t, traj_pose[:, 1])
    yaw = np.interp(t, traj_t, yaw_u)
    h = 0.5 * dt
    vx = (np.interp(t + h, traj_t, traj_pose[:, 0]) - np.interp(t - h, traj_t, traj_pose[:, 0])) / dt
    vy = (np.interp(t + h, traj_t, traj_pose[:, 1]) - np.interp(t - h, traj_t, traj_pose[:, 1])) / dt
    v = vx * np.cos(yaw) + vy * np.sin(yaw)
    yaw = (yaw + np.pi) % (2 * np.pi) - np.pi
    return np.stack([x, y, yaw, v], axis=1)


def _runs(ok: np.ndarray) -> list[tuple[int, int]]:
    """Half-open index ranges of the True runs of ``ok``."""
    d = np.diff(np.concatenate([[0], ok.astype(np.int8), [0]]))
    return list(zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1)))


def sequences_from_episodes(episodes: Iterable, dt: float = 0.1,
                            terrain_filter: Optional[Sequence[str]] = None, min_steps: int = 10,
                            class_tolerance: float = 0.5) -> list[Sequence3]:
    """``[(states (T, 4) float64, actions (T, 2) float32, SequenceMeta), ...]`` from episodes
    with a control stream (episodes without one are skipped). ``dt`` s must be the recorded
    control period (checked, 1 % tolerance). ``terrain_filter``: class names to keep (steps on
    other or unknown classes are cut out). See the module docstring for the definitions."""
    if not (np.isfinite(dt) and dt > 0):
        raise ValueError(f"dt must be a finite number > 0 s, got {dt!r}")
    if min_steps < 2:
        raise ValueError(f"min_steps must be >= 2, got {min_steps!r}")
    out: list[Sequence3] = []
    for ep in episodes:
        ct = np.asarray(ep.control_t, np.float64)
        act = np.asarray(ep.control, np.float32)
        if ct.size < 2:
            continue
        if not (np.all(np.isfinite(ct)) and np.all(np.isfinite(act)) and np.all(np.abs(act) <= 1.0)):
            raise ValueError(f"{ep.path}: control stream has non-finite or out-of-range values")
        step = np.diff(ct)
        if abs(float(np.median(step)) - dt) > 0.01 * dt:
            raise ValueError(f"{ep.path}: control period {float(np.median(step))} s differs from dt = {dt} s")
        traj_t, traj_pose = _trajectory(ep)
        inside = (ct - 0.5 * dt >= traj_t[0] - 1e-9) & (ct + 0.5 * dt <= traj_t[-1] + 1e-9)
        names = tuple(ep.class_names)
        # terrain class: nearest frame within class_tolerance s
        j = np.clip(np.searchsorted(ep.t, ct), 1, len(ep.t) - 1) if len(ep.t) > 1 else np.zeros(ct.size, int)
        if len(ep.t) > 1:
            j = np.where(np.abs(ep.t[j - 1] - ct) <= np.abs(ep.t[j] - ct), j - 1, j)
        cls = np.where(np.abs(ep.t[j] - ct) <= class_tolerance, ep.terrain_class[j], UNKNOWN_CLASS).astype(np.int16)
        keep = inside.copy()
        if terrain_filter is not None:
            ids = [names.index(c) for c in terrain_filter if c in names]
            keep &= np.isin(cls, ids)
        # a gap (step != dt) ends a sequence: step k -> k+1 is usable only if ct[k+1] - ct[k] ~ dt
        link = np.abs(step - dt) <= 0.01 * dt
        for a, b in _runs(keep):
            cuts = [a] + [k + 1 for k in range(a, b - 1) if not link[k]] + [b]
            for s0, s1 in zip(cuts[:-1], cuts[1:]):
                if s1 - s0 < min_steps:
                    continue
                st = planar_states(traj_t, traj_pose, ct[s0:s1], dt)
                if not np.all(np.isfinite(st)):
                    raise ValueError(f"{ep.path}: non-finite poses between t = {ct[s0]} and {ct[s1 - 1]} s")
                out.append((st, act[s0:s1].copy(), SequenceMeta(str(ep.path), ct[s0:s1].copy(), cls[s0:s1].copy(),
                                                                names)))
    return out


def load_episode_sequences(directory: str | os.PathLike, holdout: float, dt: float = 0.1):
    """(train, held-out) ``[(states, actions, SequenceMeta)]`` from the episodes of ``directory``;
    the last ``holdout`` fraction of the episodes by file name is held out (split by episode)."""
    import warnings

    from traversability.dataset import open_dataset

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ds = open_dataset(directory)
    eps = [e for e in ds.episodes if len(e.control_t) > 1]
    if len(eps) < 2:
        raise ValueError(f"{directory}: need >= 2 episodes with a control stream, found {len(eps)} "
                         f"({len(ds.episodes)} episodes, {len(ds.bad)} unreadable)")
    n_val = min(max(1, round(holdout * len(eps))), len(eps) - 1)
    return sequences_from_episodes(eps[:-n_val], dt), sequences_from_episodes(eps[-n_val:], dt)

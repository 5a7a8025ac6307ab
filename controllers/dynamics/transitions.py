"""Model inputs and targets of the ensemble from 10 Hz planar sequences.

A sequence is ``(states (T, 4), actions (T, 2))``: ``states = [x m, y m, yaw rad, v m/s]`` in any
fixed world frame, ``actions[t]`` (normalised, docs/INTERFACES.md) applied at ``states[t]``.
Step ``t`` of a sequence becomes the feature row ``[v m/s, omega rad/s, a0, a1]``
(:func:`step_features`); the ensemble's input is the last ``H`` rows, its target the body-frame
increment to the next state (:func:`body_increment`). Used by the trainer and the evaluation.
"""
from __future__ import annotations

from typing import Sequence

import numpy as np
import torch

from controllers.dynamics.base import wrap_angle


def check_sequences(sequences: Sequence[tuple[np.ndarray, np.ndarray]], H: int) -> None:
    """Raise ``ValueError`` unless there are >= 2 finite sequences of ``(T, 4)`` states and
    ``(T, 2)`` actions, each at least ``H + 2`` steps long (``H`` the ensemble's history)."""
    if len(sequences) < 2:
        raise ValueError("sequences: need at least 2 sequences (train / held-out split is by sequence)")
    for i, (s, a) in enumerate(sequences):
        s, a = np.asarray(s), np.asarray(a)
        if s.ndim != 2 or s.shape[1] != 4 or a.shape != (s.shape[0], 2):
            raise ValueError(f"sequences[{i}]: expected states (T, 4) and actions (T, 2), got {s.shape}, {a.shape}")
        if not (np.isfinite(s).all() and np.isfinite(a).all()):
            raise ValueError(f"sequences[{i}] contains non-finite values")
        if s.shape[0] < H + 2:
            raise ValueError(f"sequences[{i}] is shorter than history + 2 = {H + 2} steps")


def step_features(s: torch.Tensor, a: torch.Tensor, dt: float) -> torch.Tensor:
    """(T, 4) feature rows [v_j m/s, omega_j rad/s, a_j0, a_j1] of states ``s`` (T, 4) and actions
    ``a`` (T, 2), ``dt`` s apart; omega_0 = omega_1 (no earlier yaw)."""
    om = wrap_angle(s[1:, 2] - s[:-1, 2]) / dt
    om = torch.cat((om[:1], om))
    return torch.stack((s[:, 3], om, a[:, 0], a[:, 1]), dim=1)


def body_increment(s0: torch.Tensor, s1: torch.Tensor) -> torch.Tensor:
    """(..., 4) increment from ``s0`` to ``s1`` (..., 4) in the body frame of ``s0``:
    [forward m, left m, yaw rad (wrapped), speed m/s]."""
    dx, dy = s1[..., 0] - s0[..., 0], s1[..., 1] - s0[..., 1]
    c, sn = torch.cos(s0[..., 2]), torch.sin(s0[..., 2])
    return torch.stack((c * dx + sn * dy, -sn * dx + c * dy, wrap_angle(s1[..., 2] - s0[..., 2]),
                        s1[..., 3] - s0[..., 3]), dim=-1)


def make_transitions(sequences, H: int, dt: float) -> tuple[torch.Tensor, torch.Tensor]:
    """Inputs (N, 4H) and body-frame targets (N, 4) for every t in [H, T-2] of every sequence."""
    xs, ys = [], []
    for s, a in sequences:
        s = torch.as_tensor(np.asarray(s), dtype=torch.float64)
        a = torch.as_tensor(np.asarray(a), dtype=torch.float64)
        f = step_features(s, a, dt)
        T = s.shape[0]
        idx = torch.arange(H, T - 1)
        win = torch.stack([f[idx - H + 1 + k] for k in range(H)], dim=1)  # (N, H, 4)
        xs.append(win.reshape(len(idx), -1))
        ys.append(body_increment(s[idx], s[idx + 1]))
    return torch.cat(xs).float(), torch.cat(ys).float()

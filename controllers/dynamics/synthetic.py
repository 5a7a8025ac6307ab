"""Synthetic 10 Hz driving sequences (numpy, seeded generator): a public test helper for fitting
and checking a dynamics model without the simulator's episodes (the package's tests use it).

The "true" vehicle is a kinematic bicycle plus effects that the kinematic model lacks:
speed-dependent understeer ``yaw_rate = v tan(delta) / (L (1 + k_us v^2))``, a lateral drift
(body-frame sideslip ``v_y = -slip_gain * v * yaw_rate``), a slower speed response with
quadratic drag, and Gaussian process noise.  Actions are a smooth random walk in [-1, 1]^2.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class SyntheticVehicle:
    wheelbase: float = 2.9  # m
    delta_max: float = 0.6  # rad
    v_max: float = 15.0  # m/s
    dt: float = 0.1  # s
    understeer: float = 0.006  # s^2/m^2, k_us
    slip_gain: float = 0.02  # s, lateral drift per unit v * yaw_rate
    speed_time_constant: float = 1.2  # s
    drag: float = 0.004  # 1/m, dv/dt -= drag * v^2
    accel_max: float = 3.0  # m/s^2
    brake_max: float = 6.0  # m/s^2
    pos_noise: float = 0.01  # m per step, std
    yaw_noise: float = 0.002  # rad per step, std
    speed_noise: float = 0.02  # m/s per step, std

    def __post_init__(self) -> None:
        for name, val in self.__dict__.items():
            if not (np.isfinite(val) and val >= 0):
                raise ValueError(f"SyntheticVehicle.{name} must be finite and >= 0, got {val!r}")


def synthetic_sequences(n_seq: int, length: int, rng: np.random.Generator,
                        vehicle: SyntheticVehicle = SyntheticVehicle()) -> list[tuple[np.ndarray, np.ndarray]]:
    """``n_seq`` sequences of (states (length, 4) [x, y, yaw, v], actions (length, 2))."""
    if n_seq < 1 or length < 2:
        raise ValueError("n_seq must be >= 1 and length >= 2")
    c = vehicle
    out = []
    for _ in range(n_seq):
        s = np.zeros((length, 4))
        a = np.zeros((length, 2))
        s[0, 3] = rng.uniform(0.0, 0.8 * c.v_max)
        a_cur = np.array([rng.uniform(-0.5, 0.5), rng.uniform(-0.6, 0.6)])
        for t in range(length):
            a_cur = np.clip(0.97 * a_cur + rng.normal(0.0, [0.12, 0.08]), -1.0, 1.0)
            a[t] = a_cur
            if t == length - 1:
                break
            x, y, yaw, v = s[t]
            v_t = (a_cur[1] + 1.0) / 2.0 * c.v_max
            vdot = np.clip((v_t - v) / c.speed_time_constant, -c.brake_max, c.accel_max) - c.drag * v * v
            v_n = max(v + vdot * c.dt + rng.normal(0.0, c.speed_noise), 0.0)
            v_m = 0.5 * (v + v_n)
            r = v_m * np.tan(a_cur[0] * c.delta_max) / (c.wheelbase * (1.0 + c.understeer * v_m * v_m))
            vy = -c.slip_gain * v_m * r
            h = yaw + 0.5 * r * c.dt
            dx = (v_m * np.cos(h) - vy * np.sin(h)) * c.dt + rng.normal(0.0, c.pos_noise)
            dy = (v_m * np.sin(h) + vy * np.cos(h)) * c.dt + rng.normal(0.0, c.pos_noise)
            s[t + 1] = (x + dx, y + dy, yaw + r * c.dt + rng.normal(0.0, c.yaw_noise), v_n)
        out.append((s.astype(np.float32), a.astype(np.float32)))
    return out

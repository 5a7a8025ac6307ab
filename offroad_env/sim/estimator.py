"""Planar state estimator: an EKF (filterpy) fusing IMU yaw rate, wheel odometry and GNSS.

State ``x = [px, py, yaw, v, r]`` (m, m, rad, m/s, rad/s) of a reference point ``lever_arm`` m
ahead of the rear axle (a kinematic vehicle slides sideways there at ``r · lever_arm``). Process
model: constant speed and yaw rate over ``dt``:
``px += (v cos(yaw) - r l sin(yaw)) dt``, ``py += (v sin(yaw) + r l cos(yaw)) dt``,
``yaw += r dt``, with white acceleration / yaw-acceleration noise. Measurements: GNSS ``[px, py]``, odometry ``v``,
gyro ``r`` (the yaw rate, from the IMU's body rates and the attitude: :func:`yaw_rate`), and GNSS
velocity ``[vx, vy]`` (Doppler), which keeps speed and heading right when the wheels slip.
"""

from __future__ import annotations

import numpy as np
from filterpy.kalman import ExtendedKalmanFilter


def _wrap(a: float) -> float:
    return float((a + np.pi) % (2 * np.pi) - np.pi)


def yaw_rate(body_rates: np.ndarray, roll: np.ndarray, pitch: np.ndarray) -> np.ndarray:
    """World-frame yaw rate [rad/s] from body angular rates ``(..., 3)`` ``[p, q, r]`` [rad/s] and
    the attitude [rad] (Z-Y-X Euler angles, pybullet's): ``(q sin(roll) + r cos(roll)) / cos(pitch)``.

    The body z rate alone is the yaw rate only on level ground: over a bump at speed the chassis
    pitches and rolls at 1-2 rad/s, and at 10 degrees of roll the pitch rate leaks a sixth of
    itself into body z."""
    w = np.asarray(body_rates, dtype=float)
    roll, pitch = np.asarray(roll, dtype=float), np.asarray(pitch, dtype=float)
    return (w[..., 1] * np.sin(roll) + w[..., 2] * np.cos(roll)) / np.cos(pitch)


class PlanarEkf:
    """EKF over ``[px, py, yaw, v, r]``; call :meth:`predict` then any of the ``update_*``."""

    def __init__(self, accel_noise: float = 4.0, yaw_accel_noise: float = 1.0,
                 gnss_noise: float = 0.3, speed_noise: float = 0.05, gyro_noise: float = 0.01, lever_arm: float = 1.45) -> None:
        self.lever_arm = lever_arm  # m, reference point ahead of the rear axle
        self.max_accel = 6.0  # m/s^2, clip of the forward-acceleration input
        self.gate = 25.0  # squared Mahalanobis distance above which a measurement is rejected (5 sigma)
        self.max_rejections = 5  # consecutive rejections of one sensor after which it is trusted
        self.rejected = 0  # measurements rejected by the gate
        self._streak: dict[str, int] = {}
        self.q_acc, self.q_yaw = accel_noise, yaw_accel_noise  # m/s^2, rad/s^2 (white noise std)
        self.r_gnss = np.eye(2) * gnss_noise**2
        self.r_speed = np.array([[speed_noise**2]])
        self.r_gyro = np.array([[gyro_noise**2]])
        self.ekf = ExtendedKalmanFilter(dim_x=5, dim_z=2)
        self.reset(np.zeros(5))

    def reset(self, state: np.ndarray, position_std: float = 0.5, yaw_std: float = 0.05) -> None:
        self.ekf.x = np.asarray(state, dtype=float).reshape(5, 1).copy()
        self.ekf.P = np.diag([position_std**2, position_std**2, yaw_std**2, 0.25, 0.05])

    @property
    def state(self) -> np.ndarray:
        """Current estimate ``[px, py, yaw, v, r]``."""
        return self.ekf.x.ravel().copy()

    def predict(self, dt: float, accel: float | None = None) -> None:
        """Propagate by ``dt`` s; ``accel`` [m/s^2], the IMU's gravity-compensated forward
        acceleration, drives the speed when given (then ``accel_noise`` is its uncertainty)."""
        x = self.ekf.x.ravel()
        yaw, v, r, lv = x[2], x[3], x[4], self.lever_arm
        c, s = np.cos(yaw), np.sin(yaw)
        F = np.eye(5)
        F[0, 2], F[0, 3], F[0, 4] = (-v * s - r * lv * c) * dt, c * dt, -lv * s * dt
        F[1, 2], F[1, 3], F[1, 4] = (v * c - r * lv * s) * dt, s * dt, lv * c * dt
        F[2, 4] = dt
        # impacts put spikes of several g on the forward axis for a few ms: a vehicle cannot
        # change speed that fast, so the input is clipped to +-max_accel
        dv = 0.0 if accel is None else min(max(float(accel), -self.max_accel), self.max_accel) * dt
        x_new = x + np.array([(v * c - r * lv * s) * dt, (v * s + r * lv * c) * dt, r * dt, dv, 0.0])
        x_new[2] = _wrap(x_new[2])
        g = np.zeros((5, 2))
        g[0, 0], g[1, 0], g[3, 0] = 0.5 * c * dt**2, 0.5 * s * dt**2, dt
        g[2, 1], g[4, 1] = 0.5 * dt**2, dt
        Q = g @ np.diag([self.q_acc**2, self.q_yaw**2]) @ g.T
        self.ekf.x = x_new.reshape(5, 1)
        self.ekf.P = F @ self.ekf.P @ F.T + Q

    def propagate_imu(self, imu: np.ndarray, poses: np.ndarray, dt: float, attitude: bool = True) -> None:
        """One control period's IMU: :meth:`predict` by ``dt`` s per row of ``imu`` ``(n, 7)``
        ``[t, fx, fy, fz, wx, wy, wz]`` with its forward acceleration (gravity's share along body x
        removed by the pitch), then one gyro update with the period's mean :func:`yaw_rate`. The
        attitude comes from ``poses`` ``(n, 7)`` ``[t, x, y, z, roll, pitch, yaw]``, as an AHRS would
        give it. ``attitude=False`` takes the body z rate for the yaw rate instead (a baseline)."""
        for row, pose in zip(imu, poses):
            self.predict(dt, accel=float(row[1]) + 9.81 * np.sin(pose[5]))
        if len(imu):
            rates = yaw_rate(imu[:, 4:7], poses[:, 4], poses[:, 5]) if attitude else imu[:, 6]
            self.update_gyro(float(np.mean(rates)))

    def _update(self, z: np.ndarray, H: np.ndarray, R: np.ndarray, sensor: str) -> bool:
        """Measurement update with innovation gating: a measurement whose squared Mahalanobis
        distance exceeds ``gate`` (a wheel spinning in the air, a GNSS jump) is rejected and
        counted in ``rejected``, unless the same GNSS or gyro measurement was rejected
        ``max_rejections`` times in a row (then the filter, not the sensor, is wrong, and it is
        taken; wheel odometry is never forced: wheels can spin for seconds). Returns whether used."""
        z = np.asarray(z, dtype=float).reshape(-1, 1)
        if not np.all(np.isfinite(z)):
            raise ValueError(f"PlanarEkf: non-finite measurement {z.ravel()!r}")
        y = z - H @ self.ekf.x
        S = H @ self.ekf.P @ H.T + R
        streak = self._streak.get(sensor, 0)
        trusted_again = streak >= self.max_rejections and sensor != "speed"  # wheels slip for long
        if float((y.T @ np.linalg.solve(S, y)).item()) > self.gate and not trusted_again:
            self.rejected += 1
            self._streak[sensor] = streak + 1
            return False
        self._streak[sensor] = 0
        self.ekf.update(z, lambda _x: H, lambda x: H @ x, R=R)
        self.ekf.x[2, 0] = _wrap(self.ekf.x[2, 0])
        return True

    def update_gnss(self, xy: np.ndarray) -> bool:
        H = np.zeros((2, 5))
        H[0, 0] = H[1, 1] = 1.0
        return self._update(np.asarray(xy), H, self.r_gnss, "gnss")

    def update_gnss_velocity(self, vxy: np.ndarray, noise: float = 0.1) -> bool:
        """GNSS (Doppler) velocity over ground ``[vx, vy]`` m/s in the world frame:
        ``h(x) = [v cos ψ - r l sin ψ, v sin ψ + r l cos ψ]`` (observes speed and heading)."""
        x = self.ekf.x.ravel()
        yaw, v, r, lv = x[2], x[3], x[4], self.lever_arm
        c, s = np.cos(yaw), np.sin(yaw)
        H = np.zeros((2, 5))
        H[0, 2], H[0, 3], H[0, 4] = -v * s - r * lv * c, c, -lv * s
        H[1, 2], H[1, 3], H[1, 4] = v * c - r * lv * s, s, lv * c
        h = np.array([[v * c - r * lv * s], [v * s + r * lv * c]])
        z = np.asarray(vxy, dtype=float).reshape(2, 1)
        # linearised about x: z - h(x) = H (x_true - x), fed as a linear update around x
        return self._update(z - h + H @ self.ekf.x, H, np.eye(2) * noise**2, "gnss_velocity")

    def update_speed(self, v: float) -> bool:
        H = np.zeros((1, 5))
        H[0, 3] = 1.0
        return self._update(np.array([v]), H, self.r_speed, "speed")

    def update_gyro(self, r: float) -> bool:
        """The yaw rate ``r`` [rad/s] (:func:`yaw_rate` of the IMU's body rates, not the body z rate)."""
        H = np.zeros((1, 5))
        H[0, 4] = 1.0
        return self._update(np.array([r]), H, self.r_gyro, "gyro")

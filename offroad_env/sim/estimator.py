"""Planar state estimator: an EKF (filterpy) that integrates the IMU and corrects with GNSS and
wheel odometry.

State ``x = [px, py, yaw, vx, vy, b]`` (m, m, rad, m/s, m/s, rad/s): the position, heading and
world-frame horizontal velocity of the IMU's point on the chassis (the GNSS antenna's too) and the
gyro's yaw-rate bias. Process model, one
IMU sample of ``dt`` s (a planar strapdown mechanisation; the attitude's roll and pitch come from
an AHRS):

* ``yaw += (r - b) dt`` with ``r`` the yaw rate of the body rates and the attitude (:func:`yaw_rate`);
* ``v += Rz(yaw) a dt`` with ``a`` the IMU's specific force levelled by roll and pitch, gravity
  removed, its horizontal part in the heading frame;
* ``p += v dt + Rz(yaw) a dt^2 / 2``;

* ``b`` a slow random walk;

with white noise of spectral densities ``gyro_noise`` (heading), ``accel_noise`` (velocity) and
``bias_drift`` (bias), so the filter's confidence does not depend on the IMU rate. Measurements:
GNSS position ``[px, py]``, GNSS (Doppler) velocity ``[vx, vy]``, wheel odometry (the forward speed
``vx cos(yaw) + vy sin(yaw)``; it corrects the velocity only) and a pseudo-measurement that the rear
axle does not slide sideways (:meth:`PlanarEkf.update_lateral`), gated at 3 sigma. Nothing else
assumes the velocity points along the heading: a car sliding over bumps keeps its heading from the
gyro, its velocity from the GNSS. (The filter before this one was kinematic, the velocity along the
heading: at 8-10 m/s over bumps its heading followed the slide, 10-12 degrees off.)
"""

from __future__ import annotations

import numpy as np
from filterpy.kalman import ExtendedKalmanFilter

from .track import wrap_angle

GRAVITY = 9.81  # m/s^2


def yaw_rate(body_rates: np.ndarray, roll: np.ndarray, pitch: np.ndarray) -> np.ndarray:
    """World-frame yaw rate [rad/s] from body angular rates ``(..., 3)`` ``[p, q, r]`` [rad/s] and
    the attitude [rad] (Z-Y-X Euler angles, pybullet's): ``(q sin(roll) + r cos(roll)) / cos(pitch)``.

    The body z rate alone is the yaw rate only on level ground: over a bump at speed the chassis
    pitches and rolls at 1-2 rad/s, and at 10 degrees of roll the pitch rate leaks a sixth of
    itself into body z."""
    w = np.asarray(body_rates, dtype=float)
    roll, pitch = np.asarray(roll, dtype=float), np.asarray(pitch, dtype=float)
    return (w[..., 1] * np.sin(roll) + w[..., 2] * np.cos(roll)) / np.cos(pitch)


def level_acceleration(specific_force: np.ndarray, roll: np.ndarray, pitch: np.ndarray) -> np.ndarray:
    """Horizontal acceleration ``(..., 2)`` [m/s^2] in the heading frame (x forward, y left) from
    the IMU's specific force ``(..., 3)`` [m/s^2] in the body frame and the attitude [rad]:
    ``(Ry(pitch) Rx(roll) f)_xy`` (gravity has no horizontal part)."""
    f = np.asarray(specific_force, dtype=float)
    cr, sr = np.cos(roll), np.sin(roll)
    cp, sp = np.cos(pitch), np.sin(pitch)
    fy_r = cr * f[..., 1] - sr * f[..., 2]  # Rx(roll) f
    fz_r = sr * f[..., 1] + cr * f[..., 2]
    return np.stack([cp * f[..., 0] + sp * fz_r, fy_r], axis=-1)  # Ry(pitch) (...)


class PlanarEkf:
    """EKF over ``[px, py, yaw, vx, vy, b]``: :meth:`propagate_imu` (or :meth:`predict`) then any
    of the ``update_*``; :attr:`state` reads ``[px, py, yaw, forward speed, yaw rate]``."""

    def __init__(self, accel_noise: float = 0.1, gyro_noise: float = 0.005, gnss_noise: float = 0.3,
                 speed_noise: float = 0.05, gyro_bias: float = 0.003, bias_drift: float = 1e-4,
                 lateral_noise: float | None = 0.5, lever_arm: float = 1.45) -> None:
        # accel_noise [m/s^2/sqrt(Hz)], gyro_noise [rad/s/sqrt(Hz)], bias_drift [rad/s/sqrt(s)]:
        # white-noise densities of the velocity, heading and bias processes (IMU noise, levelling
        # and timing error); gyro_bias [rad/s] the initial bias's std; lateral_noise [m/s] the
        # no-slide pseudo-measurement's std (None: not used); lever_arm [m] the IMU ahead of the rear axle
        self.gate = 25.0  # squared Mahalanobis distance above which a measurement is rejected (5 sigma)
        self.lateral_gate = 9.0  # the same for the no-slide pseudo-measurement (3 sigma: a slide is no outlier)
        self.max_rejections = 5  # consecutive rejections of one sensor after which it is trusted
        self.rejected = 0  # measurements rejected by the gate
        self._streak: dict[str, int] = {}
        for name, value in (("accel_noise", accel_noise), ("gyro_noise", gyro_noise), ("gnss_noise", gnss_noise),
                            ("speed_noise", speed_noise), ("gyro_bias", gyro_bias), ("bias_drift", bias_drift),
                            ("lateral_noise", 1.0 if lateral_noise is None else lateral_noise)):
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"PlanarEkf: {name} must be finite and > 0, got {value!r}")
        self.q_acc, self.q_gyro, self.q_bias, self.bias_std = accel_noise, gyro_noise, bias_drift, gyro_bias
        self.lateral_noise, self.lever_arm = lateral_noise, lever_arm
        self.r_gnss = np.eye(2) * gnss_noise**2
        self.r_speed = np.array([[speed_noise**2]])
        self.ekf = ExtendedKalmanFilter(dim_x=6, dim_z=2)
        self._yaw_rate = 0.0
        self._q_cache: dict[float, np.ndarray] = {}
        self.reset(np.zeros(5))

    def reset(self, state: np.ndarray, position_std: float = 0.5, yaw_std: float = 0.05,
              speed_std: float = 0.5) -> None:
        """Start from ``state`` ``[px, py, yaw, forward speed, yaw rate]`` (the velocity along the heading)."""
        px, py, yaw, v, r = np.asarray(state, dtype=float).ravel()
        self.ekf.x = np.array([[px], [py], [yaw], [v * np.cos(yaw)], [v * np.sin(yaw)], [0.0]])
        self.ekf.P = np.diag([position_std**2, position_std**2, yaw_std**2, speed_std**2, speed_std**2,
                              self.bias_std**2])
        self._yaw_rate = float(r)

    @property
    def state(self) -> np.ndarray:
        """Current estimate ``[px, py, yaw, forward speed, yaw rate]`` (m, m, rad, m/s, rad/s; the
        speed is the velocity's component along the heading, the yaw rate the last period's mean)."""
        px, py, yaw, vx, vy, _ = self.ekf.x.ravel()
        return np.array([px, py, yaw, vx * np.cos(yaw) + vy * np.sin(yaw), self._yaw_rate])

    @property
    def velocity(self) -> np.ndarray:
        """World-frame horizontal velocity ``[vx, vy]`` [m/s]."""
        return self.ekf.x.ravel()[3:5].copy()

    def predict(self, dt: float, yaw_rate: float = 0.0, accel: np.ndarray | None = None) -> None:
        """Propagate by ``dt`` s with the yaw rate [rad/s] and the levelled horizontal acceleration
        ``[forward, left]`` [m/s^2] (:func:`level_acceleration`; None: zero) held over it."""
        x = self.ekf.x.ravel()
        a = np.zeros(2) if accel is None else np.asarray(accel, dtype=float)
        c, s = np.cos(x[2]), np.sin(x[2])
        aw = np.array([c * a[0] - s * a[1], s * a[0] + c * a[1]])  # world frame
        x_new = x + np.array([x[3] * dt + 0.5 * aw[0] * dt**2, x[4] * dt + 0.5 * aw[1] * dt**2,
                              (yaw_rate - x[5]) * dt, aw[0] * dt, aw[1] * dt, 0.0])
        x_new[2] = float(wrap_angle(x_new[2]))
        F = np.eye(6)
        F[0, 3] = F[1, 4] = dt
        F[2, 5] = -dt
        F[0, 2], F[1, 2] = -0.5 * aw[1] * dt**2, 0.5 * aw[0] * dt**2  # d(Rz a)/d yaw = [-aw_y, aw_x]
        F[3, 2], F[4, 2] = -aw[1] * dt, aw[0] * dt
        self.ekf.x = x_new.reshape(6, 1)
        self.ekf.P = F @ self.ekf.P @ F.T + self._process_noise(dt)

    def _process_noise(self, dt: float) -> np.ndarray:
        """``Q`` of one prediction of ``dt`` s (built once per ``dt``: the env predicts ten times a step)."""
        Q = self._q_cache.get(dt)
        if Q is None:
            qa = self.q_acc**2
            Q = np.zeros((6, 6))
            Q[2, 2] = self.q_gyro**2 * dt
            Q[5, 5] = self.q_bias**2 * dt
            for p, v in ((0, 3), (1, 4)):  # continuous white acceleration on each axis
                Q[p, p], Q[p, v], Q[v, p], Q[v, v] = qa * dt**3 / 3, qa * dt**2 / 2, qa * dt**2 / 2, qa * dt
            self._q_cache[dt] = Q
        return Q

    def propagate_imu(self, imu: np.ndarray, poses: np.ndarray, dt: float, attitude: bool = True) -> None:
        """One control period's IMU: :meth:`predict` by ``dt`` s per row of ``imu`` ``(n, 7)``
        ``[t, fx, fy, fz, wx, wy, wz]``, with its :func:`yaw_rate` and :func:`level_acceleration`.
        The attitude comes from ``poses`` ``(n, 7)`` ``[t, x, y, z, roll, pitch, yaw]``, as an AHRS
        would give it. ``attitude=False`` takes the body z rate for the yaw rate and the body x-y
        specific force for the acceleration instead (a baseline)."""
        imu, poses = np.asarray(imu, dtype=float), np.asarray(poses, dtype=float)
        if len(imu) == 0:
            return
        if not np.all(np.isfinite(imu)):
            raise ValueError("PlanarEkf.propagate_imu: non-finite IMU sample")
        if attitude:
            rates = yaw_rate(imu[:, 4:7], poses[:, 4], poses[:, 5])
            accels = level_acceleration(imu[:, 1:4], poses[:, 4], poses[:, 5])
        else:
            rates, accels = imu[:, 6], imu[:, 1:3]
        for r, a in zip(rates, accels):
            self.predict(dt, float(r), a)
        self._yaw_rate = float(np.mean(rates))

    def _update(self, z: np.ndarray, H: np.ndarray, R: np.ndarray, sensor: str, gate: float | None = None) -> bool:
        """Measurement update with innovation gating: a measurement whose squared Mahalanobis
        distance exceeds ``gate`` (a wheel spinning in the air, a GNSS jump) is rejected and
        counted in ``rejected``, unless the same GNSS measurement was rejected ``max_rejections``
        times in a row (then the filter, not the sensor, is wrong, and it is taken; wheel odometry
        is never forced: wheels can spin for seconds). Returns whether used."""
        z = np.asarray(z, dtype=float).reshape(-1, 1)
        if not np.all(np.isfinite(z)):
            raise ValueError(f"PlanarEkf: non-finite {sensor} measurement {z.ravel()!r}")
        y = z - H @ self.ekf.x
        S = H @ self.ekf.P @ H.T + R
        streak = self._streak.get(sensor, 0)
        trusted_again = streak >= self.max_rejections and sensor not in ("speed", "lateral")  # slips last
        if float((y.T @ np.linalg.solve(S, y)).item()) > (self.gate if gate is None else gate) and not trusted_again:
            self.rejected += 1
            self._streak[sensor] = streak + 1
            return False
        self._streak[sensor] = 0
        self.ekf.update(z, lambda _x: H, lambda x: H @ x, R=R)
        self.ekf.x[2, 0] = float(wrap_angle(self.ekf.x[2, 0]))
        return True

    def correct(self, wheel_speed: float, gnss: np.ndarray, gnss_velocity: np.ndarray | None,
                velocity_noise: float = 0.1, no_slide: bool = True) -> None:
        """One control period's corrections in OffRoad-v0's order: wheel odometry, the no-slide
        pseudo-measurement (``no_slide``), GNSS position, GNSS velocity (None: skipped)."""
        self.update_speed(wheel_speed)
        if no_slide:
            self.update_lateral()
        self.update_gnss(gnss)
        if gnss_velocity is not None:
            self.update_gnss_velocity(gnss_velocity, noise=velocity_noise)

    def update_gnss(self, xy: np.ndarray) -> bool:
        """GNSS position ``[x, y]`` [m]."""
        H = np.zeros((2, 6))
        H[0, 0] = H[1, 1] = 1.0
        return self._update(np.asarray(xy), H, self.r_gnss, "gnss")

    def update_gnss_velocity(self, vxy: np.ndarray, noise: float = 0.1) -> bool:
        """GNSS (Doppler) velocity over ground ``[vx, vy]`` [m/s] in the world frame, noise std [m/s]."""
        H = np.zeros((2, 6))
        H[0, 3] = H[1, 4] = 1.0
        return self._update(np.asarray(vxy), H, np.eye(2) * noise**2, "gnss_velocity")

    def update_speed(self, v: float) -> bool:
        """Wheel odometry [m/s], the velocity's component along the estimated heading
        ``vx cos(yaw) + vy sin(yaw)``. It corrects the velocity, not the heading: the forward speed
        changes with the heading only by ``1 - cos`` of the drift angle, so a wheel-speed bias of
        0.3 % (the wheels' slip) would turn the heading by 4 degrees towards the velocity."""
        x = self.ekf.x.ravel()
        c, s = np.cos(x[2]), np.sin(x[2])
        H = np.array([[0.0, 0.0, 0.0, c, s, 0.0]])
        return self._update(np.array([float(v)]), H, self.r_speed, "speed")

    def update_lateral(self) -> bool:
        """The rear axle does not slide sideways (a pseudo-measurement, ``lateral_noise`` m/s; off
        when None): the body lateral velocity at the IMU is ``r * lever_arm``, ``h(x) = -vx sin(yaw)
        + vy cos(yaw)``. It gives the heading when the car does not slide (the gyro's bias would
        turn it by up to 0.2 rad a minute); a slide beyond ``lateral_gate`` (3 sigma, 1.5 m/s) is
        rejected and never forced, so a slide turns the estimated heading by a few degrees at most."""
        if self.lateral_noise is None:
            return False
        x = self.ekf.x.ravel()
        c, s = np.cos(x[2]), np.sin(x[2])
        H = np.array([[0.0, 0.0, -x[3] * c - x[4] * s, -s, c, 0.0]])
        h = -x[3] * s + x[4] * c
        z = (self._yaw_rate - x[5]) * self.lever_arm
        return self._update(np.array([z - h]) + H @ self.ekf.x, H, np.array([[self.lateral_noise**2]]), "lateral",
                            self.lateral_gate)

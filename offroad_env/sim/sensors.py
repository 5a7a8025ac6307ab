"""Simulated sensors: LiDAR (ray casting), IMU (specific force and rate), GNSS and odometry.

All noise is drawn from the ``np.random.Generator`` passed at each call, so one seed
reproduces every reading.
"""

from __future__ import annotations

import math

import numpy as np
import pybullet as pb

from .config import GnssConfig, ImuConfig, LidarConfig, OdometryConfig
from .ground_rays import HeightfieldRays

MAX_RAYS_PER_CALL = 16383  # rayTestBatch returns nothing for 16,384 rays passed as numpy
GRAVITY = np.array([0.0, 0.0, -9.81])  # m/s^2, world frame


def rotation_matrix(quat: tuple[float, ...]) -> np.ndarray:
    """3x3 body-to-world rotation matrix of a pybullet quaternion (x, y, z, w)."""
    return np.asarray(pb.getMatrixFromQuaternion(quat)).reshape(3, 3)


class Lidar:
    """A multi-beam LiDAR: ``beams`` elevations × ``azimuth_steps`` azimuths, one sweep per call.

    Returns an ``(N, 3) float32`` cloud in the vehicle frame (rays that hit nothing, and dropped
    returns, are left out), ranges with Gaussian noise of ``range_noise`` m.
    """

    def __init__(self, client: int, cfg: LidarConfig, ray_mask: int = -1, num_threads: int = 0,
                 ground: "HeightfieldRays | None" = None, sweep_client: int | None = None) -> None:
        """``ground`` (with ``sweep_client``, a Bullet world of everything but the ground): the
        sweep's rays meet the ground in numpy and everything else in ``sweep_client``; the
        nearer hit counts.  :meth:`cast` itself always casts in ``client``."""
        self.client, self.cfg, self.ray_mask, self.num_threads = client, cfg, ray_mask, num_threads
        if (ground is None) != (sweep_client is None):
            raise ValueError("Lidar: ground and sweep_client go together")
        self.ground, self.sweep_client = ground, sweep_client
        elev = np.radians(np.linspace(cfg.vertical_fov[0], cfg.vertical_fov[1], cfg.beams))
        half = math.radians(cfg.horizontal_fov) / 2
        if cfg.horizontal_fov >= 360:
            azim = np.linspace(-np.pi, np.pi, cfg.azimuth_steps, endpoint=False)
        else:
            azim = np.linspace(-half, half, cfg.azimuth_steps)
        ee, aa = np.meshgrid(elev, azim, indexing="ij")
        self.directions = np.stack(
            [np.cos(ee) * np.cos(aa), np.cos(ee) * np.sin(aa), np.sin(ee)], axis=-1
        ).reshape(-1, 3)  # (R, 3) unit vectors, vehicle frame
        self.mount = np.asarray(cfg.mount_xyz, dtype=float)

    def cast(self, origins: np.ndarray, ends: np.ndarray, mask: int | None = None,
             client: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Hit fraction ``(R,)`` (1 = no hit) and hit body id of world-frame rays, chunked.

        ``mask`` selects the collision groups a ray can hit (default: the LiDAR's); ``client``
        the Bullet world (default: the simulation's)."""
        mask = self.ray_mask if mask is None else mask
        client = self.client if client is None else client
        frac = np.ones(len(origins))
        body = np.full(len(origins), -1, dtype=int)
        for start in range(0, len(origins), MAX_RAYS_PER_CALL):
            stop = min(start + MAX_RAYS_PER_CALL, len(origins))
            hits = pb.rayTestBatch(origins[start:stop], ends[start:stop], collisionFilterMask=mask,
                                   numThreads=self.num_threads, physicsClientId=client)
            body[start:stop] = [h[0] for h in hits]
            frac[start:stop] = [h[2] for h in hits]
        frac[body < 0] = 1.0
        return frac, body

    def fractions(self, position: np.ndarray, rotation: np.ndarray) -> np.ndarray:
        """Noise-free hit fraction of ``max_range`` of every ray (1 = no hit), from the vehicle
        at ``position`` (world) with body-to-world ``rotation``."""
        origin = position + rotation @ self.mount
        dirs_world = self.directions @ rotation.T
        ground = None if self.ground is None else self.ground.fractions(origin, dirs_world, self.cfg.max_range)
        origins, ends, reach = self.bullet_rays(origin, dirs_world, ground)
        frac, _ = self.cast(origins, ends, client=self.sweep_client)
        return frac if ground is None else np.where(frac < 1.0, frac * reach, ground)

    def bullet_rays(self, origin: np.ndarray, dirs_world: np.ndarray,
                    ground: np.ndarray | None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The rays a sweep casts in Bullet: ``(origins, ends, reach)``, world frame. With a numpy
        ground (``ground``: its hit fractions) each ray ends where the ground stops it (shorter rays
        pass fewer bodies' bounding boxes); ``reach`` is the fraction of ``max_range`` it is cast."""
        reach = np.ones(len(dirs_world)) if ground is None else np.minimum(ground + 1e-6, 1.0)
        ends = origin + dirs_world * (self.cfg.max_range * reach)[:, None]
        return np.ascontiguousarray(np.broadcast_to(origin, ends.shape)), ends, reach

    def scan(self, position: np.ndarray, rotation: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """One sweep from the vehicle at ``position`` (world) with body-to-world ``rotation``."""
        cfg = self.cfg
        frac = self.fractions(position, rotation)
        hit = frac < 1.0
        if cfg.dropout > 0:
            hit &= rng.random(len(hit)) >= cfg.dropout
        ranges = frac[hit] * cfg.max_range
        if cfg.range_noise > 0:
            ranges = ranges + rng.normal(0.0, cfg.range_noise, ranges.shape)
        return (self.mount + self.directions[hit] * ranges[:, None]).astype(np.float32)


class Imu:
    """Strapdown IMU: specific force ``R^T (a - g)`` [m/s^2] and angular rate ``R^T ω`` [rad/s].

    pybullet gives velocities, not accelerations: the linear acceleration is the finite
    difference of the chassis velocity over each physics step, averaged over the IMU period
    (``physics_rate / rate`` steps). At rest it reads about +9.81 m/s^2 on z.
    """

    def __init__(self, cfg: ImuConfig, physics_rate: float, rng: np.random.Generator) -> None:
        self.cfg = cfg
        self.decimation = int(round(physics_rate / cfg.rate))
        self.dt = 1.0 / physics_rate
        self.accel_bias = rng.normal(0.0, cfg.accel_bias, 3)
        self.gyro_bias = rng.normal(0.0, cfg.gyro_bias, 3)
        self.reset()

    def reset(self, velocity: np.ndarray | None = None) -> None:
        self._prev_vel = None if velocity is None else np.asarray(velocity, dtype=float)
        self._acc_sum = np.zeros(3)
        self._acc_world_sum = np.zeros(3)
        self._gyro_sum = np.zeros(3)
        self._count = 0
        self.last_period_accel_world = np.zeros(3)  # m/s^2, world frame, mean over the latest IMU period

    def physics_step(self, velocity: np.ndarray, omega: np.ndarray, rotation: np.ndarray, t: float,
                     rng: np.random.Generator) -> np.ndarray | None:
        """Feed one physics step; returns ``[t, fx, fy, fz, wx, wy, wz]`` every IMU period."""
        velocity = np.asarray(velocity, dtype=float)
        accel = np.zeros(3) if self._prev_vel is None else (velocity - self._prev_vel) / self.dt
        self._prev_vel = velocity
        self._acc_sum += rotation.T @ (accel - GRAVITY)
        self._acc_world_sum += accel
        self._gyro_sum += rotation.T @ np.asarray(omega, dtype=float)
        self._count += 1
        if self._count < self.decimation:
            return None
        f = self._acc_sum / self._count + self.accel_bias + rng.normal(0, self.cfg.accel_noise, 3)
        w = self._gyro_sum / self._count + self.gyro_bias + rng.normal(0, self.cfg.gyro_noise, 3)
        self.last_period_accel_world = self._acc_world_sum / self._count  # mean over the IMU period
        self._acc_sum[:] = 0.0
        self._acc_world_sum[:] = 0.0
        self._gyro_sum[:] = 0.0
        self._count = 0
        return np.concatenate([[t], f, w])


class Gnss:
    """Horizontal position and velocity with Gaussian noise, at ``rate`` Hz."""

    def __init__(self, cfg: GnssConfig) -> None:
        self.cfg = cfg

    def read(self, position: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        return np.asarray(position[:2], dtype=float) + rng.normal(0.0, self.cfg.position_noise, 2)

    def read_velocity(self, velocity: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """Horizontal velocity over ground [m/s] (Doppler), noise ``velocity_noise``."""
        return np.asarray(velocity[:2], dtype=float) + rng.normal(0.0, self.cfg.velocity_noise, 2)


class WheelOdometry:
    """Forward speed [m/s] from the median wheel spin rate times the radius, plus noise (the
    median ignores one wheel spinning freely in the air or locked by the brake)."""

    def __init__(self, cfg: OdometryConfig, wheel_radius: float) -> None:
        self.cfg, self.radius = cfg, wheel_radius

    def read(self, wheel_rates: np.ndarray, rng: np.random.Generator) -> float:
        return float(np.median(wheel_rates) * self.radius + rng.normal(0.0, self.cfg.speed_noise))

"""One simulated world per pybullet client: terrain, course, vehicle and sensors.

``World(config, seed)`` builds everything from one seed (course and terrain are drawn from
``np.random.default_rng(seed)``); sensor noise is drawn from the generator passed to each
call. :meth:`World.advance` runs the physics for one control period and returns what the
proprioceptive sensors saw (IMU stream, motion samples, ground-truth poses at IMU rate).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
import pybullet as pb

from .bodies import GROUND_RAY_MASK, GROUP_SOLID, GROUP_VEHICLE, LIDAR_RAY_MASK, build_feature, build_world_bodies
from .ground_rays import HeightfieldRays
from .config import SimConfig
from .sensors import Gnss, Imu, Lidar, WheelOdometry, rotation_matrix
from .terrain import FeatureSpec, HiddenParams, TerrainPlan, plan_terrain
from .track import Course
from .vehicle import Vehicle, VehicleCommand


@dataclass(frozen=True)
class VehicleState:
    """Ground truth of the chassis (world frame unless noted)."""

    position: np.ndarray  # (3,) m
    rpy: np.ndarray  # (3,) rad, roll, pitch, yaw
    rotation: np.ndarray  # (3, 3) body-to-world
    velocity: np.ndarray  # (3,) m/s
    omega_body: np.ndarray  # (3,) rad/s, angular rate in the body frame
    forward_speed: float  # m/s, along the chassis heading

    @property
    def yaw(self) -> float:
        return float(self.rpy[2])


@dataclass
class StepRecord:
    """What one control period produced (arrays at IMU rate)."""

    imu: np.ndarray  # (n, 7) [t, fx, fy, fz, wx, wy, wz]
    motion: np.ndarray  # (n, 5) [t, vertical velocity, vertical acceleration, roll rate, pitch rate]
    poses: np.ndarray  # (n, 7) [t, x, y, z, roll, pitch, yaw] ground truth
    wheel_speed: float  # m/s, odometry reading at the end of the period
    collided: bool  # the chassis touched an obstacle body


class World:
    """A pybullet world built from a :class:`SimConfig` and a seed."""

    def __init__(self, config: SimConfig, seed: int) -> None:
        self.config = config
        self.seed = int(seed)
        rng = np.random.default_rng(self.seed)
        self.course = Course(config.course, rng)
        self.plan: TerrainPlan = plan_terrain(config.terrain, self.course, rng)
        self.client = pb.connect(pb.DIRECT)
        self.ray_client = -1  # the LiDAR's own Bullet world (numpy_ground_rays), built in _build
        try:
            self._build(rng)
        except Exception:
            self.close()
            raise

    def _build(self, rng: np.random.Generator) -> None:
        cid, cfg = self.client, self.config
        pb.setGravity(0, 0, -9.81, physicsClientId=cid)
        pb.setPhysicsEngineParameter(fixedTimeStep=1.0 / cfg.physics_rate, numSolverIterations=cfg.solver_iterations,
                                     numSubSteps=0, physicsClientId=cid)
        self.ground, self.feature_bodies = build_world_bodies(cid, self.plan)
        self.obstacle_bodies = {b for b, f in zip(self.feature_bodies, self.plan.features) if f.role == "obstacle"}
        self._obstacle_xy = np.array([[f.x, f.y] for f in self.plan.features if f.role == "obstacle"]).reshape(-1, 2)
        self.vehicle = Vehicle(cid, cfg.vehicle)
        for link in self.vehicle.links:
            pb.setCollisionFilterGroupMask(self.vehicle.body, link, GROUP_VEHICLE, GROUP_SOLID, physicsClientId=cid)
        ground = None
        if cfg.numpy_ground_rays:
            # the LiDAR's own Bullet world: the static features without the ground, whose
            # heightfield costs Bullet's ray test ~10 us a ray even where a mask excludes it
            ground = HeightfieldRays(self.plan.base_heights, self.plan.base_resolution)
            self.ray_client = pb.connect(pb.DIRECT)
            for f in self.plan.features:
                build_feature(self.ray_client, self.plan, f)
        self.lidar = Lidar(cid, cfg.lidar, ray_mask=LIDAR_RAY_MASK, num_threads=cfg.num_threads, ground=ground,
                           sweep_client=self.ray_client if ground is not None else None)
        self.imu = Imu(cfg.imu, cfg.physics_rate, rng)
        self.gnss = Gnss(cfg.gnss)
        self.odometry = WheelOdometry(cfg.odometry, cfg.vehicle.wheel_radius)
        self.time = 0.0
        self.place_vehicle(0.0)

    def add_feature(self, spec: FeatureSpec, params: HiddenParams | None = None) -> int:
        """Add one feature body (e.g. for a custom scene or a test); ``spec.z`` is ignored and
        taken from the base ground. Returns the pybullet body id."""
        spec = replace(spec, z=float(self.plan.base_height(spec.x, spec.y)))
        body = build_feature(self.client, self.plan, spec, params)
        if self.ray_client >= 0:
            build_feature(self.ray_client, self.plan, spec, params)
        self.feature_bodies.append(body)
        self.plan.features.append(spec)
        if spec.role == "obstacle":
            self.obstacle_bodies.add(body)
            self._obstacle_xy = np.vstack([self._obstacle_xy, [spec.x, spec.y]])
        return body

    def _obstacles_near(self, xy: np.ndarray, reach: float) -> bool:
        """Whether any obstacle body stands within ``reach`` m of ``xy``."""
        if not len(self._obstacle_xy):
            return False
        return bool(np.min(np.hypot(*(self._obstacle_xy - xy).T)) <= reach)

    # ------------------------------------------------------------------------- queries
    def height_at(self, xy: np.ndarray) -> np.ndarray:
        """True ground height [m] at world points ``(..., 2)``: what a wheel stands on (ground
        and feature bodies, not vegetation), by vertical rays."""
        xy = np.asarray(xy, dtype=float)
        flat = xy.reshape(-1, 2)
        top, bottom = 50.0, -50.0
        origins = np.column_stack([flat, np.full(len(flat), top)])
        ends = np.column_stack([flat, np.full(len(flat), bottom)])
        frac, _ = self.lidar.cast(origins, ends, mask=GROUND_RAY_MASK)
        return (top + frac * (bottom - top)).reshape(xy.shape[:-1])

    def terrain_class_at(self, x: float, y: float) -> str:
        return self.plan.region_at(x, y).terrain_class

    def hidden_params_at(self, x: float, y: float) -> HiddenParams:
        return self.plan.region_at(x, y).params

    def vehicle_state(self) -> VehicleState:
        cid, body = self.client, self.vehicle.body
        pos, quat = pb.getBasePositionAndOrientation(body, physicsClientId=cid)
        vel, omega = pb.getBaseVelocity(body, physicsClientId=cid)
        rot = rotation_matrix(quat)
        rpy = np.asarray(pb.getEulerFromQuaternion(quat))
        vel = np.asarray(vel)
        return VehicleState(np.asarray(pos), rpy, rot, vel, rot.T @ np.asarray(omega),
                            float(vel @ rot[:, 0]))

    # ---------------------------------------------------------------------- simulation
    def place_vehicle(self, arc_length: float, lateral: float = 0.0) -> None:
        """Put the vehicle at rest on the course, facing along it, and let it settle (1 s)."""
        x, y, yaw = self.course.pose_at(arc_length)
        x, y = x - math.sin(yaw) * lateral, y + math.cos(yaw) * lateral
        cfg = self.config.vehicle
        probe = np.array([[x + dx * math.cos(yaw) - dy * math.sin(yaw), y + dx * math.sin(yaw) + dy * math.cos(yaw)]
                          for dx in (-cfg.wheelbase / 2, cfg.wheelbase / 2) for dy in (-cfg.track / 2, cfg.track / 2)])
        z = float(np.max(self.height_at(probe))) + cfg.wheel_radius + cfg.cg_height + 0.02  # springs at rest
        self.vehicle.reset_pose(x, y, z, yaw)
        self.imu.reset()
        for _ in range(int(1.0 * self.config.physics_rate)):
            self.vehicle.apply(1.0 / self.config.physics_rate, 0.0)
            pb.stepSimulation(physicsClientId=self.client)
        self.imu.reset(self.vehicle_state().velocity)

    def advance(self, command: VehicleCommand, duration: float, rng: np.random.Generator) -> StepRecord:
        """Run the physics for ``duration`` s under ``command``; return the sensor streams."""
        cid, cfg, veh = self.client, self.config, self.vehicle
        dt = 1.0 / cfg.physics_rate
        n = max(int(round(duration / dt)), 1)
        veh.command = command
        state = self.vehicle_state()
        region = self.plan.region_at(state.position[0], state.position[1])
        veh.set_tyre_friction_scale(region.params.friction)
        drag = region.params.vegetation_drag if self.plan.in_vegetation(state.position[0], state.position[1]) else 0.0
        imu_rows, motion_rows, pose_rows = [], [], []
        speed = state.forward_speed
        collided = False
        # contacts are those of the latest step only, so they are checked every step, but only
        # while an obstacle is within reach of this control period
        watch = self._obstacles_near(state.position[:2], reach=8.0 + n * dt * abs(speed))
        body = veh.body
        for _ in range(n):
            veh.apply(dt, speed)
            if drag > 0:
                force = (-drag * state.velocity * np.array([1.0, 1.0, 0.0])).tolist()
                pb.applyExternalForce(body, -1, force, state.position.tolist(), pb.WORLD_FRAME, physicsClientId=cid)
            pb.stepSimulation(physicsClientId=cid)
            self.time += dt
            if watch and not collided:
                collided = any(c[2] in self.obstacle_bodies for c in pb.getContactPoints(bodyA=body, physicsClientId=cid))
            pos, quat = pb.getBasePositionAndOrientation(body, physicsClientId=cid)
            lin, ang = pb.getBaseVelocity(body, physicsClientId=cid)
            rot = rotation_matrix(quat)
            vel = np.asarray(lin)
            speed = float(vel @ rot[:, 0])
            sample = self.imu.physics_step(vel, ang, rot, self.time, rng)
            if sample is not None:
                imu_rows.append(sample)
                omega_body = rot.T @ np.asarray(ang)
                motion_rows.append([self.time, vel[2], self.imu.last_period_accel_world[2], omega_body[0], omega_body[1]])
                pose_rows.append([self.time, *pos, *pb.getEulerFromQuaternion(quat)])
            if drag > 0:
                state = self.vehicle_state()
        return StepRecord(np.asarray(imu_rows).reshape(-1, 7), np.asarray(motion_rows).reshape(-1, 5),
                          np.asarray(pose_rows).reshape(-1, 7), self.odometry.read(np.asarray(veh.wheel_rates()), rng),
                          collided)

    def scan(self, rng: np.random.Generator) -> np.ndarray:
        """One LiDAR sweep, ``(N, 3) float32`` in the vehicle frame."""
        state = self.vehicle_state()
        return self.lidar.scan(state.position, state.rotation, rng)

    def read_gnss(self, rng: np.random.Generator) -> np.ndarray:
        """GNSS position ``[x, y]`` m."""
        return self.gnss.read(self.vehicle_state().position, rng)

    def read_gnss_velocity(self, rng: np.random.Generator) -> np.ndarray:
        """GNSS velocity over ground ``[vx, vy]`` m/s."""
        return self.gnss.read_velocity(self.vehicle_state().velocity, rng)

    # ------------------------------------------------------------------------ lifetime
    @property
    def connected(self) -> bool:
        return self.client >= 0 and pb.isConnected(self.client)

    def close(self) -> None:
        for cid in (self.client, self.ray_client):
            if cid >= 0 and pb.isConnected(cid):
                pb.disconnect(cid)
        self.client = self.ray_client = -1

    def __enter__(self) -> "World":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __del__(self) -> None:
        try:
            self.close()
        except Exception:
            pass

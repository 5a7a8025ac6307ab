"""Simulation core: determinism, geometry, hidden physics, vehicle, sensors, lifetime, configs."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pybullet as pb
import pytest

from offroad_env.sim.config import (
    CourseConfig,
    ImuConfig,
    LidarConfig,
    SimConfig,
    TerrainConfig,
    VehicleConfig,
    sim_preset,
)
from offroad_env.sim.estimator import PlanarEkf, level_acceleration, yaw_rate
from offroad_env.sim.terrain import FeatureSpec, HiddenParams
from offroad_env.sim.vehicle import VehicleCommand, ackermann_angles
from offroad_env.sim.world import World

FLAT = TerrainConfig(size=72.0, base_resolution=0.5, undulation_amplitude=0.0, feature_density=0.0,
                     obstacle_count=0, region_length=20.0)
TINY = sim_preset("tiny")
FLAT_CFG = replace(TINY, terrain=FLAT)


def ahead(world: World, distance: float, lateral: float = 0.0) -> tuple[float, float, float]:
    """World (x, y, yaw) ``distance`` m straight ahead of the start pose (not along the course)."""
    x, y, yaw = world.course.pose_at(0.0)
    return (x + distance * math.cos(yaw) - lateral * math.sin(yaw),
            y + distance * math.sin(yaw) + lateral * math.cos(yaw), yaw)


def drive(world: World, steps: int, steer: float, speed: float, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    poses = []
    for _ in range(steps):
        rec = world.advance(VehicleCommand(steer, speed), 0.1, rng)
        poses.append(rec.poses[-1])
    return np.asarray(poses)


def test_same_seed_same_world_and_trajectory() -> None:
    a, b = World(TINY, seed=7), World(TINY, seed=7)
    try:
        np.testing.assert_array_equal(a.plan.base_heights, b.plan.base_heights)
        assert [r.params for r in a.plan.regions] == [r.params for r in b.plan.regions]
        assert a.plan.features == b.plan.features
        pa, pb_ = drive(a, 20, 0.1, 5.0), drive(b, 20, 0.1, 5.0)  # 20 x 20 physics steps
        np.testing.assert_array_equal(pa, pb_)
        c = World(TINY, seed=8)
        assert not np.array_equal(c.plan.base_heights, a.plan.base_heights)
        c.close()
    finally:
        a.close()
        b.close()


def test_heights_match_generator_after_recentring() -> None:
    cfg = replace(TINY, terrain=replace(TINY.terrain, feature_density=0.0, obstacle_count=0,
                                        undulation_amplitude=0.8))
    with World(cfg, seed=3) as world:
        axis = world.plan.base_axis()
        rng = np.random.default_rng(0)
        i, j = rng.integers(5, len(axis) - 5, 200), rng.integers(5, len(axis) - 5, 200)
        xy = np.stack([axis[j], axis[i]], axis=1)  # column index -> x, row index -> y
        got = world.height_at(xy)
        np.testing.assert_allclose(got, world.plan.base_heights[i, j], atol=2e-3)
        assert np.ptp(world.plan.base_heights) > 0.5  # the test is not on a flat plane


def test_vegetation_is_seen_by_lidar_but_not_collided() -> None:
    with World(FLAT_CFG, seed=1) as world:
        x, y, yaw = ahead(world, 8.0)
        world.add_feature(FeatureSpec("cylinder", x, y, 0.0, 0.0, (0.4, 1.5), 0, "vegetation"))
        cloud = world.scan(np.random.default_rng(0))
        near = np.linalg.norm(cloud[:, :2] - np.array([8.0, 0.0]), axis=1) < 0.6
        assert near.sum() > 5 and cloud[near, 2].max() > 0.3  # rays hit the plant above the ground
        start = world.vehicle_state().position
        contacts = 0
        for _ in range(30):
            world.advance(VehicleCommand(0.0, 5.0), 0.1, np.random.default_rng(0))
            contacts += len(pb.getContactPoints(bodyA=world.vehicle.body, bodyB=world.feature_bodies[-1],
                                                physicsClientId=world.client))
        travelled = np.linalg.norm(world.vehicle_state().position[:2] - start[:2])
        assert contacts == 0 and travelled > 10.0


def test_obstacle_is_collided() -> None:
    with World(FLAT_CFG, seed=1) as world:
        x, y, _ = ahead(world, 8.0)
        world.add_feature(FeatureSpec("cylinder", x, y, 0.0, 0.0, (0.4, 3.0), 0, "obstacle"))
        collided = False
        for _ in range(30):
            collided |= world.advance(VehicleCommand(0.0, 5.0), 0.1, np.random.default_rng(0)).collided
        assert collided
        x_v = world.vehicle_state().position[:2]
        assert np.linalg.norm(x_v - np.array([x, y])) < 5.0  # stopped at the tree


def _peak_vertical_accel(params: HiddenParams) -> float:
    with World(FLAT_CFG, seed=2) as world:
        for lateral in (-0.8, 0.8):
            x, y, yaw = ahead(world, 10.0, lateral)
            world.add_feature(FeatureSpec("cap", x, y, 0.0, yaw, (0.9, 0.9, 0.15), 0, "bump"), params)
        rng = np.random.default_rng(0)
        for _ in range(10):  # reach speed first
            world.advance(VehicleCommand(0.0, 6.0), 0.1, rng)
        acc = [world.advance(VehicleCommand(0.0, 6.0), 0.1, rng).motion[:, 2] for _ in range(25)]
        return float(np.abs(np.concatenate(acc)).max())


def test_soft_and_hard_regions_of_equal_geometry_ride_differently() -> None:
    hard = _peak_vertical_accel(HiddenParams(8e6, 2e4, 1.0, 0.0))
    soft = _peak_vertical_accel(HiddenParams(6e4, 1.5e4, 1.0, 0.0))
    assert hard > 1.3 * soft, (hard, soft)  # measured here: 14.4 vs 9.1 m/s^2


def test_evaluation_scene_has_its_classes_and_large_bumps() -> None:
    """The navigation benchmark's scene: only rough, profiled-road and grassland regions (whatever
    ``classes`` says), and in every region caps of >= 1 m radius beyond what its class places."""
    from offroad_env.sim.terrain import EVALUATION_CLASSES, plan_terrain
    from offroad_env.sim.track import Course

    rng = np.random.default_rng(3)
    course = Course(TINY.course, rng)
    ev = plan_terrain(replace(TINY.terrain, scene="evaluation", classes=("unpaved",)), course, rng)
    assert {r.terrain_class for r in ev.regions} <= set(EVALUATION_CLASSES)
    for region in ev.regions:
        big = [f for f in ev.features if f.region == region.index and f.kind == "cap" and f.dims[0] >= 1.0
               and f.role == "bump"]
        length = region.arc_end - region.arc_start
        assert len(big) >= int(length / 5.0), (region.terrain_class, len(big))


@pytest.mark.parametrize("delta", [0.15, 0.3])
def test_turning_radius_matches_kinematic_bicycle(delta: float) -> None:
    with World(FLAT_CFG, seed=4) as world:
        poses = drive(world, 140, delta, 3.0)[60:, 1:3]
    a = np.c_[2 * poses, np.ones(len(poses))]
    c = np.linalg.lstsq(a, (poses**2).sum(1), rcond=None)[0]
    radius = math.sqrt(c[2] + c[0] ** 2 + c[1] ** 2)
    wb = FLAT_CFG.vehicle.wheelbase
    expected = math.hypot(wb / math.tan(delta), wb / 2)  # chassis origin is mid-wheelbase
    assert abs(radius / expected - 1) < 0.10, (radius, expected)


def _launch_slip(traction_control: bool) -> tuple[float, float]:
    """(largest wheel surface speed minus the chassis's forward speed, final forward speed) [m/s]
    over a 2 s full-drive launch from rest on slippery flat ground (tyre friction 0.3)."""
    vehicle = replace(FLAT_CFG.vehicle, tyre_friction=0.3, traction_control=traction_control)
    with World(replace(FLAT_CFG, vehicle=vehicle), seed=4) as world:
        rng, excess = np.random.default_rng(0), 0.0
        for _ in range(20):
            world.advance(VehicleCommand(0.0, vehicle.max_speed), 0.1, rng)
            v = world.vehicle_state().forward_speed
            excess = max(excess, max(world.vehicle.wheel_rates()) * vehicle.wheel_radius - v)
        return excess, world.vehicle_state().forward_speed


def test_traction_control_keeps_the_wheels_near_the_ground_speed() -> None:
    spin, v_spin = _launch_slip(False)
    held, v_held = _launch_slip(True)
    assert spin > 5.0, spin  # without it the drive torque spins the wheels up (measured: 37 m/s over 3.8 m/s of car speed)
    cfg = FLAT_CFG.vehicle
    assert held < cfg.traction_slip * max(v_held, 1.0) + cfg.traction_margin + cfg.traction_band + 0.5, held
    assert v_held > 0.9 * v_spin, (v_held, v_spin)  # and the car still accelerates as well (measured: 1.6 m/s, 4.2 m/s)


def test_ackermann_inner_wheel_turns_more() -> None:
    left, right = ackermann_angles(0.3, 2.9, 1.65)
    assert left > 0.3 > right > 0
    assert ackermann_angles(0.0, 2.9, 1.65) == (0.0, 0.0)


def test_imu_reads_gravity_at_rest() -> None:
    with World(FLAT_CFG, seed=5) as world:
        rec = world.advance(VehicleCommand(0.0, 0.0), 1.0, np.random.default_rng(0))
    assert rec.imu.shape[1] == 7 and len(rec.imu) == 100  # 100 Hz
    f = rec.imu[:, 1:4].mean(axis=0)
    assert abs(f[2] - 9.81) < 0.1 and np.all(np.abs(f[:2]) < 0.15)
    assert np.all(np.abs(rec.imu[:, 4:].mean(axis=0)) < 0.02)


def test_lidar_chunks_more_rays_than_one_batch() -> None:
    cfg = replace(FLAT_CFG, lidar=LidarConfig(beams=64, azimuth_steps=300, vertical_fov=(-30.0, -5.0),
                                              dropout=0.0))
    with World(cfg, seed=1) as world:
        assert world.lidar.directions.shape[0] > 16383
        cloud = world.scan(np.random.default_rng(0))
    assert cloud.dtype == np.float32 and cloud.shape[1] == 3
    assert len(cloud) > 0.95 * cfg.lidar.n_rays  # every downward ray hits the ground


def test_lidar_noise_is_seeded() -> None:
    with World(TINY, seed=1) as world:
        a = world.scan(np.random.default_rng(3))
        b = world.scan(np.random.default_rng(3))
    np.testing.assert_array_equal(a, b)


def test_estimator_tracks_ground_truth() -> None:
    with World(FLAT_CFG, seed=6) as world:
        rng = np.random.default_rng(0)
        s = world.vehicle_state()
        ekf = PlanarEkf()
        ekf.reset(np.array([s.position[0], s.position[1], s.yaw, 0.0, 0.0]))
        for k in range(80):
            rec = world.advance(VehicleCommand(0.15, 5.0), 0.1, rng)
            ekf.propagate_imu(rec.imu, rec.poses, 0.01)  # as the env runs it
            ekf.correct(rec.wheel_speed, world.read_gnss(rng), world.read_gnss_velocity(rng))
        s = world.vehicle_state()
        est = ekf.state
    assert np.linalg.norm(est[:2] - s.position[:2]) < 0.5
    assert abs((est[2] - s.yaw + np.pi) % (2 * np.pi) - np.pi) < 0.05
    assert abs(est[3] - s.forward_speed) < 0.2


def _imu_period(n: int, rate: float, accel_xy=(0.0, 0.0), yaw_rate_z: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """``n`` level IMU samples at ``rate`` Hz: specific force ``[ax, ay, 9.81]``, body z rate."""
    t = np.arange(1, n + 1) / rate
    imu = np.column_stack([t, np.full(n, accel_xy[0]), np.full(n, accel_xy[1]), np.full(n, 9.81),
                           np.zeros(n), np.zeros(n), np.full(n, yaw_rate_z)])
    return imu, np.column_stack([t, np.zeros((n, 6))])


def test_estimator_keeps_the_heading_of_a_car_sliding_sideways() -> None:
    """A car heading along +x at 5 m/s for 5 s, then sliding left: its lateral velocity grows to
    3 m/s over 1 s (the IMU reads the 3 m/s^2) and stays there 2 s (31 degrees of drift), no turn,
    with GNSS and wheel odometry (the forward speed, 5 m/s) as it drives. The heading stays the
    gyro's (0) within 2 degrees, the velocity is the GNSS's: the gate rejects the no-slide
    pseudo-measurement (a filter that takes the velocity along the heading turns by 31 degrees)."""
    ekf = PlanarEkf()
    ekf.reset(np.array([0.0, 0.0, 0.0, 5.0, 0.0]))
    rng = np.random.default_rng(0)
    pos, vel = np.zeros(2), np.array([5.0, 0.0])
    for k in range(80):  # 8 s at 10 Hz
        ay = 3.0 if 50 <= k < 60 else 0.0
        imu, poses = _imu_period(10, 100.0, accel_xy=(0.0, ay))
        pos = pos + vel * 0.1 + 0.5 * np.array([0.0, ay]) * 0.01
        vel = vel + np.array([0.0, ay]) * 0.1
        ekf.propagate_imu(imu, poses, 0.01)
        speed = 5.0 + rng.normal(0, 0.05)
        gnss = pos + rng.normal(0, 0.3, 2)
        ekf.correct(speed, gnss, vel + rng.normal(0, 0.1, 2))  # as the env runs it, the no-slide update included
    est = ekf.state
    assert abs(est[2]) < math.radians(2.0)
    np.testing.assert_allclose(ekf.velocity, [5.0, 3.0], atol=0.15)
    np.testing.assert_allclose(est[:2], pos, atol=0.5)
    assert est[3] == pytest.approx(5.0, abs=0.15)  # the forward speed, not the speed over ground (5.8)
    assert ekf._streak["lateral"] >= 15  # rejected through the slide


def test_estimator_confidence_does_not_depend_on_the_imu_rate() -> None:
    """The process noise is a density: one second of IMU at 100 Hz and at 400 Hz leaves the same
    covariance (a per-sample noise would shrink it with the rate and make the gate reject GNSS)."""
    covs = []
    for rate in (100.0, 400.0):
        ekf = PlanarEkf()
        ekf.reset(np.array([0.0, 0.0, 0.0, 3.0, 0.0]))
        imu, poses = _imu_period(int(rate), rate, accel_xy=(1.0, 0.5), yaw_rate_z=0.2)
        ekf.propagate_imu(imu, poses, 1.0 / rate)
        covs.append(np.diag(ekf.ekf.P).copy())
    np.testing.assert_allclose(covs[0], covs[1], rtol=0.02)


def test_level_acceleration_removes_gravity_on_a_slope() -> None:
    """At rest on a 10-degree uphill pitch and a 5-degree roll the IMU reads gravity's components on
    every axis; levelled, nothing horizontal is left. A forward push along the body x axis on that
    slope appears as cos(pitch) of itself forward."""
    from scipy.spatial.transform import Rotation

    roll, pitch = math.radians(5.0), math.radians(-10.0)  # pybullet: negative pitch = nose up
    R = Rotation.from_euler("ZYX", [0.3, pitch, roll]).as_matrix()
    at_rest = R.T @ np.array([0.0, 0.0, 9.81])  # specific force R^T (a - g) with a = 0
    np.testing.assert_allclose(level_acceleration(at_rest, roll, pitch), [0.0, 0.0], atol=1e-9)
    push = at_rest + np.array([2.0, 0.0, 0.0])
    np.testing.assert_allclose(level_acceleration(push, roll, pitch)[0], 2.0 * math.cos(pitch), atol=1e-9)


def test_yaw_rate_from_body_rates_and_attitude_is_the_euler_yaw_rate() -> None:
    """A chassis pitching and rolling at 1-2 rad/s over a bump while it turns at 0.3 rad/s: the
    body rates (what the IMU reads) with the attitude give the yaw angle's rate; the body z rate
    alone misses it by more than half the turn."""
    from scipy.spatial.transform import Rotation

    t = np.linspace(0.0, 1.0, 2001)
    yaw, pitch, roll = 0.3 * t, 0.15 * np.sin(2 * np.pi * t), 0.2 * np.sin(2 * np.pi * 1.5 * t)
    R = Rotation.from_euler("ZYX", np.stack([yaw, pitch, roll], axis=1)).as_matrix()  # pybullet's order
    dt = t[1] - t[0]
    dR = (R[2:] - R[:-2]) / (2 * dt)
    skew = np.einsum("nji,njk->nik", R[1:-1], dR)  # R^T dR/dt = [w_body]x
    body = np.stack([skew[:, 2, 1], skew[:, 0, 2], skew[:, 1, 0]], axis=1)
    est = yaw_rate(body, roll[1:-1], pitch[1:-1])
    np.testing.assert_allclose(est, 0.3, atol=1e-4)
    assert np.abs(body[:, 2] - 0.3).max() > 0.15  # the body z rate alone: off by more than half the turn
    level = yaw_rate(np.array([[0.1, -0.2, 0.4]]), np.zeros(1), np.zeros(1))
    assert level[0] == pytest.approx(0.4)  # on level ground it is the body z rate


def test_create_close_cycles_leave_no_client() -> None:
    cfg = replace(TINY, terrain=replace(TINY.terrain, size=44.0, feature_density=0.2, region_length=10.0),
                  course=CourseConfig(mean_radius=6.0, radius_variation=0.1, n_harmonics=1))
    ids = set()
    for seed in range(40):
        world = World(cfg, seed=seed)
        ids.add(world.client)
        world.close()
        assert not world.connected
    assert not any(pb.isConnected(i) for i in range(max(ids) + 2))


@pytest.mark.parametrize(
    "make, field",
    [
        (lambda: VehicleConfig(mass=-1.0), "mass"),
        (lambda: VehicleConfig(traction_control=1), "traction_control"),
        (lambda: VehicleConfig(traction_band=0.0), "traction_band"),
        (lambda: TerrainConfig(base_resolution=0.0), "base_resolution"),
        (lambda: LidarConfig(beams=0), "beams"),
        (lambda: ImuConfig(rate=float("nan")), "rate"),
        (lambda: TerrainConfig(classes=("swamp",)), "classes"),
        (lambda: SimConfig(physics_rate=250.0), "imu"),
        (lambda: CourseConfig(half_width=0.0), "half_width"),
        (lambda: VehicleConfig(wheelbase=1.0, max_steer=1.1), "max_steer"),
    ],
)
def test_invalid_config_names_the_field(make, field: str) -> None:
    with pytest.raises(ValueError, match=field):
        make()


def test_numpy_ground_rays_give_the_bullet_sweep() -> None:
    """The LiDAR with the ground intersected in numpy returns Bullet's cloud: the same rays
    hit, at the same ranges (up to the rare grazing ray), features and vegetation included."""
    fracs = []
    for numpy_rays in (False, True):
        with World(replace(TINY, numpy_ground_rays=numpy_rays), seed=3) as world:
            for _ in range(10):
                world.advance(VehicleCommand(0.05, 6.0), 0.1, np.random.default_rng(0))
            s = world.vehicle_state()
            fracs.append(np.concatenate([world.lidar.fractions(s.position, s.rotation),
                                         world.lidar.fractions(s.position + [3.0, 1.0, 0.0], s.rotation)]))
    bullet, ours = fracs
    err = np.abs(bullet - ours) * TINY.lidar.max_range  # m of range per ray
    assert np.mean(bullet < 1) > 0.5  # most rays hit something
    assert np.median(err) < 1e-4 and np.mean(err > 0.01) < 0.002, (np.median(err), np.mean(err > 0.01))


def test_heightfield_rays_meet_a_tilted_plane_where_the_algebra_says() -> None:
    from offroad_env.sim.ground_rays import HeightfieldRays

    res, n = 0.5, 81
    ax = (np.arange(n) - (n - 1) / 2) * res
    xx, yy = np.meshgrid(ax, ax)  # rows along y, columns along x, as the base grid
    h = 0.05 * xx - 0.02 * yy  # a plane: every triangulation is exact
    rays = HeightfieldRays(h, res)
    rng = np.random.default_rng(0)
    d = rng.normal(size=(500, 3))
    d[:, 2] = -np.abs(d[:, 2]) - 0.05
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    o = np.array([1.0, -2.0, 1.5])
    t_true = (o[2] - 0.05 * o[0] + 0.02 * o[1]) / (0.05 * d[:, 0] - 0.02 * d[:, 1] - d[:, 2])
    frac = rays.fractions(o, d, 30.0)
    inside = (t_true < 30.0) & np.all(np.abs((o + d * t_true[:, None])[:, :2]) < ax[-1], axis=1)
    np.testing.assert_allclose(frac[inside] * 30.0, t_true[inside], atol=2e-4)
    assert np.all(frac[t_true > 30.5] == 1.0)
    up = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])
    assert np.all(rays.fractions(o, up, 30.0) == 1.0)  # up and level rays above the plane miss
    with pytest.raises(ValueError, match="finite"):
        HeightfieldRays(np.full((3, 3), np.nan), res)

"""Frozen, validated configuration dataclasses of the simulator.

Every field carries its unit in the comment beside it. Invalid values raise ``ValueError``
naming the field, at construction time, so a bad config never reaches pybullet.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields, replace
from typing import Any

TERRAIN_CLASSES: tuple[str, ...] = ("unpaved", "grassland", "profiled_road", "rough")
"""Terrain classes, modelled on the paper's evaluation categories (Sec. IV-A, Table I)."""

SCENES: tuple[str, ...] = ("mixed", "adaptation", "evaluation")
"""Terrain scenes: the classes along the course, the adaptation scene, the navigation evaluation scene."""


def _check(cond: bool, cls: str, name: str, msg: str) -> None:
    if not cond:
        raise ValueError(f"{cls}.{name}: {msg}")


def _validate_positive(obj: Any, names: tuple[str, ...]) -> None:
    for name in names:
        value = getattr(obj, name)
        _check(
            isinstance(value, (int, float)) and math.isfinite(value) and value > 0,
            type(obj).__name__,
            name,
            f"must be a finite number > 0, got {value!r}",
        )


def _validate_nonnegative(obj: Any, names: tuple[str, ...]) -> None:
    for name in names:
        value = getattr(obj, name)
        _check(
            isinstance(value, (int, float)) and math.isfinite(value) and value >= 0,
            type(obj).__name__,
            name,
            f"must be a finite number >= 0, got {value!r}",
        )


def with_overrides(cfg: Any, overrides: dict[str, Any]) -> Any:
    """Return ``cfg`` with fields replaced; an unknown field raises ``ValueError`` naming it."""
    known = {f.name for f in fields(cfg)}
    unknown = sorted(set(overrides) - known)
    if unknown:
        raise ValueError(
            f"{type(cfg).__name__}: unknown field(s) {unknown}; known fields are {sorted(known)}"
        )
    return replace(cfg, **overrides)


@dataclass(frozen=True)
class CourseConfig:
    """A closed-loop course: a periodic spline around the world centre."""

    mean_radius: float = 50.0  # m, mean distance of the centreline from the world centre
    radius_variation: float = 0.2  # fraction of mean_radius spread by random harmonics
    n_harmonics: int = 3  # number of random radial harmonics (shape irregularity)
    half_width: float = 4.0  # m, half the drivable width of the course
    sample_spacing: float = 0.5  # m, arc-length spacing of the stored centreline samples

    def __post_init__(self) -> None:
        _validate_positive(self, ("mean_radius", "half_width", "sample_spacing"))
        _validate_nonnegative(self, ("radius_variation",))
        _check(self.radius_variation < 0.5, "CourseConfig", "radius_variation", "must be < 0.5")
        _check(self.n_harmonics >= 0, "CourseConfig", "n_harmonics", "must be >= 0")


@dataclass(frozen=True)
class TerrainConfig:
    """Procedural terrain: a smooth base heightfield plus per-region feature bodies.

    Fine geometry (bumps, profiles, cobblestones, rocks) is made of bodies of its own, each
    carrying the hidden contact parameters of its region, so the base heightfield can stay coarse
    (it only carries smooth undulation, which ``base_resolution`` resolves well).
    """

    size: float = 160.0  # m, side of the square world (centred on the origin)
    base_resolution: float = 0.4  # m, sample spacing of the base heightfield
    undulation_amplitude: float = 0.3  # m, amplitude of the smooth base undulation
    undulation_wavelength: float = 50.0  # m, dominant wavelength of the base undulation
    region_length: float = 75.0  # m of course arc length per terrain region (a default course holds 4;
    # long enough that the 2 x 3 s of a meta-learning task mostly lie in one region)
    classes: tuple[str, ...] = TERRAIN_CLASSES  # terrain classes laid along the course
    scene: str = "mixed"  # "mixed" (classes along the course), "adaptation" (Sec. IV-B3) or "evaluation"
    # (Sec. IV-B2: rough, profiled-road and grassland regions, each with large irregular bumps; classes ignored)
    feature_density: float = 1.0  # multiplier on the number of feature bodies per region
    obstacle_count: int = 14  # non-traversable rocks and trees near the course
    obstacle_clearance: float = 0.5  # m, on-course obstacles stand at least this far inside the edge
    ground_friction: float = 0.9  # lateral friction coefficient of the base ground
    roughness_scale: float = 1.0  # multiplier on each region's ISO 8608 G_d(n_0) (0 = smooth ground)
    roughness_wavelengths: tuple[float, float] = (0.8, 20.0)  # m, band of the stationary roughness
    # (wavelengths shorter than two base_resolution samples cannot be built and are left out)

    def __post_init__(self) -> None:
        _validate_positive(
            self,
            ("size", "base_resolution", "undulation_wavelength", "region_length", "ground_friction"),
        )
        _validate_nonnegative(self, ("undulation_amplitude", "feature_density", "obstacle_clearance",
                                     "roughness_scale"))
        lo, hi = self.roughness_wavelengths
        _check(0 < lo < hi and hi > 2 * self.base_resolution, "TerrainConfig", "roughness_wavelengths",
               f"must be (lo, hi) with 0 < lo < hi and hi > 2 x base_resolution, got {self.roughness_wavelengths}")
        _check(self.obstacle_count >= 0, "TerrainConfig", "obstacle_count", "must be >= 0")
        _check(
            self.size / self.base_resolution <= 2048,
            "TerrainConfig",
            "base_resolution",
            "gives more than 2048 samples a side (build time ~8 us a sample)",
        )
        _check(len(self.classes) > 0, "TerrainConfig", "classes", "must not be empty")
        for name in self.classes:
            _check(
                name in TERRAIN_CLASSES,
                "TerrainConfig",
                "classes",
                f"unknown class {name!r}; known: {TERRAIN_CLASSES}",
            )
        _check(
            self.scene in SCENES,
            "TerrainConfig",
            "scene",
            f"must be one of {SCENES}, got {self.scene!r}",
        )


@dataclass(frozen=True)
class VehicleConfig:
    """A parametric four-wheel vehicle; defaults near a mid-size SUV (e.g. a Volvo XC90)."""

    mass: float = 2000.0  # kg, chassis (sprung) mass
    wheelbase: float = 2.9  # m, front to rear axle
    track: float = 1.65  # m, left to right wheel centres
    chassis_length: float = 4.8  # m
    chassis_width: float = 1.9  # m
    chassis_height: float = 0.7  # m, height of the collision box
    cg_height: float = 0.3  # m, centre of mass (= vehicle frame origin) above the wheel centres
    body_offset: float = 0.25  # m, chassis collision box centre above the centre of mass
    wheel_radius: float = 0.38  # m
    wheel_width: float = 0.25  # m
    wheel_mass: float = 25.0  # kg, per wheel (unsprung)
    suspension_stiffness: float = 60000.0  # N/m per corner
    suspension_damping: float = 5000.0  # N s/m per corner
    suspension_travel: float = 0.15  # m, bump and rebound travel from the design position
    tyre_friction: float = 1.0  # lateral/longitudinal friction coefficient of the tyres
    max_steer: float = 0.6  # rad, maximum bicycle-model front steering angle
    max_steer_rate: float = 1.2  # rad/s, steering actuator rate limit
    max_speed: float = 15.0  # m/s, target speed at action[1] = +1
    max_drive_torque: float = 700.0  # N m per wheel (four-wheel drive)
    max_brake_torque: float = 3000.0  # N m per wheel
    speed_gain: float = 2500.0  # N m per (m/s) of speed error, proportional speed controller
    speed_integral_gain: float = 600.0  # N m per (m), integral term of the speed controller
    # Traction control (per wheel, drive torque only): a wheel whose surface speed (rate x radius)
    # passes the chassis's forward speed x (1 + traction_slip) + traction_margin loses its drive
    # torque linearly over the next traction_band m/s (all of it beyond). False: one torque on all
    # four wheels whatever they do (an unloaded wheel spins up to tens of m/s).
    traction_control: bool = True
    traction_slip: float = 0.15  # ratio of the chassis speed (covers the outer wheels of a tight turn)
    traction_margin: float = 0.5  # m/s, allowance at low speed (a launch from rest)
    traction_band: float = 0.5  # m/s, from full drive torque to none

    def __post_init__(self) -> None:
        _validate_positive(
            self,
            tuple(f.name for f in fields(self) if f.name != "traction_control"),
        )
        _check(isinstance(self.traction_control, bool), "VehicleConfig", "traction_control",
               f"must be True or False, got {self.traction_control!r}")
        _check(self.max_steer < 1.2, "VehicleConfig", "max_steer", "must be < 1.2 rad")
        radius = self.wheelbase / math.tan(self.max_steer)  # m, tightest turn of the bicycle
        _check(
            radius > self.track / 2 and math.atan(self.wheelbase / (radius - self.track / 2)) < 1.2,
            "VehicleConfig",
            "max_steer",
            f"gives a turn radius {radius:.2f} m too tight for the track {self.track} m "
            "(the inner Ackermann wheel would pass the 1.2 rad knuckle limit)",
        )
        _check(
            self.chassis_length > self.wheelbase * 0.8,
            "VehicleConfig",
            "chassis_length",
            "must be at least 0.8 x wheelbase",
        )


@dataclass(frozen=True)
class LidarConfig:
    """A spinning multi-beam LiDAR cropped to a forward field of view, scanned at 10 Hz."""

    beams: int = 32  # vertical channels
    azimuth_steps: int = 200  # horizontal samples across the horizontal field of view
    vertical_fov: tuple[float, float] = (-30.0, 4.0)  # deg, lowest and highest beam elevation
    horizontal_fov: float = 180.0  # deg, centred on the vehicle's x axis
    max_range: float = 60.0  # m
    mount_xyz: tuple[float, float, float] = (0.6, 0.0, 1.2)  # m, sensor origin in vehicle frame
    rate: float = 10.0  # Hz, scan rate: the env's control rate divided by a whole number (one sweep every n steps)
    range_noise: float = 0.02  # m, standard deviation of the Gaussian range noise
    dropout: float = 0.02  # probability that a return is dropped

    def __post_init__(self) -> None:
        _validate_positive(self, ("horizontal_fov", "max_range", "rate"))
        _validate_nonnegative(self, ("range_noise", "dropout"))
        _check(self.beams >= 1, "LidarConfig", "beams", "must be >= 1")
        _check(self.azimuth_steps >= 1, "LidarConfig", "azimuth_steps", "must be >= 1")
        _check(self.dropout < 1.0, "LidarConfig", "dropout", "must be < 1")
        lo, hi = self.vertical_fov
        _check(-90 <= lo <= hi <= 90, "LidarConfig", "vertical_fov", "must satisfy -90 <= lo <= hi <= 90")
        _check(self.horizontal_fov <= 360, "LidarConfig", "horizontal_fov", "must be <= 360 deg")

    @property
    def n_rays(self) -> int:
        return self.beams * self.azimuth_steps


@dataclass(frozen=True)
class ImuConfig:
    """A strapdown IMU on the chassis reference point."""

    rate: float = 100.0  # Hz, output rate (a divisor of the physics rate)
    accel_noise: float = 0.05  # m/s^2, white noise standard deviation per sample
    gyro_noise: float = 0.005  # rad/s, white noise standard deviation per sample
    accel_bias: float = 0.02  # m/s^2, standard deviation of the constant per-run bias
    gyro_bias: float = 0.002  # rad/s, standard deviation of the constant per-run bias

    def __post_init__(self) -> None:
        _validate_positive(self, ("rate",))
        _validate_nonnegative(self, ("accel_noise", "gyro_noise", "accel_bias", "gyro_bias"))


@dataclass(frozen=True)
class GnssConfig:
    rate: float = 10.0  # Hz, read once per control step (the env checks it equals control_rate)
    position_noise: float = 0.3  # m, horizontal standard deviation
    velocity_noise: float = 0.1  # m/s, standard deviation of the Doppler velocity

    def __post_init__(self) -> None:
        _validate_positive(self, ("rate",))
        _validate_nonnegative(self, ("position_noise", "velocity_noise"))


@dataclass(frozen=True)
class OdometryConfig:
    """Wheel odometry, read once per control step."""

    speed_noise: float = 0.05  # m/s, standard deviation of the wheel-speed estimate

    def __post_init__(self) -> None:
        _validate_nonnegative(self, ("speed_noise",))


@dataclass(frozen=True)
class SimConfig:
    """Everything that builds one simulated world."""

    physics_rate: float = 200.0  # Hz, pybullet fixed time step = 1 / physics_rate
    solver_iterations: int = 10  # pybullet constraint solver iterations per step
    num_threads: int = 0  # pybullet ray-cast threads (0 = all cores)
    # the LiDAR's rays meet the base ground in numpy (offroad_env.sim.ground_rays: the same
    # triangles, ~2x faster than Bullet's heightfield test); False: Bullet casts against everything
    numpy_ground_rays: bool = True
    terrain: TerrainConfig = field(default_factory=TerrainConfig)
    course: CourseConfig = field(default_factory=CourseConfig)
    vehicle: VehicleConfig = field(default_factory=VehicleConfig)
    lidar: LidarConfig = field(default_factory=LidarConfig)
    imu: ImuConfig = field(default_factory=ImuConfig)
    gnss: GnssConfig = field(default_factory=GnssConfig)
    odometry: OdometryConfig = field(default_factory=OdometryConfig)

    def __post_init__(self) -> None:
        _validate_positive(self, ("physics_rate",))
        _check(self.solver_iterations >= 1, "SimConfig", "solver_iterations", "must be >= 1")
        ratio = self.physics_rate / self.imu.rate
        _check(
            abs(ratio - round(ratio)) < 1e-9 and ratio >= 1,
            "SimConfig",
            "imu",
            f"imu.rate ({self.imu.rate} Hz) must divide physics_rate ({self.physics_rate} Hz)",
        )
        reach = self.course.mean_radius * (1 + self.course.radius_variation) + self.course.half_width
        _check(
            reach + 10.0 < self.terrain.size / 2,
            "SimConfig",
            "course",
            f"course reaches {reach:.1f} m from the centre; the world half-size is {self.terrain.size / 2}",
        )


def sim_preset(name: str) -> SimConfig:
    """Named simulator presets: ``"default"`` (160 m world, ~320 m course) and ``"tiny"``
    (a 72 m world with a ~115 m course, for tests and quick demos)."""
    if name == "default":
        return SimConfig()
    if name == "tiny":
        return SimConfig(
            terrain=TerrainConfig(size=72.0, base_resolution=0.5, region_length=25.0, obstacle_count=2),
            course=CourseConfig(mean_radius=18.0, radius_variation=0.15, n_harmonics=2),
        )
    raise ValueError(f"sim_preset: unknown preset {name!r}; known: 'default', 'tiny'")

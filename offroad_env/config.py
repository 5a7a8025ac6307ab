"""Frozen configuration of the OffRoad environments, and named presets.

``EnvConfig`` holds a :class:`~offroad_env.sim.config.SimConfig` (the world) and everything the
environment adds on top: the cost-map provider and its grid, the observation layout, the reward
weights and the termination thresholds. Units are in the field comments.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any

from traversability.speeds import validated_speeds

from .costmaps.base import CostMapSpec
from .sim.config import SimConfig, with_overrides

WORLD_MODES = ("reuse", "new", "pool")
REWARD_COSTS = ("wavelet", "rms")


@dataclass(frozen=True)
class RewardConfig:
    """Per-step reward ``r = w_p·progress - w_c·cost - w_l·(offset / half_width)² - penalties + lap bonus``.

    The defaults are the ``"lap"`` reward of OffRoad-v0 (a lap attempt scored as the paper scores
    it); :func:`reward_preset` ``"drive"`` is the one an RL agent learns from (OffRoad-fast-v0).
    """

    progress_weight: float = 1.0  # per metre of course progress in the step
    cost_weight: float = 0.5  # per unit of experienced traversability cost (mean over the step)
    off_course_penalty: float = 50.0  # once, when the vehicle leaves the course
    rollover_penalty: float = 100.0  # once, when roll or pitch passes the threshold
    collision_penalty: float = 50.0  # once, on touching an obstacle
    lap_bonus: float = 100.0  # once, on completing the lap
    lateral_weight: float = 0.0  # per step, times (lateral offset / half-width)^2 (dimensionless)
    stall_penalty: float = 0.0  # once, when the episode ends as stalled (EnvConfig.stall_seconds)

    def __post_init__(self) -> None:
        for name in ("progress_weight", "cost_weight", "off_course_penalty", "rollover_penalty",
                     "collision_penalty", "lap_bonus", "lateral_weight", "stall_penalty"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ValueError(f"RewardConfig.{name}: must be a finite number >= 0, got {v!r}")


REWARD_PRESETS = ("lap", "drive")


def reward_preset(name: str) -> RewardConfig:
    """Named rewards. ``"lap"``: OffRoad-v0's (progress, experienced cost, 50/100/50 exit penalties,
    lap bonus), under which an agent that has not yet learned to steer earns most by standing
    still (-50 for leaving against +1 a metre, no cost of time). ``"drive"``: small exit
    penalties (10, 20 for a rollover), the same penalty for stalling (with
    ``EnvConfig.stall_seconds``), and a shaping term on the lateral offset, so that every metre
    driven before a mistake is worth more than stopping, and the experienced cost weighed at 0.1
    (at 0.5 a pure-pursuit lap of the fast world at 6.7 m/s earns -0.2 a step: driving at all
    loses); OffRoad-fast-v0's default."""
    if name == "lap":
        return RewardConfig()
    if name == "drive":
        return RewardConfig(progress_weight=1.0, cost_weight=0.1, off_course_penalty=10.0, rollover_penalty=20.0,
                            collision_penalty=10.0, lap_bonus=100.0, lateral_weight=0.1, stall_penalty=10.0)
    raise ValueError(f"reward_preset: unknown reward {name!r}; known: {REWARD_PRESETS}")


@dataclass(frozen=True)
class EnvConfig:
    sim: SimConfig = field(default_factory=SimConfig)
    provider: str = "metaverse"  # cost-map provider by name (offroad_env.costmaps): the online-adapted METAVerse map
    provider_options: dict[str, Any] = field(default_factory=dict)  # keyword arguments of the provider
    cost_map: CostMapSpec = field(default_factory=lambda: CostMapSpec(size=64, resolution=0.5))
    observation_dtype: str = "uint8"  # "uint8" or "float32" cost maps (docs/INTERFACES.md)
    control_rate: float = 10.0  # Hz, env steps per simulated second
    max_episode_steps: int = 1500  # steps before truncation (150 s at 10 Hz)
    path_points: int = 25  # course waypoints in the observation (25 x 2 m: past the 4 s horizon at 30 km/h)
    path_spacing: float = 2.0  # m, arc-length spacing of those waypoints
    target_speed: float = 30 / 3.6  # m/s, the paper's 30 km/h, reported in the state vector
    rollover_angle: float = 1.0  # rad, |roll| or |pitch| beyond which the episode ends
    off_course_margin: float = 0.5  # m beyond the half-width before "off course"
    reward: RewardConfig = field(default_factory=RewardConfig)  # reward_preset("lap"); "drive" for RL
    stall_seconds: float = 0.0  # s; > 0: the episode ends (terminated, "stalled") after this long with
    stall_progress: float = 1.0  # m ... less than this much course progress
    reward_cost: str = "wavelet"  # "wavelet" (paper eq. 1 on the IMU) or "rms" (cheap proxy)
    world_mode: str = "reuse"  # "reuse" the built world, a "new" world each reset, or a "pool"
    pool_size: int = 4  # worlds in the pool for world_mode="pool"
    use_lidar: bool = True  # cast the LiDAR each step (off for providers that do not need it)
    # m/s, increasing; non-empty: the observation adds "cost_map_speeds" (S, H, W), the mean cost of
    # driving each cell at each speed (per-speed providers predict it; the others' maps do not
    # depend on speed and repeat their mean), for a controller that reads each sample at its speed
    map_speeds: tuple[float, ...] = ()

    def __post_init__(self) -> None:
        def bad(name: str, msg: str) -> None:
            raise ValueError(f"EnvConfig.{name}: {msg}")

        if self.observation_dtype not in ("uint8", "float32"):
            bad("observation_dtype", f"must be 'uint8' or 'float32', got {self.observation_dtype!r}")
        if self.world_mode not in WORLD_MODES:
            bad("world_mode", f"must be one of {WORLD_MODES}, got {self.world_mode!r}")
        if self.reward_cost not in REWARD_COSTS:
            bad("reward_cost", f"must be one of {REWARD_COSTS}, got {self.reward_cost!r}")
        for name in ("control_rate", "path_spacing", "target_speed", "rollover_angle"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                bad(name, f"must be a finite number > 0, got {v!r}")
        for name in ("max_episode_steps", "path_points", "pool_size"):
            v = getattr(self, name)
            if not (isinstance(v, int) and v >= 1):
                bad(name, f"must be an int >= 1, got {v!r}")
        for name in ("stall_seconds", "stall_progress"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                bad(name, f"must be a finite number >= 0, got {v!r}")
        if not (isinstance(self.off_course_margin, (int, float)) and math.isfinite(self.off_course_margin)
                and self.off_course_margin >= 0):
            bad("off_course_margin", f"must be a finite number >= 0, got {self.off_course_margin!r}")
        if abs(self.sim.gnss.rate - self.control_rate) > 1e-9:
            bad("control_rate", f"sim.gnss.rate ({self.sim.gnss.rate} Hz) must equal the control rate: the env "
                "reads the GNSS once per step")
        period = self.control_rate / self.sim.lidar.rate
        if self.sim.lidar.rate > self.control_rate + 1e-9 or abs(period - round(period)) > 1e-9:
            bad("control_rate", f"sim.lidar.rate ({self.sim.lidar.rate} Hz) must be the control rate divided by "
                "a whole number: the env casts one sweep every that many steps")
        ratio = self.sim.physics_rate / self.control_rate
        if abs(ratio - round(ratio)) > 1e-9:
            bad("control_rate", f"must divide sim.physics_rate ({self.sim.physics_rate} Hz)")
        if self.cost_map.size < 64:
            bad("cost_map", "size must be >= 64 cells")
        object.__setattr__(self, "map_speeds", validated_speeds("EnvConfig.map_speeds", self.map_speeds))

    @property
    def sweep_period(self) -> int:
        """Env steps from one LiDAR sweep to the next (``control_rate / sim.lidar.rate``)."""
        return int(round(self.control_rate / self.sim.lidar.rate))

    def with_overrides(self, **overrides: Any) -> "EnvConfig":
        """Replace fields by name (``sim`` fields too, as ``sim=...``); unknown names raise."""
        return with_overrides(self, overrides)


EVALUATION_VEHICLE_OVERRIDES: dict[str, float] = {
    "mass": 2900.0,  # kg; the data vehicles: 1500-2600
    "wheelbase": 3.3,  # m; data: 2.6-3.1
    "suspension_stiffness": 87000.0,  # N/m per corner, 1.45 x the preset; data: 0.7-1.3 x
    "suspension_damping": 3000.0,  # N s/m per corner, 0.6 x the preset; data: 0.7-1.3 x
}
"""The navigation benchmark's vehicle: heavier, longer, stiffer and less damped than every vehicle
of the data's family (offroad_env.collect.collector.VehicleFamily), as the paper drove a vehicle
other than its data vehicles (Sec. IV-B2); tyres (friction 1.0) within the family's range."""


LEARNED_FAST_SWEEP_PERIOD = 4  # env steps per LiDAR sweep in the "learned-fast" preset (2.5 Hz at 10 Hz control)


def env_preset(name: str) -> EnvConfig:
    """Named presets: ``default`` (OffRoad-v0), ``fast`` (RL: privileged raster map, no LiDAR,
    100 Hz physics, cheap reward cost, the ``"drive"`` reward, 10 s stall limit, a pool of 4
    worlds drawn per reset), ``learned-fast`` (RL on the learned map: ``fast``'s settings with
    OffRoad-v0's online-adapted METAVerse map from a LiDAR swept every
    :data:`LEARNED_FAST_SWEEP_PERIOD` steps), ``adaptation`` (the adaptation scene), ``tiny`` and
    ``tiny-fast`` (the default and fast settings on a 72 m world, for tests and smoke runs), and
    ``tiny-easy`` (the tiny world with gentle unpaved ground and no obstacles), ``evaluation`` (the
    navigation benchmark, Table III: the evaluation scene on a ~200 m course with 9 obstacles,
    driven by :data:`EVALUATION_VEHICLE_OVERRIDES`), ``tiny-evaluation`` and ``tiny-adaptation`` (those
    scenes on the tiny world)."""
    base = EnvConfig()
    if name == "default":
        return base
    if name == "fast":
        sim = replace(base.sim, physics_rate=100.0, solver_iterations=8)
        return replace(base, sim=sim, provider="fast", use_lidar=False, reward_cost="rms",
                       reward=reward_preset("drive"), stall_seconds=10.0, world_mode="pool", pool_size=4)
    if name == "learned-fast":
        fast = env_preset("fast")
        # one thread each for Bullet's rays and torch: RL runs one env process per core
        sim = replace(fast.sim, lidar=replace(base.sim.lidar, rate=base.control_rate / LEARNED_FAST_SWEEP_PERIOD),
                      num_threads=1)
        return replace(fast, sim=sim, provider=base.provider, use_lidar=True, provider_options={"torch_threads": 1})
    if name == "adaptation":
        sim = replace(base.sim, terrain=replace(base.sim.terrain, scene="adaptation"))
        return replace(base, sim=sim)
    if name == "tiny-adaptation":
        from .sim.config import sim_preset

        sim = sim_preset("tiny")
        return replace(base, sim=replace(sim, terrain=replace(sim.terrain, scene="adaptation")), max_episode_steps=400)
    if name in ("evaluation", "tiny-evaluation"):
        from .sim.config import CourseConfig, sim_preset

        sim = base.sim if name == "evaluation" else sim_preset("tiny")
        terrain = replace(sim.terrain, scene="evaluation")
        course = sim.course
        if name == "evaluation":
            terrain = replace(terrain, size=110.0, obstacle_count=9)
            course = CourseConfig(mean_radius=32.0, radius_variation=0.2, n_harmonics=3)
        vehicle = replace(sim.vehicle, **EVALUATION_VEHICLE_OVERRIDES)
        return replace(base, sim=replace(sim, terrain=terrain, course=course, vehicle=vehicle),
                       max_episode_steps=base.max_episode_steps if name == "evaluation" else 400)
    if name in ("tiny", "tiny-fast", "tiny-easy"):
        from .sim.config import sim_preset

        like = env_preset("fast") if name == "tiny-fast" else base
        sim = replace(sim_preset("tiny"), physics_rate=like.sim.physics_rate,
                      solver_iterations=like.sim.solver_iterations)
        if name == "tiny-easy":  # gentle unpaved ground, no obstacles: a course any driver should finish
            sim = replace(sim, terrain=replace(sim.terrain, classes=("unpaved",), feature_density=0.3,
                                               obstacle_count=0))
        return replace(like, sim=sim, max_episode_steps=300, world_mode="reuse")  # one world: quick tests
    raise ValueError(f"env_preset: unknown preset {name!r}; known: default, fast, learned-fast, adaptation, evaluation, tiny, "
                     "tiny-fast, tiny-easy, tiny-evaluation, tiny-adaptation")

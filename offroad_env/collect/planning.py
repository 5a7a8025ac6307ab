"""What a collection and each of its episodes are built from (offroad_env/collect/collector.py).

:class:`CollectConfig`: the settings every episode of a collection shares (pinned in
``collection.json``); :class:`VehicleFamily`: the ranges the per-episode vehicle is drawn from;
:func:`plan_episode`: episode ``i``'s world seed, terrain-class mix, vehicle and the seeds of
its driver and sensor noise, all from ``SeedSequence([collection seed, i])``, so an episode can
be regenerated alone.
"""
from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass, field

import numpy as np

from offroad_env.sim.config import TERRAIN_CLASSES, SimConfig, VehicleConfig, sim_preset, with_overrides

from .driver import DriverConfig

DEFAULT_SECONDS = 90.0  # s of LiDAR frames per episode


@dataclass(frozen=True)
class VehicleFamily:
    """Ranges the per-episode vehicle is drawn from (uniform); other fields stay at the preset's."""

    mass: tuple[float, float] = (1500.0, 2600.0)  # kg
    stiffness_scale: tuple[float, float] = (0.7, 1.3)  # x preset suspension_stiffness (N/m)
    damping_scale: tuple[float, float] = (0.7, 1.3)  # x preset suspension_damping (N s/m)
    tyre_friction: tuple[float, float] = (0.8, 1.1)  # friction coefficient
    wheelbase: tuple[float, float] = (2.6, 3.1)  # m

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            lo, hi = getattr(self, f.name)
            if not (0 < lo <= hi and math.isfinite(hi)):
                raise ValueError(f"VehicleFamily.{f.name} must be (lo, hi) with 0 < lo <= hi, got {(lo, hi)}")

    def draw(self, rng: np.random.Generator, base: VehicleConfig) -> VehicleConfig:
        """``base`` with mass [kg], suspension stiffness / damping scales, tyre friction and
        wheelbase [m] drawn uniformly, in that order, from ``rng``."""
        u = lambda r: float(rng.uniform(*r))  # noqa: E731
        return with_overrides(base, {
            "mass": u(self.mass), "suspension_stiffness": base.suspension_stiffness * u(self.stiffness_scale),
            "suspension_damping": base.suspension_damping * u(self.damping_scale),
            "tyre_friction": u(self.tyre_friction), "wheelbase": u(self.wheelbase)})


@dataclass(frozen=True)
class CollectConfig:
    """Settings shared by every episode of a collection (pinned in ``collection.json``)."""

    preset: str = "default"  # simulator preset (offroad_env.sim.config.sim_preset)
    episode_seconds: float = DEFAULT_SECONDS  # s of LiDAR frames per episode (between lead-in and lead-out)
    frame_rate: float = 2.0  # Hz, LiDAR frames stored (the paper's windows: 8 frames over 8 s)
    lead_in: float = 3.0  # s driven (IMU and poses recorded, no frames) before the first frame
    lead_out: float = 3.0  # s driven (IMU and poses recorded, no frames) after the last frame
    control_dt: float = 0.1  # s, driver period (world.advance duration)
    seed: int = 0  # collection seed; episode i uses SeedSequence([seed, i])
    compression: str | None = None  # h5py filter for the clouds (None or "lzf")
    driver: DriverConfig = field(default_factory=DriverConfig)
    family: VehicleFamily = field(default_factory=VehicleFamily)

    def __post_init__(self) -> None:
        sim_preset(self.preset)  # raises ValueError naming the preset
        for name in ("episode_seconds", "frame_rate", "control_dt"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"CollectConfig.{name} must be a finite number > 0, got {v!r}")
        for name in ("lead_in", "lead_out"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ValueError(f"CollectConfig.{name} must be a finite number >= 0, got {v!r}")
        ratio = 1.0 / (self.frame_rate * self.control_dt)
        if abs(ratio - round(ratio)) > 1e-6 or round(ratio) < 1:
            raise ValueError(f"CollectConfig.frame_rate: 1/frame_rate ({1 / self.frame_rate} s) must be a "
                             f"multiple of control_dt ({self.control_dt} s)")
        if not (isinstance(self.seed, (int, np.integer)) and self.seed >= 0):
            raise ValueError(f"CollectConfig.seed must be an int >= 0, got {self.seed!r}")
        if self.compression not in (None, "lzf", "gzip"):
            raise ValueError(f"CollectConfig.compression must be None, 'lzf' or 'gzip', got {self.compression!r}")

    @property
    def total_seconds(self) -> float:
        """s simulated per full-length episode."""
        return self.lead_in + self.episode_seconds + self.lead_out

    def pinned(self) -> dict:
        """The settings a resumed collection must share (JSON-able). With the driver's excitation off
        its ``excitation*`` fields are left out, and with its stops off its ``stop*`` fields, so manifests
        written before those options existed still match."""
        d = json.loads(json.dumps(dataclasses.asdict(self)))
        for option, prefix in (("excitation", "excitation"), ("stops", "stop")):
            if not getattr(self.driver, option):
                d["driver"] = {k: v for k, v in d["driver"].items() if not k.startswith(prefix)}
        return d


@dataclass(frozen=True)
class EpisodePlan:
    """Everything an episode is built from, derived from (collection seed, index)."""

    index: int
    world_seed: int
    classes: tuple[str, ...]  # terrain classes laid along the course
    sim: SimConfig
    driver_seed: np.random.SeedSequence
    sensor_seed: np.random.SeedSequence


def episode_classes(index: int, rng: np.random.Generator) -> tuple[str, ...]:
    """Class mix of episode ``index``: even episodes one class, cycling through the four (so any
    8 consecutive episodes cover each class alone); odd episodes a random 2-4 class mix."""
    if index % 2 == 0:
        return (TERRAIN_CLASSES[(index // 2) % len(TERRAIN_CLASSES)],)
    k = int(rng.integers(2, len(TERRAIN_CLASSES) + 1))
    pick = sorted(rng.choice(len(TERRAIN_CLASSES), size=k, replace=False))
    return tuple(TERRAIN_CLASSES[i] for i in pick)


def plan_episode(cfg: CollectConfig, index: int, workers: int = 1) -> EpisodePlan:
    """Episode ``index``'s world seed, class mix and vehicle, from ``SeedSequence([cfg.seed, index])``."""
    plan_ss, driver_ss, sensor_ss = np.random.SeedSequence([int(cfg.seed), int(index)]).spawn(3)
    rng = np.random.default_rng(plan_ss)
    world_seed = int(rng.integers(0, 2**31 - 1))
    classes = episode_classes(index, rng)
    base = sim_preset(cfg.preset)
    vehicle = cfg.family.draw(rng, base.vehicle)
    sim = dataclasses.replace(base, vehicle=vehicle, num_threads=1 if workers > 1 else base.num_threads,
                              terrain=dataclasses.replace(base.terrain, classes=classes, scene="mixed"))
    return EpisodePlan(index, world_seed, classes, sim, driver_ss, sensor_ss)

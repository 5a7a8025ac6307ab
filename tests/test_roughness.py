"""The stationary ISO 8608-style ground roughness: its spectrum, its classes, and a ride that grows
with speed on the real pybullet vehicle."""
from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from offroad_env.sim.config import TerrainConfig, sim_preset
from offroad_env.sim.roughness import (ISO_8608_CLASSES, profile_spectrum_slope, profile_std, roughness_heights,
                                       unit_roughness_field)
from offroad_env.sim.terrain import plan_terrain
from offroad_env.sim.track import Course
from offroad_env.sim.vehicle import VehicleCommand
from offroad_env.sim.world import World
from traversability.labels import cost_from_imu


def test_profiles_have_the_iso_slope_and_unit_variance():
    for seed in range(3):
        u = unit_roughness_field(np.random.default_rng(seed), 256, 0.4, 0.8, 20.0)
        assert u.std() == pytest.approx(1.0, abs=1e-9)
        assert profile_spectrum_slope(u, 0.4, 0.8, 20.0) == pytest.approx(-2.0, abs=0.3)
    with pytest.raises(ValueError, match="two samples"):
        unit_roughness_field(np.random.default_rng(0), 64, 0.5, 0.8, 20.0)


def test_profile_std_is_the_band_integral_of_the_iso_psd():
    # sigma^2 = G_d(n0) n0^2 (1/n_min - 1/n_max); class D over 0.8-20 m: 14 mm
    assert profile_std(ISO_8608_CLASSES["D"], 0.8, 20.0) == pytest.approx(math.sqrt(1024e-6 * 0.01 * 19.2))
    assert profile_std(ISO_8608_CLASSES["E"], 0.8, 20.0) == pytest.approx(2 * profile_std(ISO_8608_CLASSES["D"], 0.8, 20.0))
    axis = (np.arange(128) - 63.5) * 0.4
    sigma = np.full((128, 128), 0.02)
    h = roughness_heights(np.random.default_rng(0), axis, sigma, 0.8, 20.0, blend=0.0)
    assert h.std() == pytest.approx(0.02, rel=1e-6)
    assert not roughness_heights(np.random.default_rng(0), axis, np.zeros((128, 128)), 0.8, 20.0, 3.0).any()


def _course_profile_std(classes: tuple[str, ...], scale: float = 1.0) -> float:
    cfg = sim_preset("default")
    terrain = replace(cfg.terrain, classes=classes, feature_density=0.0, undulation_amplitude=0.0, obstacle_count=0,
                      roughness_scale=scale)
    rng = np.random.default_rng(3)
    course = Course(cfg.course, rng)
    plan = plan_terrain(terrain, course, rng)
    return float(np.std(plan.base_height(course.points[:, 0], course.points[:, 1])))


def test_classes_are_ordered_and_the_scale_switches_roughness_off():
    rough, unpaved, road = (_course_profile_std((c,)) for c in ("rough", "unpaved", "profiled_road"))
    assert rough > 1.5 * unpaved > 1.5 * road > 0
    assert 0.01 < rough < 0.08  # ISO class E over 0.8-20 m: 28 mm
    assert _course_profile_std(("rough",), scale=0.0) < 1e-6
    with pytest.raises(ValueError, match="roughness_wavelengths"):
        TerrainConfig(roughness_wavelengths=(5.0, 1.0))


def test_the_ride_on_rough_ground_costs_more_at_speed():
    """The real vehicle straight over featureless class-E ground at 4 and 8 m/s: the eq. 1 cost of
    its IMU (middle of the run) grows with speed, as on real rough roads."""
    base = sim_preset("tiny")
    terrain = replace(base.terrain, classes=("rough",), feature_density=0.0, undulation_amplitude=0.0,
                      obstacle_count=0)
    cfg = replace(base, terrain=terrain)
    mean_cost = {}
    for speed in (4.0, 8.0):
        with World(cfg, seed=5) as world:
            rng = np.random.default_rng(0)
            imu = []
            for _ in range(int(round(28.0 / speed / 0.1))):
                imu.append(world.advance(VehicleCommand(0.0, speed), 0.1, rng).imu)
            _, c = cost_from_imu(np.concatenate(imu))
            mean_cost[speed] = float(np.mean(c[len(c) // 3: -len(c) // 6]))
    assert mean_cost[8.0] > 1.5 * mean_cost[4.0] > 0

"""Cost-map conventions (docs/INTERFACES.md) and the elevation / slope baselines."""
from __future__ import annotations

import math

import numpy as np
import pytest

from offroad_env.costmaps import (
    CostMap,
    CostMapProvider,
    CostMapSpec,
    ElevationCostConfig,
    ElevationGrid,
    ElevationGridConfig,
    ElevationProvider,
    SlopeProvider,
    available_providers,
    cell_centres,
    decode,
    encode,
    make_provider,
    register_provider,
    world_to_cell,
)
from offroad_env.costmaps import base as cm_base

SPEC = CostMapSpec()  # 64 x 64, 0.5 m


def lattice(half: float = 16.0, step: float = 0.1) -> np.ndarray:
    """Regular (x, y) lattice strictly inside cells (no point on a cell boundary)."""
    k = np.arange(-half + step / 2, half, step)
    xx, yy = np.meshgrid(k, k, indexing="ij")
    return np.c_[xx.ravel(), yy.ravel()]


def cloud_from(xy: np.ndarray, z: np.ndarray) -> np.ndarray:
    return np.c_[xy, z].astype(np.float32)


def to_vehicle(world_xyz: np.ndarray, pose: tuple[float, float, float]) -> np.ndarray:
    x, y, yaw = pose
    c, s = math.cos(yaw), math.sin(yaw)
    dx, dy = world_xyz[:, 0] - x, world_xyz[:, 1] - y
    return np.c_[c * dx + s * dy, -s * dx + c * dy, world_xyz[:, 2]].astype(np.float32)


def block_centroid(mask: np.ndarray) -> np.ndarray:
    return np.argwhere(mask).mean(axis=0)


# ---------------------------------------------------------------- spec, cells, encoding
def test_spec_validation_names_field():
    with pytest.raises(ValueError, match="size"):
        CostMapSpec(size=63)
    with pytest.raises(ValueError, match="resolution"):
        CostMapSpec(resolution=0.0)
    with pytest.raises(ValueError, match="cost_scale"):
        CostMapSpec(cost_scale=float("nan"))
    with pytest.raises(ValueError, match="std_scale"):
        CostMapSpec(std_scale=-1.0)
    assert SPEC.extent == pytest.approx(32.0)


def test_cell_convention_forward_up_left_left():
    c = cell_centres(SPEC)
    assert c.shape == (64, 64, 2)
    assert c[0, 0, 0] > 0 and c[0, 0, 1] > 0  # row 0 farthest forward, col 0 farthest left
    assert c[0, 0, 0] == pytest.approx(15.75) and c[63, 63, 1] == pytest.approx(-15.75)
    i, j, inside = world_to_cell(np.array([[5.0, 2.0], [5.1, 2.1], [-16.1, 0.0]]), SPEC)
    # x = +5 m forward -> row 21 (centre 5.25), y = +2 m left -> column 27 (centre 2.25)
    assert (i[0], j[0]) == (21, 27) and (i[1], j[1]) == (21, 27)
    assert inside.tolist() == [True, True, False]
    assert np.allclose(c[21, 27], [5.25, 2.25])
    ii, jj, _ = world_to_cell(c.reshape(-1, 2), SPEC)  # exact inverse on centres
    assert np.array_equal(ii.reshape(64, 64), np.repeat(np.arange(64)[:, None], 64, 1))
    assert np.array_equal(jj.reshape(64, 64), np.repeat(np.arange(64)[None, :], 64, 0))


def test_encode_decode_contract():
    spec = CostMapSpec(size=4, resolution=1.0, cost_scale=2.0, std_scale=0.5)
    mean = np.array([[0, 1, 2, 3]] * 4, dtype=np.float32)
    std = np.full((4, 4), 0.25, dtype=np.float32)
    known = np.ones((4, 4), dtype=bool)
    known[3] = False
    obs = encode(CostMap(mean, std, known), spec)
    assert obs.dtype == np.uint8 and obs.shape == (3, 4, 4)
    assert obs[0, 0].tolist() == [0, 128, 255, 255]  # round(255 * clip(m / 2, 0, 1))
    assert obs[1, 0, 0] == 128 and obs[2, 0, 0] == 255
    assert obs[0, 3].tolist() == [0] * 4 and obs[1, 3].tolist() == [255] * 4  # unknown
    assert obs[2, 3].tolist() == [0] * 4
    f = encode(CostMap(mean, std, known), spec, np.float32)
    assert f.dtype == np.float32 and np.allclose(f, obs / 255.0)
    back = decode(obs, spec)
    assert np.array_equal(back.known, known)
    assert np.allclose(back.mean[:3], np.clip(mean[:3], 0, 2), atol=2 / 255)
    assert np.allclose(back.std[3], 0.5)
    with pytest.raises(ValueError, match="dtype"):
        encode(CostMap(mean, std, known), spec, np.float64)
    with pytest.raises(ValueError, match="non-finite"):
        CostMap(mean * np.nan, std, known)


# ---------------------------------------------------------------- registry
def test_registry():
    assert {"elevation", "slope"} <= set(available_providers())
    with pytest.raises(ValueError, match="elevation.*slope"):
        make_provider("no_such_provider", SPEC)
    with pytest.raises(ValueError, match="already registered"):
        register_provider("elevation", lambda spec, **kw: SlopeProvider(spec))
    name = "test_tmp_slope"
    register_provider(name, lambda spec, **kw: SlopeProvider(spec, **kw))
    try:
        p = make_provider(name, CostMapSpec(size=16))
        assert isinstance(p, SlopeProvider) and p.spec.size == 16
    finally:
        cm_base._REGISTRY.pop(name)
    p = make_provider("elevation", SPEC, config=ElevationCostConfig(max_step=0.5))
    assert isinstance(p, CostMapProvider) and p.config.max_step == 0.5
    with pytest.raises(ValueError, match="step_window"):
        ElevationCostConfig(step_window=4)


def test_providers_declare_how_they_mark_obstacles():
    """Rule-based maps mark obstacles by a saturated mean, the privileged ones by std; the
    contract carries it with the raster's scales."""
    from offroad_env.costmaps import saturated_mean_is_obstacle

    assert saturated_mean_is_obstacle(make_provider("elevation", SPEC))
    assert saturated_mean_is_obstacle(make_provider("slope", SPEC))
    assert not saturated_mean_is_obstacle(make_provider("privileged", SPEC))
    assert not make_provider("fast", SPEC).contract.saturated_mean_is_obstacle
    c = make_provider("slope", SPEC).contract
    assert (c.resolution, c.size, c.cost_scale, c.std_scale, c.speeds) == (
        SPEC.resolution, SPEC.size, SPEC.cost_scale, SPEC.std_scale, ())

    class Undeclared(CostMapProvider):
        spec = SPEC

    class Bad(CostMapProvider):
        spec = SPEC
        saturated_mean_is_obstacle = "yes"

    assert saturated_mean_is_obstacle(Undeclared())  # the safe default: saturated = lethal
    assert Undeclared().contract.lethal_std is None  # the reader's own uncertainty threshold

    class TooUncertain(CostMapProvider):
        spec = SPEC
        lethal_std = 2.0 * SPEC.std_scale  # beyond what the std channel can hold

    with pytest.raises(ValueError, match="TooUncertain.lethal_std"):
        TooUncertain().contract
    assert Undeclared().info() is None  # the base's hooks are no-ops
    with pytest.raises(ValueError, match="Bad.saturated_mean_is_obstacle"):
        Bad().contract
    with pytest.raises(NotImplementedError):
        Undeclared().update(np.zeros((0, 3), np.float32), (0.0, 0.0, 0.0), 0.0)


def test_a_factory_must_return_a_provider():
    name = "_test_not_a_provider"
    cm_base.register_provider(name, lambda spec, **kw: object(), overwrite=True)
    try:
        with pytest.raises(TypeError, match=name):
            make_provider(name, SPEC)
    finally:
        cm_base._REGISTRY.pop(name)


@pytest.mark.parametrize("name", ["elevation", "slope"])
def test_inputs_rejected(name):
    p = make_provider(name, SPEC)
    p.reset(np.random.default_rng(0))
    good = np.zeros((10, 3), np.float32)
    bad = good.copy()
    bad[3, 2] = np.nan
    with pytest.raises(ValueError, match="non-finite"):
        p.update(bad, (0, 0, 0), 1.0)
    with pytest.raises(ValueError, match="shape"):
        p.update(good[:, :2], (0, 0, 0), 1.0)
    with pytest.raises(ValueError, match="pose"):
        p.update(good, (0, float("inf"), 0), 1.0)
    with pytest.raises(ValueError, match="speed"):
        p.update(good, (0, 0, 0), float("nan"))


# ---------------------------------------------------------------- elevation cost
def test_flat_low_step_high():
    rng = np.random.default_rng(1)
    xy = rng.uniform(-16, 16, (30000, 2))
    p = ElevationProvider(SPEC)
    p.reset(rng)
    flat = p.update(cloud_from(xy, rng.normal(0, 0.01, len(xy))), (0, 0, 0), 2.0)
    assert flat.known.mean() > 0.95
    assert np.median(flat.mean[flat.known]) < 0.12 and flat.mean[flat.known].max() < 0.3
    p.reset(rng)
    z = np.where(xy[:, 0] >= 5.0, 0.3, 0.0) + rng.normal(0, 0.01, len(xy))
    step = p.update(cloud_from(xy, z), (0, 0, 0), 2.0)
    rows = step.mean.mean(axis=1)  # x = 5 m is the boundary between rows 21 and 22
    assert rows[21] > 0.75 and rows[22] > 0.75
    far = np.r_[0:18, 26:64]
    assert rows[far].max() < 0.15


def test_feature_lands_in_expected_cell_with_rotation():
    pose = (10.0, -3.0, math.pi / 2)  # facing north: forward = +y world, left = -x world
    xy = lattice() + np.array(pose[:2])
    z = np.zeros(len(xy))
    # 0.5 m pillar filling the cell at vehicle (x=5.25, y=2.25) -> world (7.75, 2.25)
    inside = (np.abs(xy[:, 0] - 7.75) < 0.25) & (np.abs(xy[:, 1] - 2.25) < 0.25)
    z[inside] = 0.5
    p = ElevationProvider(SPEC)
    p.reset(np.random.default_rng(0))
    cm = p.update(to_vehicle(np.c_[xy, z], pose), pose, 0.0)
    hot = cm.mean > 0.9
    assert hot.sum() == 9  # the pillar and its 3x3 neighbours see the 0.5 m step
    assert np.allclose(block_centroid(hot), [21, 27])


def test_fusion_keeps_feature_in_world_place():
    p = ElevationProvider(SPEC)
    p.reset(np.random.default_rng(0))
    pose1 = (0.0, 0.0, 0.0)
    xy = lattice()
    z = np.where((np.abs(xy[:, 0] - 5.25) < 0.25) & (np.abs(xy[:, 1] - 2.25) < 0.25), 0.5, 0.0)
    p.update(cloud_from(xy, z), pose1, 0.0)
    pose2 = (2.0, 1.0, 0.3)
    # second sweep: only ground behind the new pose, the pillar is not seen again
    behind = lattice(6.0) - np.array([8.0, 0.0])
    cm = p.update(cloud_from(behind, np.zeros(len(behind))), pose2, 2.0)
    c, s = math.cos(0.3), math.sin(0.3)
    dx, dy = 5.25 - 2.0, 2.25 - 1.0
    expect_xy = np.array([[c * dx + s * dy, -s * dx + c * dy]])
    ei, ej, _ = world_to_cell(expect_xy, SPEC)
    hot = cm.mean > 0.9
    assert 7 <= hot.sum() <= 12  # 3x3 block, nearest resampling at 0.3 rad
    assert np.abs(block_centroid(hot) - [ei[0], ej[0]]).max() <= 0.6
    assert cm.known[ei[0], ej[0]]
    a, b, _ = p.grid.cell_index(np.array([5.25]), np.array([2.25]))
    assert p.grid.height[a[0], b[0]] == pytest.approx(0.5)


def test_kalman_fusion_process_noise_and_outlier_reset():
    cfg = ElevationGridConfig(sensor_std0=0.1, sensor_std_per_m=0.0, process_var_per_m=0.01)
    g = ElevationGrid(8, 1.0, cfg)
    pt = np.array([[1.5, 0.5, 0.2]], np.float32)  # one point, cell of world (1.5, 0.5)
    g.integrate(pt, (0.0, 0.0, 0.0))
    a, b, _ = g.cell_index(np.array([1.5]), np.array([0.5]))
    cell = (a[0], b[0])
    assert g.var[cell] == pytest.approx(0.01) and g.height[cell] == pytest.approx(0.2)
    g.integrate(pt + np.float32([0, 0, 0.1]), (0.0, 0.0, 0.0))  # 1 sigma: fused, not reset
    assert g.height[cell] == pytest.approx(0.25) and g.var[cell] == pytest.approx(0.005)
    g.integrate(np.zeros((0, 3), np.float32), (0.0, 3.0, 0.0))  # 3 m travelled: +0.03 m^2
    a, b, _ = g.cell_index(np.array([1.5]), np.array([0.5]))  # grid recentred (rolled)
    assert g.var[a[0], b[0]] == pytest.approx(0.035) and g.height[a[0], b[0]] == pytest.approx(0.25)
    g.integrate(np.array([[1.5, -2.5, 2.0]], np.float32), (0.0, 3.0, 0.0))  # far outlier
    assert g.height[a[0], b[0]] == pytest.approx(2.0) and g.var[a[0], b[0]] == pytest.approx(0.01)


def test_repeated_sweeps_lower_std_and_unknown_masked():
    spec = CostMapSpec(std_scale=2.0)
    p = ElevationProvider(spec)
    p.reset(np.random.default_rng(0))
    xy = lattice()
    xy = xy[xy[:, 0] > 0]  # only ahead of the vehicle
    cloud = cloud_from(xy, np.zeros(len(xy)))
    one = p.update(cloud, (0, 0, 0), 0.0)
    two = p.update(cloud, (0, 0, 0), 0.0)
    assert one.known[:32].all() and not one.known[32:].any()
    assert np.allclose(two.std[:32], one.std[:32] / math.sqrt(2), rtol=1e-5)  # s^2 halves
    assert np.all(one.std[32:] == 2.0) and np.all(one.mean[32:] == 0.0)
    obs = encode(one, spec)
    assert np.all(obs[1, 32:] == 255) and np.all(obs[2, 32:] == 0) and np.all(obs[2, :32] == 255)


# ---------------------------------------------------------------- slope vs elevation on a tilt
def test_tilted_plane_20deg():
    tilt = math.radians(20.0)
    dirn = np.array([math.cos(0.4), math.sin(0.4)])  # downhill direction not grid-aligned
    xy = lattice()
    z = math.tan(tilt) * (xy @ dirn)
    interior = np.s_[4:60, 4:60]
    slope = SlopeProvider(SPEC)
    slope.reset(np.random.default_rng(0))
    s = slope.update(cloud_from(xy, z), (0, 0, 0), 0.0)
    assert s.known[interior].all()
    assert np.median(s.mean[interior]) == pytest.approx(20 / 30, abs=0.01)
    # a random sparse, noisy sample of the same plane: the centroid-aware fit stays close
    rng = np.random.default_rng(2)
    xr = rng.uniform(-16, 16, (30000, 2))
    zr = math.tan(tilt) * (xr @ dirn) + rng.normal(0, 0.005, len(xr))
    slope.reset(rng)
    sr = slope.update(cloud_from(xr, zr), (0, 0, 0), 0.0)
    assert np.median(sr.mean[interior][sr.known[interior]]) == pytest.approx(20 / 30, abs=0.05)
    # the flat plane: slope cost ~ 0
    slope.reset(rng)
    f = slope.update(cloud_from(xy, np.zeros(len(xy))), (0, 0, 0), 0.0)
    assert f.mean[interior].max() < 1e-6
    # elevation on an x-aligned tilt reads the slope as a step of tan(20 deg) * res per cell
    elev = ElevationProvider(SPEC)
    elev.reset(rng)
    zx = math.tan(tilt) * xy[:, 0]
    e = elev.update(cloud_from(xy, zx), (0, 0, 0), 0.0)
    cfg = elev.config
    within = math.tan(tilt) * np.std(np.arange(0.05, 0.5, 0.1))  # lattice spread in a cell
    expect = cfg.w_step * math.tan(tilt) * 0.5 / cfg.max_step + cfg.w_spread * within / cfg.max_spread_std
    assert np.median(e.mean[interior]) == pytest.approx(expect, abs=0.01)


def test_slope_rough_terrain_costs_more_than_smooth():
    rng = np.random.default_rng(3)
    xy = lattice()
    smooth = SlopeProvider(SPEC)
    smooth.reset(rng)
    a = smooth.update(cloud_from(xy, 0.02 * xy[:, 0]), (0, 0, 0), 0.0)
    b = smooth.update(cloud_from(xy, 0.02 * xy[:, 0] + 0.15 * np.sin(3 * xy[:, 0]) *
                                 np.cos(3 * xy[:, 1])), (0, 0, 0), 0.0)
    assert np.median(b.mean) > np.median(a.mean) + 0.3

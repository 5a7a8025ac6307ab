"""Wavelet cost (paper eq. 1), BEV grid and label projection, checked against analytic signals."""
import math

import numpy as np
import pytest

from traversability.grid import BevGrid, grid_preset
from traversability.labels import (
    CostConfig,
    LabelConfig,
    OnlineCost,
    VehicleGeometry,
    cost_from_imu,
    frame_label_points,
    make_label_points,
    rasterise_labels,
    traversability_cost,
    wavelet_power,
    wheel_costs_from_imu,
    wheel_specific_force,
)

FS = 200.0
G = 9.81


def _t(duration: float, fs: float = FS) -> np.ndarray:
    return np.arange(0.0, duration, 1.0 / fs)


def _mid(x: np.ndarray, frac: float = 0.3) -> np.ndarray:
    k = int(x.shape[-1] * frac)
    return x[..., k:-k]


def test_grid_presets_and_cell_index():
    paper, cpu = grid_preset("paper"), grid_preset("cpu")
    assert paper.shape == (256, 256) and cpu.shape == (128, 128)
    i, j, v = paper.cell_index(np.array([[0.1, -25.5], [51.1, 25.5], [51.2, 0.0], [-0.01, 0.0], [np.nan, 0]]))
    assert v.tolist() == [True, True, False, False, False]
    assert (i[0], j[0], i[1], j[1]) == (0, 0, 255, 255)
    with pytest.raises(ValueError, match="resolution"):
        BevGrid(0, 10, 0, 10, 0.3)
    with pytest.raises(ValueError, match="x_max"):
        BevGrid(1, 0, 0, 1, 0.1)
    with pytest.raises(ValueError):
        grid_preset("nope")


def test_constant_signal_costs_nothing():
    c = traversability_cost(np.full(_t(40).size, G), FS)
    assert np.max(np.abs(c)) < 1e-9


def test_cost_scales_with_amplitude_squared():
    t = _t(40)
    base = np.sin(2 * np.pi * 1.0 * t) + 0.3 * np.sin(2 * np.pi * 3.7 * t)
    c1 = _mid(traversability_cost(G + base, FS))
    c3 = _mid(traversability_cost(G + 3 * base, FS))
    np.testing.assert_allclose(c3, 9 * c1, rtol=1e-6)
    assert c1.mean() > 0.1


@pytest.mark.parametrize("n", range(6))
def test_sinusoid_power_peaks_at_its_scale(n):
    cfg = CostConfig()
    f = cfg.frequencies[n]
    t = _t(max(40.0, 12 / f))
    power = _mid(wavelet_power(G + np.sin(2 * np.pi * f * t), FS, cfg))
    rectified = power / cfg.rectifier(FS)[:, None]
    assert int(np.argmax(rectified.mean(axis=1))) == n
    # the scale rectification made exact: a unit sine costs 1.0 at its own scale, at every scale,
    # and (phase-free power) at every instant
    assert rectified[n].mean() == pytest.approx(1.0, abs=0.03)
    assert rectified[n].std() < 0.03 * rectified[n].mean()
    # the total over the scales is the same for every f_n up to the edge scales' missing neighbour
    total = _mid(traversability_cost(G + np.sin(2 * np.pi * f * t), FS, cfg)).mean()
    assert 0.97 <= total < 1.3


def test_real_morlet_power_swings_with_the_phase():
    """The old labels' wavelet ('morl') is real: its power of a steady sine oscillates at twice the
    sine's frequency; the default complex Morlet's does not."""
    t = _t(40)
    x = G + np.sin(2 * np.pi * 1.28 * t)
    ripple = {}
    for w in ("morl", "cmor0.5-1.0"):
        c = _mid(traversability_cost(x, FS, CostConfig(wavelet=w)))
        ripple[w] = c.std() / c.mean()
    assert ripple["morl"] > 0.3 and ripple["cmor0.5-1.0"] < 0.03
    with pytest.raises(ValueError, match="wavelet"):
        CostConfig(wavelet="db4")


def test_phase_free_cost_follows_a_smooth_envelope():
    """An amplitude-modulated 2.56 Hz vibration (envelope period 8 s): the cost tracks A(t)^2
    (correlation > 0.98, never the zeros of |w|^2 of a real wavelet)."""
    t = _t(60)
    env = 1.0 + 0.8 * np.sin(2 * np.pi * t / 8.0)
    c = _mid(traversability_cost(G + env * np.sin(2 * np.pi * 2.56 * t), FS))
    e2 = _mid(env**2)
    assert np.corrcoef(c, e2)[0, 1] > 0.98
    assert c.min() > 0.5 * e2.min()
    real = _mid(traversability_cost(G + env * np.sin(2 * np.pi * 2.56 * t), FS, CostConfig(wavelet="morl")))
    assert np.corrcoef(real, e2)[0, 1] < np.corrcoef(c, e2)[0, 1] - 0.05


def _bump_drive(speed: float, duration: float = 30.0) -> np.ndarray:
    """a_z of a rigid vehicle crossing Gaussian bumps (h 5 cm, sigma 0.25 m, every 6 m)."""
    t = _t(duration)
    x = speed * t
    h, sig, spacing = 0.05, 0.25, 6.0
    u = (x % spacing) - spacing / 2
    # z(x) = h exp(-u^2 / 2 sig^2); a_z = v^2 z''(x) for constant speed
    zpp = h * np.exp(-(u**2) / (2 * sig**2)) * (u**2 / sig**4 - 1 / sig**2)
    return G + speed**2 * zpp


def test_bump_train_costs_more_when_driven_faster():
    slow = _mid(traversability_cost(_bump_drive(2.0), FS)).mean()
    fast = _mid(traversability_cost(_bump_drive(4.0), FS)).mean()
    assert slow > 0
    assert fast > 3 * slow


def test_rectification_options_as_documented():
    t = _t(60)
    und, bumps = G + np.sin(2 * np.pi * 0.6 * t), G + np.sin(2 * np.pi * 2.5 * t)
    ratio = {}
    for rect in ("scale", "frequency"):
        cfg = CostConfig(rectification=rect)
        ratio[rect] = _mid(traversability_cost(und, FS, cfg)).mean() / _mid(traversability_cost(bumps, FS, cfg)).mean()
    assert 0.7 < ratio["scale"] < 1.4
    assert ratio["frequency"] > 8
    # "scale" is independent of the sampling rate, "frequency" grows with it
    for rect, expect in (("scale", 1.0), ("frequency", 2.0)):
        cfg = CostConfig(rectification=rect)
        lo = _mid(traversability_cost(G + np.sin(2 * np.pi * 1.3 * _t(40, 200)), 200, cfg)).mean()
        hi = _mid(traversability_cost(G + np.sin(2 * np.pi * 1.3 * _t(40, 400)), 400, cfg)).mean()
        assert hi / lo == pytest.approx(expect, rel=0.05)
    with pytest.raises(ValueError, match="rectification"):
        CostConfig(rectification="none")


def test_rejects_bad_input():
    a = np.full(1000, G)
    a[10] = np.nan
    with pytest.raises(ValueError, match="non-finite"):
        traversability_cost(a, FS)
    with pytest.raises(ValueError, match="rate_hz"):
        traversability_cost(np.full(1000, G), 50.0)
    imu = np.zeros((100, 7))
    imu[:, 0] = np.arange(100) / FS
    imu[5, 3] = np.inf
    with pytest.raises(ValueError, match="non-finite"):
        cost_from_imu(imu)


def test_online_cost_matches_batch_away_from_the_edge():
    t = _t(40)
    a = _bump_drive(3.0, 40.0)
    imu = np.zeros((t.size, 7))
    imu[:, 0], imu[:, 3] = t, a
    _, batch = cost_from_imu(imu)
    online = OnlineCost(FS, buffer_s=40.0)
    for k in range(0, t.size, 500):
        online.push(imu[k : k + 500])
    tt, c = online.recent(window_s=5.0, settle_s=15.0)
    sel = (t > t[-1] - 20.0) & (t <= t[-1] - 15.0)
    np.testing.assert_allclose(c, batch[sel], rtol=1e-9)
    assert tt.size == sel.sum() > 0
    with pytest.raises(ValueError, match="increasing"):
        online.push(imu[:1])


def test_projection_onto_wheel_patches():
    """Straight drive along +x at 5 m/s with a cost spike at t = 4 s: the frame at t = 0 sees it
    under the four wheels at x = 20 +- 1.45 m, y = +-0.825 m, and nowhere between the wheels."""
    grid = BevGrid(0.0, 51.2, -25.6, 25.6, 0.2)
    traj_t = np.arange(0, 10.0, 0.01)
    pose = np.zeros((traj_t.size, 6))
    pose[:, 0] = 5.0 * traj_t
    cost_t = np.arange(0, 10.0, 1 / FS)
    cost = np.where(np.abs(cost_t - 4.0) < 0.01, 7.0, 0.0)
    veh = VehicleGeometry()
    labels = make_label_points(traj_t, pose, cost_t, cost, veh, LabelConfig(attribution="all"))
    np.testing.assert_allclose(labels.speed, 5.0, rtol=1e-6)
    pts = frame_label_points(labels, pose[0], 0.0, 10.0)
    c, m = rasterise_labels(pts, grid)
    hot = np.argwhere(c > 1.0)
    xs = grid.x_min + (hot[:, 0] + 0.5) * 0.2
    ys = grid.y_min + (hot[:, 1] + 0.5) * 0.2
    assert set(np.round(np.abs(ys[np.abs(ys) > 0]), 1)) <= {0.7, 0.9}
    for wx in (20 - 1.45, 20 + 1.45):
        for wy in (-0.825, 0.825):
            assert np.any((np.abs(xs - wx) < 0.4) & (np.abs(ys - wy) < 0.3))
    _, jc, _ = grid.cell_index(np.array([[10.0, 0.0]]))
    assert not m[:, jc[0]].any()  # between the wheels: never driven over
    assert m.sum() < 0.05 * m.size
    # a yawed frame: vehicle at (100, 50) facing +y sees a point 3 m ahead at x = 3
    from traversability.labels import world_to_vehicle

    v = world_to_vehicle(np.array([[100.0, 53.0]]), np.array([100.0, 50.0, 0, 0, 0, math.pi / 2]))
    np.testing.assert_allclose(v, [[3.0, 0.0]], atol=1e-12)


def _straight_drive_over_a_bump():
    """A 12 s drive along +x at 5 m/s; the reference point's times when the front and the rear
    axle meet a feature at x = 20 m."""
    grid = BevGrid(0.0, 51.2, -25.6, 25.6, 0.2)
    veh = VehicleGeometry()
    traj_t = np.arange(0, 12.0, 0.01)
    pose = np.zeros((traj_t.size, 6))
    pose[:, 0] = 5.0 * traj_t
    cost_t = np.arange(0, 12.0, 1 / FS)
    t_front, t_rear = (20.0 - veh.wheelbase / 2) / 5.0, (20.0 + veh.wheelbase / 2) / 5.0
    return grid, veh, traj_t, pose, cost_t, t_front, t_rear


def test_axle_attribution_puts_an_impact_under_the_axle_that_met_it():
    """A straight drive at 5 m/s over one bump at x = 20 m: the IMU feels the front axle meet it
    (reference point at 20 - L/2) and, L / v later, the rear axle (reference at 20 + L/2). With
    "all" each impact is also put one wheelbase away (ghosts at 20 -+ L); "axle_min" keeps the cost
    at the bump only."""
    grid, veh, traj_t, pose, cost_t, t_front, t_rear = _straight_drive_over_a_bump()
    cost = 0.05 + 8.0 * (np.exp(-((cost_t - t_front) / 0.08) ** 2) + 0.7 * np.exp(-((cost_t - t_rear) / 0.08) ** 2))
    along = {}
    for mode in ("all", "axle_min"):
        lab = make_label_points(traj_t, pose, cost_t, cost, veh, LabelConfig(attribution=mode))
        c, m = rasterise_labels(frame_label_points(lab, pose[0], 0.0, 12.0), grid)
        _, j, _ = grid.cell_index(np.array([[0.0, veh.track / 2]]))
        xs = grid.x_min + (np.arange(grid.H) + 0.5) * grid.resolution
        row = c[:, j[0]]
        along[mode] = lambda x0, row=row, xs=xs, m=m[:, j[0]]: float(row[(np.abs(xs - x0) < 0.3) & m].max())
    for mode in ("all", "axle_min"):
        assert along[mode](20.0) > 4.0  # the bump is labelled in both
    for ghost in (20.0 - veh.wheelbase, 20.0 + veh.wheelbase):
        assert along["all"](ghost) > 2.5  # a wheelbase away: the old attribution's ghost
        assert along["axle_min"](ghost) < 0.5  # gone
    with pytest.raises(ValueError, match="attribution"):
        LabelConfig(attribution="front")


def _imu(t: np.ndarray, fz: np.ndarray, wx: np.ndarray, wy: np.ndarray) -> np.ndarray:
    z = np.zeros_like(t)
    return np.stack([t, z, z, fz, wx, wy, z], axis=1)


def test_wheel_specific_force_tells_roll_and_pitch_apart():
    """Rigid-body transfer from the IMU to the points above the wheels: a pure 2 Hz roll rocking
    (gyro x = A sin) moves the left corners against the right ones by alpha_x * track / 2, a pure
    pitch the front against the rear, and a pure heave moves all four alike. A gyro bias changes
    nothing."""
    rate, f, amp = 100.0, 2.0, 0.05
    t = _t(30.0, rate)
    w = amp * np.sin(2 * np.pi * f * t)
    alpha = amp * 2 * np.pi * f * np.cos(2 * np.pi * f * t)
    zero = np.zeros_like(t)
    wb, tr = 2.9, 1.65
    roll = wheel_specific_force(_imu(t, G + zero, w + 0.01, zero), wb, tr)  # FL FR RL RR, biased gyro
    tol = 5e-3 * amp * 2 * np.pi * f * wb / 2  # central differences at 100 Hz: -0.26 % at 2 Hz
    np.testing.assert_allclose(_mid(roll[0] - G), _mid(alpha * tr / 2), atol=tol)
    np.testing.assert_allclose(_mid(roll[1] - G), _mid(-alpha * tr / 2), atol=tol)
    np.testing.assert_allclose(roll[0], roll[2]) and np.testing.assert_allclose(roll[1], roll[3])
    pitch = wheel_specific_force(_imu(t, G + zero, zero, w), wb, tr)  # nose down: front z falls
    np.testing.assert_allclose(_mid(pitch[0] - G), _mid(-alpha * wb / 2), atol=tol)
    np.testing.assert_allclose(pitch[0], pitch[1]) and np.testing.assert_allclose(pitch[2], -pitch[0] + 2 * G)
    heave = G + 0.5 * np.sin(2 * np.pi * f * t)
    _, at_wheels = wheel_costs_from_imu(_imu(t, heave, zero, zero), wb, tr)
    _, at_imu = cost_from_imu(_imu(t, heave, zero, zero))
    assert at_wheels.shape == (4, t.size)
    for k in range(4):
        np.testing.assert_allclose(at_wheels[k], at_imu)
    _, rocking = wheel_costs_from_imu(_imu(t, G + zero, w, zero), wb, tr)
    _, centre = cost_from_imu(_imu(t, G + zero, w, zero))
    assert np.median(_mid(centre)) < 1e-6 * np.median(_mid(rocking[0]))  # the IMU's own z feels nothing
    np.testing.assert_allclose(_mid(rocking[0]), _mid(rocking[1]), rtol=1e-6)  # equal power, opposite phase
    with pytest.raises(ValueError, match="imu"):
        wheel_costs_from_imu(np.zeros((10, 6)), wb, tr)
    with pytest.raises(ValueError, match="wheelbase"):
        wheel_costs_from_imu(_imu(t, heave, zero, zero), 0.0, tr)


def test_wheel_costs_land_on_the_wheel_that_met_the_bump():
    """A straight drive at 5 m/s over a bump under the left wheels only (x = 20 m): the left front
    corner feels it when the front axle is there, the left rear one a wheelbase later, the right
    corners a fifth of it (the body's roll). Labels from the four corner costs put the impact on
    the left track at the bump; the right track and the ghosts a wheelbase away stay low."""
    grid, veh, traj_t, pose, cost_t, t_front, t_rear = _straight_drive_over_a_bump()
    pulse = lambda t0: 8.0 * np.exp(-((cost_t - t0) / 0.08) ** 2)  # noqa: E731
    left = 0.05 + pulse(t_front) + 0.7 * pulse(t_rear)
    right = 0.05 + 0.2 * (pulse(t_front) + 0.7 * pulse(t_rear))
    corners = np.stack([left, right, left, right])  # FL FR RL RR
    lab = make_label_points(traj_t, pose, cost_t, corners, veh, LabelConfig(cost_at="wheels"))
    c, m = rasterise_labels(frame_label_points(lab, pose[0], 0.0, 12.0), grid)
    xs = grid.x_min + (np.arange(grid.H) + 0.5) * grid.resolution

    def peak(x0: float, y: float) -> float:
        _, j, _ = grid.cell_index(np.array([[0.0, y]]))
        sel = (np.abs(xs - x0) < 0.3) & m[:, j[0]]
        return float(c[sel, j[0]].max())

    assert peak(20.0, veh.track / 2) > 4.0
    assert peak(20.0, -veh.track / 2) < 0.3 * peak(20.0, veh.track / 2)
    for ghost in (20.0 - veh.wheelbase, 20.0 + veh.wheelbase):
        assert peak(ghost, veh.track / 2) < 0.5
    with pytest.raises(ValueError, match="shape"):
        make_label_points(traj_t, pose, cost_t, corners[:3], veh)
    with pytest.raises(ValueError, match="cost_at"):
        LabelConfig(cost_at="chassis")


def test_rasterise_mean_and_mask():
    grid = BevGrid(0.0, 2.0, -1.0, 1.0, 0.5)
    pts = np.array([[0.1, -0.9, 1.0], [0.2, -0.8, 3.0], [1.9, 0.9, 5.0], [3.0, 0.0, 9.0]], np.float32)
    c, m = rasterise_labels(pts, grid)
    assert c.dtype == np.float32 and m.dtype == bool and c.shape == (4, 4)
    assert c[0, 0] == pytest.approx(2.0) and c[3, 3] == pytest.approx(5.0)
    assert m.sum() == 2
    with pytest.raises(ValueError):
        rasterise_labels(np.array([[np.nan, 0, 1]]), grid)

import math

import numpy as np
import pytest
import torch

from controllers.costs import CostConfig, RunningCost
from controllers.dynamics.bicycle import KinematicBicycle
from controllers.smppi import MPPI, SMPPI, SMPPIConfig
from controllers.smppi_controller import ControllerConfig, SMPPIController
from controllers.toy_course import ToyCourse, run_closed_loop

SMALL_MAP = dict(map_shape=(100, 100), map_resolution=0.8)


def _controller(seed: int, lifted: bool = True, ancillary: bool = True, **kw) -> SMPPIController:
    sc = SMPPIConfig.fast(lifted=lifted, noise_sigma=(1.6, 0.4) if lifted else (0.1, 0.05), **kw)
    cfg = ControllerConfig(smppi=sc, cost=CostConfig(map_resolution=SMALL_MAP["map_resolution"]),
                           ancillary_speeds=ControllerConfig.ancillary_speeds if ancillary else ())
    return SMPPIController(cfg, KinematicBicycle(), generator=torch.Generator().manual_seed(seed))


def test_smppi_steers_kinematic_model_to_goal():
    model = KinematicBicycle()
    ctl = SMPPI(SMPPIConfig.fast(), model, generator=torch.Generator().manual_seed(0))
    goal = torch.tensor([20.0, 8.0])
    x = torch.tensor([0.0, 0.0, 0.0, 0.0])
    best = math.inf
    for _ in range(60):
        # costs are computed in the vehicle frame of the current state
        c, s = math.cos(float(x[2])), math.sin(float(x[2]))
        d = goal - x[:2]
        g_local = torch.tensor([c * d[0] + s * d[1], -s * d[0] + c * d[1]])
        cost = lambda st: (st[..., :2] - g_local).norm(dim=-1).sum(0)  # noqa: E731
        a = ctl.command(torch.tensor([0.0, 0.0, 0.0, float(x[3])]), cost)
        x, _ = model.step(x.unsqueeze(0), a.unsqueeze(0))
        x = x[0]
        best = min(best, float((x[:2] - goal).norm()))
    assert best < 1.5


def test_bounds_respected_in_closed_loop():
    ctl = _controller(0)
    res = run_closed_loop(ctl, ToyCourse.s_curve(**SMALL_MAP), 30)
    c = ctl.config.smppi
    assert np.all(np.abs(res.actions) <= 1.0 + 1e-6)
    da = np.diff(np.vstack([np.zeros((1, 2)), res.actions]), axis=0)
    assert np.all(da <= np.array(c.derivative_max) * c.dt + 1e-5)
    assert np.all(da >= np.array(c.derivative_min) * c.dt - 1e-5)
    A = ctl.optimizer.last_states
    assert A is not None and torch.isfinite(A).all()


def test_smppi_smoother_than_mppi_at_comparable_cost():
    course = ToyCourse.straight_with_blob(**SMALL_MAP)
    stats = {True: [], False: []}
    for seed in range(3):
        for lifted in (True, False):
            # the optimisers alone: the ancillary pure-pursuit candidates would smooth both
            res = run_closed_loop(_controller(seed, lifted, ancillary=False), course, 45)
            stats[lifted].append((np.abs(np.diff(res.actions, axis=0)).mean(), res.stage_costs.mean(),
                                  res.max_blob_cost))
    s, m = np.array(stats[True]), np.array(stats[False])
    assert s[:, 0].mean() < 0.5 * m[:, 0].mean()  # smoother
    assert s[:, 1].mean() < m[:, 1].mean() + 0.1  # comparable running cost per step
    assert s[:, 2].max() < 0.5  # and it still avoids the blob


@pytest.mark.parametrize("bad", [math.inf, math.nan])
def test_non_finite_costs_fall_back_without_nan(bad):
    model = KinematicBicycle()
    for lifted in (True, False):
        ctl = (SMPPI if lifted else MPPI)(SMPPIConfig.fast(), model, generator=torch.Generator().manual_seed(0))
        good = lambda st: st[..., 3].sub(8.0).square().sum(0)  # noqa: E731
        s0 = torch.tensor([0.0, 0.0, 0.0, 5.0])
        for _ in range(3):
            ctl.command(s0, good)
        expected = ctl.A[0].clone()  # the shifted nominal
        a = ctl.command(s0, lambda st: torch.full(st.shape[1:2], bad))
        assert torch.isfinite(a).all() and ctl.fallback_count == 1
        assert torch.allclose(a, expected.clamp(-1, 1), atol=1e-6) or lifted  # lifted re-integrates
        a = ctl.command(s0, lambda st: torch.full(st.shape[1:2], bad))
        assert torch.isfinite(a).all() and ctl.fallback_count == 2


def test_partially_nan_costs_are_ignored():
    ctl = SMPPI(SMPPIConfig.fast(), KinematicBicycle(), generator=torch.Generator().manual_seed(0))

    def cost(st):
        c = st[..., 3].sub(8.0).square().sum(0)
        c[::2] = math.nan
        return c
    a = ctl.command(torch.tensor([0.0, 0.0, 0.0, 5.0]), cost)
    assert torch.isfinite(a).all() and ctl.fallback_count == 0
    assert float(ctl.last_weights[::2].sum()) == 0.0


@pytest.mark.parametrize("cls,field,kw", [
    (SMPPIConfig, "num_samples", {"num_samples": 0}), (SMPPIConfig, "lambda_", {"lambda_": -1.0}),
    (SMPPIConfig, "noise_sigma", {"noise_sigma": (1.6, -0.4)}), (SMPPIConfig, "fallback", {"fallback": "x"}),
    (SMPPIConfig, "derivative_min", {"derivative_min": (5.0, -2.0)}),
    (CostConfig, "map_resolution", {"map_resolution": 0.0}), (CostConfig, "alpha_track", {"alpha_track": -1.0}),
    (ControllerConfig, "history", {"history": 0})])
def test_bad_config_names_field(cls, field, kw):
    with pytest.raises(ValueError, match=field):
        cls(**kw)


def test_cost_cell_convention_and_terms():
    H, W, res = 20, 30, 0.5
    cm = torch.zeros(3, H, W)
    cm[2] = 1.0  # every cell observed
    cm[0, 3, 20] = 0.8  # cell (3, 20): x = (10 - 3.5) 0.5 = 3.25, y = (15 - 20.5) 0.5 = -2.75
    path = torch.tensor([[0.0, 0.0], [1.0, 0.0]])
    rc = RunningCost(CostConfig(map_resolution=res), cm, path, half_width=4.0, target_speed=5.0)
    q = rc(torch.tensor([[3.25, -2.75, 0.0, 5.0], [3.25, 2.75, 0.0, 5.0], [3.25, -2.75, 0.0, 0.0],
                         [2.0, 4.5, 0.0, 5.0], [6.0, 0.0, 0.0, 5.0], [math.nan, 0.0, 0.0, 5.0]]))
    assert q[0] == pytest.approx(8.0, abs=1e-4)  # Stable = 0.8 -> 0.8 alpha2
    assert q[1] == pytest.approx(0.0, abs=1e-4)
    assert q[2] == pytest.approx(9.0, abs=1e-4)  # + Speed = 1
    assert q[3] >= 10000.0  # off course (|y| > half-width)
    assert q[4] >= 10000.0  # off the map (x > H/2 res = 5 m)
    assert not torch.isfinite(q[5])
    cm[1, 10, 15] = 1.0  # uncertain cell at x = -0.25, y = -0.25
    rc = RunningCost(CostConfig(map_resolution=res), cm, path, half_width=4.0, target_speed=5.0)
    assert rc(torch.tensor([-0.25, -0.25, 0.0, 5.0])) >= 10000.0
    cm[0, 3, 20] = 1.0  # saturated mean cost = obstacle (obstacle_threshold = cost_scale)
    rc = RunningCost(CostConfig(map_resolution=res), cm, path, half_width=4.0, target_speed=5.0)
    assert rc(torch.tensor([3.25, -2.75, 0.0, 5.0])) >= 10000.0
    assert rc(torch.tensor([3.25, -1.75, 0.0, 5.0])) >= 10000.0  # inflated by 1.2 m
    assert rc(torch.tensor([3.25, -0.75, 0.0, 5.0])) < 10000.0  # 2 m away: free


def test_footprint_points_keep_the_chassis_off_lethal_cells():
    """With the chassis's three points: the front of the 4.8 m chassis reaches 2.4 m ahead of its
    centre, so a centre 2 m short of an obstacle, heading at it, is a collision; the same centre
    heading across it is not, nor is it for the default point vehicle (footprint_offsets=(0.0,))."""
    H, W, res = 20, 30, 0.5
    cm = torch.zeros(3, H, W)
    cm[2] = 1.0
    cm[0, 8, 20] = 1.0  # obstacle at x = 0.75, y = -2.75 (saturated mean)
    path = torch.tensor([[0.0, 0.0], [1.0, 0.0]])
    states = torch.tensor([[-1.25, -2.75, 0.0, 5.0],  # 2 m short, heading at it
                           [-1.25, -2.75, math.pi / 2, 5.0],  # the same centre, heading across
                           [2.75, -2.75, math.pi, 5.0],  # 2 m beyond, heading back at it
                           [-1.25, -2.75, math.pi, 5.0]])  # 2 m short, its rear towards it
    chassis = CostConfig(map_resolution=res, footprint_offsets=(-1.6, 0.0, 1.6))
    q = RunningCost(chassis, cm, path, half_width=4.0, target_speed=5.0)(states)
    assert (q[0] >= 10000.0) and (q[2] >= 10000.0)
    assert q[1] < 10000.0
    assert q[3] >= 10000.0  # the rear point is checked as well (the chassis is symmetric)
    point = CostConfig(map_resolution=res)  # the default: the position alone
    assert point.footprint_offsets == (0.0,)
    assert (RunningCost(point, cm, path, half_width=4.0, target_speed=5.0)(states) < 10000.0).all()
    # (T, K, 4) rollouts give the per-state costs of the flat call, in the same order
    roll = states.view(2, 2, 4)
    rc = RunningCost(chassis, cm, path, half_width=4.0, target_speed=5.0)
    assert torch.allclose(rc(roll).reshape(-1), q)
    with pytest.raises(ValueError, match="footprint_offsets"):
        CostConfig(footprint_offsets=(1.0,))


def test_track_edge_ramp_and_total_over_layouts():
    H, W, res = 40, 40, 0.5
    cm = torch.zeros(3, H, W)
    cm[2] = 1.0
    path = torch.tensor([[-20.0, 0.0], [20.0, 0.0]])  # distance = |y| all over the map
    cfg = CostConfig(map_resolution=res, track_edge_ramp=0.5, obstacle_inflation=0.0, alpha_speed=0.0)
    rc = RunningCost(cfg, cm, path, half_width=4.0, target_speed=5.0)
    y = torch.tensor([0.0, 3.0, 3.6, 3.75, 3.9, 4.2])
    q = rc(torch.stack((torch.zeros(6), y, torch.zeros(6), torch.full((6,), 5.0)), -1)) / cfg.alpha_track
    assert q[0] == pytest.approx(0.0, abs=1e-4) and q[1] == pytest.approx(0.0, abs=1e-4)
    assert q[2] == pytest.approx(0.2, abs=0.05)  # 0.4 m inside the edge: 1 - 0.4 / 0.5
    assert q[3] == pytest.approx(0.5, abs=0.05)
    assert q[4] == pytest.approx(0.8, abs=0.05)
    assert q[5] == pytest.approx(1.0, abs=1e-4)  # off course
    # total() over (T, K, 4) is the same for an interleaved tensor and a planar (T, 4, K) view,
    # and a non-finite position at any step makes the sample's total non-finite
    g = torch.Generator().manual_seed(0)
    planar = torch.rand(6, 4, 9, generator=g) * torch.tensor([8.0, 8.0, 1.0, 6.0]).view(1, 4, 1) - \
        torch.tensor([4.0, 4.0, 0.0, 0.0]).view(1, 4, 1)
    planar = torch.cumsum(planar * 0.2, 0)  # integrated positions, like every rollout here
    view = planar.transpose(1, 2)
    assert torch.allclose(rc.total(view), rc.total(view.contiguous()), atol=1e-4)
    bad = planar.clone()
    bad[2, 0, 4] = math.nan
    bad = torch.cumsum(torch.diff(bad, dim=0, prepend=torch.zeros(1, 4, 9)), 0).transpose(1, 2)
    tot = rc.total(bad)
    assert not torch.isfinite(tot[4]) and torch.isfinite(tot[torch.arange(9) != 4]).all()


def test_lateral_acceleration_limit_costs_a_track_step_per_step_over_it():
    """A 10 m circle (yaw rate v / 10) at 5 m/s holds 2.5 m/s^2, at 9 m/s 8.1: with a 5 m/s^2
    limit only the fast rollout pays, alpha_track for each of its steps after the first; the
    wrap of the yaw at +-pi changes nothing, and the default (no limit) charges neither."""
    cm = torch.zeros(3, 80, 80)
    cm[2] = 1.0
    path = torch.tensor([[-20.0, 0.0], [20.0, 0.0]])
    T, dt, radius = 6, 0.1, 10.0
    def circle(v: float, yaw0: float = 0.0) -> torch.Tensor:
        yaw = yaw0 + torch.arange(T) * v * dt / radius
        yaw = torch.remainder(yaw + math.pi, 2 * math.pi) - math.pi
        return torch.stack((torch.zeros(T), torch.zeros(T), yaw, torch.full((T,), v)), -1)
    states = torch.stack((circle(5.0), circle(9.0), circle(9.0, yaw0=math.pi - 0.05)), 1)  # (T, 3, 4)
    free = CostConfig(map_resolution=0.5, alpha_speed=0.0)
    limited = CostConfig(map_resolution=0.5, alpha_speed=0.0, lateral_accel_limit=5.0)
    base = RunningCost(free, cm, path, half_width=4.0, target_speed=5.0).total(states)
    got = RunningCost(limited, cm, path, half_width=4.0, target_speed=5.0).total(states) - base
    assert got[0] == pytest.approx(0.0) and got[1] == pytest.approx((T - 1) * limited.alpha_track)
    assert got[2] == pytest.approx(got[1])
    with pytest.raises(ValueError, match="lateral_accel_limit"):
        CostConfig(lateral_accel_limit=0.0)
    with pytest.raises(ValueError, match="control_period"):
        ControllerConfig(smppi=SMPPIConfig(dt=0.05), cost=limited)


def test_unknown_cells_cost_but_are_not_lethal():
    cm = torch.zeros(3, 20, 30)
    cm[1] = 1.0  # unknown cells carry maximal std (docs/INTERFACES.md) ...
    cm[2] = 0.0  # ... and mask 0
    path = torch.tensor([[0.0, 0.0], [1.0, 0.0]])
    cfg = CostConfig(map_resolution=0.5)
    q = RunningCost(cfg, cm, path, half_width=4.0, target_speed=5.0)(torch.tensor([2.0, 0.0, 0.0, 5.0]))
    assert q == pytest.approx(cfg.unknown_cost * cfg.alpha_stable, abs=1e-4)
    strict = CostConfig(map_resolution=0.5, unknown_is_track=True)
    assert RunningCost(strict, cm, path, 4.0, 5.0)(torch.tensor([2.0, 0.0, 0.0, 5.0])) >= 10000.0


def test_act_steers_around_blob_and_not_without_it():
    for seed in range(1):
        blob = run_closed_loop(_controller(seed), ToyCourse.straight_with_blob(**SMALL_MAP), 45)
        free = run_closed_loop(_controller(seed), ToyCourse.straight_with_blob(blob_cost=0.0, **SMALL_MAP), 45)
        assert blob.max_blob_cost < 0.3  # drove around the high-cost blob on the path
        assert np.abs(blob.poses[:, 1]).max() > 2.5  # by leaving the centreline
        assert np.abs(blob.poses[:, 1]).max() < 6.0  # but stayed on the course
        # the paper's cost has no centreline term: without the blob it only has to stay on course
        assert np.abs(free.poses[:, 1]).max() < 6.0 and free.poses[-1, 0] > 25.0
        # at the blob (x = 25 m, radius 2.5 m) the vehicle is beside it, not on it
        at = np.argmin(np.abs(blob.poses[:, 0] - 25.0))
        assert abs(blob.poses[at, 1]) > 2.5


def test_act_accepts_torch_dict_and_rejects_bad_observation():
    course = ToyCourse.straight_with_blob(**SMALL_MAP)
    obs = course.observe(np.zeros(3), 8.0, 0.0, np.zeros(2))
    ctl = _controller(0)
    a = ctl.act({k: torch.from_numpy(v) for k, v in obs.items()})
    assert a.dtype == np.float32 and a.shape == (2,)
    bad = dict(obs, state=obs["state"].copy())
    bad["state"][0] = np.nan
    with pytest.raises(ValueError, match="state"):
        ctl.act(bad)
    with pytest.raises(ValueError, match="path"):
        ctl.act({"cost_map": obs["cost_map"], "state": obs["state"]})


def test_reset_with_a_seed_repeats_the_actions():
    course = ToyCourse.straight_with_blob(**SMALL_MAP)
    obs = course.observe(np.zeros(3), 8.0, 0.0, np.zeros(2))
    ctl = _controller(0)
    runs = []
    for seed in (3, 3, 4):
        ctl.reset(seed=seed)
        runs.append(np.stack([ctl.act(obs) for _ in range(3)]))
    np.testing.assert_array_equal(runs[0], runs[1])
    assert not np.array_equal(runs[0], runs[2])


@pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device on this machine")
@pytest.mark.parametrize("model", ["bicycle", "ensemble"])
def test_controller_runs_on_cuda_like_on_cpu(model):
    """Same code path on CUDA: finite actions in bounds, and the same plan as on CPU to within
    the sampling noise (different generators) on the toy course."""
    from controllers.dynamics.ensemble import EnsembleConfig, ProbabilisticEnsemble

    course = ToyCourse.straight_with_blob(**SMALL_MAP)
    obs = course.observe(np.zeros(3), 6.0, 0.0, np.zeros(2))
    cfg = ControllerConfig(smppi=SMPPIConfig.fast(), cost=CostConfig(map_resolution=course.map_resolution))
    dyn = KinematicBicycle() if model == "bicycle" else \
        ProbabilisticEnsemble(EnsembleConfig(hidden=16), generator=torch.Generator().manual_seed(0))
    actions = {}
    for dev in ("cpu", "cuda"):
        m = dyn.to(dev) if model == "ensemble" else dyn
        ctl = SMPPIController(cfg, m, device=dev)
        actions[dev] = np.stack([ctl.act(obs) for _ in range(5)])
    assert np.isfinite(actions["cuda"]).all() and np.abs(actions["cuda"]).max() <= 1.0
    assert np.abs(actions["cuda"] - actions["cpu"]).max() < 0.5


def test_candidates_are_tracked_from_the_applied_action():
    """A candidate far from the applied action is reached within the derivative bound and then
    followed, not shifted by the offset that the bound cut on the first step."""
    opt = SMPPI(SMPPIConfig.fast(), KinematicBicycle())
    a0 = torch.tensor([-0.9, -0.9])
    cand = torch.zeros(opt.config.horizon, 1, 2)
    cand[..., 0] = 0.3  # steer a little left, hold the speed command at 0
    A, _ = opt._sample(a0, cand)
    a = A[:, :, -1]  # (T, 2) of the candidate column
    step = opt.config.dt * torch.tensor(opt.config.derivative_max)
    assert torch.allclose(a[0], a0 + step, atol=1e-5)  # first step: as far as the bound allows
    assert torch.allclose(a[-1], torch.tensor([0.3, 0.0]), atol=1e-5)  # then on the candidate
    assert (torch.diff(a, dim=0).abs() <= step + 1e-5).all()


def test_candidate_control_cost_bonus_is_floored_at_zero_when_bounded():
    """A candidate against the nominal's direction earns a negative control cost (a bonus) in
    plain SMPPI; with ``bound_candidate_bonus`` it is floored at the nominal's 0, while the K noisy
    samples keep their MPPI control cost unchanged."""
    costs = {}
    for bound in (False, True):
        opt = SMPPI(SMPPIConfig.fast(bound_candidate_bonus=bound, smoothness_weight=0.0), KinematicBicycle(),
                    generator=torch.Generator().manual_seed(0))
        T, K = opt.config.horizon, opt.config.num_samples
        opt.U = torch.full((T, 2), 0.05)  # nominal derivative, well inside the bounds
        a0 = torch.zeros(2)
        cand = torch.zeros(T, 1, 2)
        cand[..., 0] = -0.8  # far the other way
        A, P = opt._sample(a0, cand)
        costs[bound] = opt.sample_costs(A, P, a0, torch.zeros(K + 1))
    free, bounded = costs[False], costs[True]
    assert free[K] < 0  # a bonus for being far from the nominal
    assert bounded[K] == 0.0
    torch.testing.assert_close(bounded[:K], free[:K])


@pytest.mark.parametrize("model", ["bicycle", "ensemble"])
def test_a_committed_action_plans_from_one_period_ahead(model):
    """With the action applied meanwhile, the plan starts from the model's mean state one period
    ahead under it (an ensemble: the mean of its members' means), the history's current entry
    takes that action, and the answer is within one derivative step of it."""
    from controllers.dynamics.base import PastContext
    from pathlib import Path

    import controllers.dynamics
    from controllers.dynamics.checkpoint import load_ensemble

    shipped = Path(controllers.dynamics.__file__).parent / "weights" / "ensemble.pt"
    dyn = KinematicBicycle() if model == "bicycle" else load_ensemble(shipped)
    cfg = ControllerConfig(smppi=SMPPIConfig.fast(), cost=CostConfig(map_resolution=SMALL_MAP["map_resolution"]))
    ctl = SMPPIController(cfg, dyn, generator=torch.Generator().manual_seed(0))
    committed = torch.tensor([0.8, 0.6])
    past = PastContext(torch.tensor([5.0, 5.5, 6.0, 6.2]), torch.tensor([0.0, 0.1, 0.2, 0.25]),
                       torch.tensor([[0.1, 0.2], [0.2, 0.3], [0.3, 0.4], [0.3, 0.4]]))
    s0 = torch.tensor([0.0, 0.0, 0.0, 6.2])
    s1, ahead = ctl.state_ahead(s0, past, committed)
    if model == "bicycle":
        expected, _ = dyn.step(s0[None], committed[None], None)
        expected = expected[0]
    else:
        n = dyn.config.n_members
        steps, _ = dyn.step_with(s0.expand(n, 4), committed.expand(n, 2), dyn.init_history(n, past, s0.device),
                                 False, False)
        expected = steps.mean(0)
    torch.testing.assert_close(s1, expected)
    assert s1[0] > 0.3 and s1[2] > 0.0  # moved forward and turned left: not the start state
    torch.testing.assert_close(ahead.actions[-2], committed)  # now's action: the committed one
    torch.testing.assert_close(ahead.speeds[-1], s1[3])
    torch.testing.assert_close(ahead.yaw_rates[-1], s1[2] / cfg.smppi.dt)
    torch.testing.assert_close(ahead.speeds[:-1], past.speeds[1:])  # the oldest entry dropped

    obs = ToyCourse.straight_with_blob(**SMALL_MAP).observe(np.zeros(3), 6.2, 0.25, np.array([0.3, 0.4]))
    a = ctl.act(obs, committed_action=committed.numpy())
    step = cfg.smppi.dt * np.array(cfg.smppi.derivative_max)
    assert np.all(np.abs(a - committed.numpy()) <= step + 1e-5)  # smooth from the applied action
    with pytest.raises(ValueError, match="committed_action"):
        ctl.act(obs, committed_action=np.zeros(3))


def test_a_controller_told_the_committed_action_copes_with_a_period_of_latency():
    """One control period of latency on a tight S-curve (3 m half-width, kinematic plant = model,
    plain SMPPI): told the action applied meanwhile, the controller leaves the course on a few
    steps at most; not told, on many more; and its applied actions keep SMPPI's derivative bound."""
    course = ToyCourse.s_curve(amplitude=10.0, wavelength=40.0, half_width=3.0, **SMALL_MAP)
    off = {}
    for latency in ("compensated", "ignored"):
        runs = [run_closed_loop(_controller(seed, ancillary=False), course, 50, latency=latency) for seed in range(6)]
        off[latency] = sum(int((r.stage_costs >= 1000.0).sum()) for r in runs)  # steps off the course
        if latency == "compensated":
            c = SMPPIConfig.fast()
            for r in runs:
                da = np.diff(r.actions, axis=0)
                assert np.all(da <= np.array(c.derivative_max) * c.dt + 1e-5)
                assert np.all(da >= np.array(c.derivative_min) * c.dt - 1e-5)
    assert off["ignored"] >= 20, off  # the latency matters on this course
    assert off["compensated"] * 4 <= off["ignored"], off

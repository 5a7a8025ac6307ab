"""SMPPI's K fitted to a deadline: the budget's rule on made-up call times, and the planner
process that uses it (the real controller in its child process)."""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from controllers.costs import CostConfig
from controllers.planner_process import PlannerProcess, PlannerSpec, observation_layout
from controllers.sample_budget import SampleBudget, SampleBudgetConfig
from controllers.smppi import SMPPIConfig
from controllers.smppi_controller import ControllerConfig
from controllers.toy_course import ToyCourse


def linear_host(ms_per_1000: float, overhead_ms: float = 5.0):
    """act() seconds of a host where K samples take ``overhead + K * ms_per_1000 / 1000`` ms."""
    return lambda k: (overhead_ms + k * ms_per_1000 / 1000.0) / 1e3


def test_a_slow_host_gets_the_k_that_fits_its_budget_and_a_fast_one_keeps_the_configured_k():
    cfg = SampleBudgetConfig(budget_s=0.08)
    slow, fast = SampleBudget(5000, cfg), SampleBudget(5000, cfg)
    t_slow, t_fast = linear_host(18.0), linear_host(10.0)  # 95 ms and 55 ms at K = 5000
    ks = []
    for _ in range(60):
        ks.append(slow.observe(t_slow(slow.samples)))
        fast.observe(t_fast(fast.samples))
    assert fast.samples == 5000
    late = [k for k in ks[5:] if t_slow(k) > cfg.budget_s]
    assert not late, late  # once fitted, no call of the slow host overruns the budget
    assert 3000 <= slow.samples < 5000 and all(k % cfg.quantum == 0 for k in ks)


def test_one_slow_call_costs_a_few_calls_of_fewer_samples_then_k_grows_back():
    cfg = SampleBudgetConfig(budget_s=0.08, grow_after=3)
    b = SampleBudget(5000, cfg)
    assert b.observe(0.16) == 2200  # twice the budget: fitted to 0.9 of it, floored to a quantum
    ks = [b.observe(0.03) for _ in range(60)]  # then a quiet host
    assert ks[0] == 2200 and ks[2] > 2200 and ks[-1] == 5000
    assert b.observe(10.0) == cfg.min_samples  # never below the floor


def test_bad_settings_and_times_are_refused_naming_the_field():
    with pytest.raises(ValueError, match="budget_s"):
        SampleBudgetConfig(budget_s=0.0)
    with pytest.raises(ValueError, match="min_samples"):
        SampleBudgetConfig(min_samples=50, quantum=100)
    with pytest.raises(ValueError, match="max_samples"):
        SampleBudget(400, SampleBudgetConfig(min_samples=500))
    with pytest.raises(ValueError, match="seconds"):
        SampleBudget(5000).observe(float("nan"))
    spec = PlannerSpec(ControllerConfig(smppi=SMPPIConfig(num_samples=256, horizon=20)))
    with pytest.raises(ValueError, match="sample_budget"):
        replace(spec, sample_budget=SampleBudgetConfig(min_samples=500))


def test_the_planner_process_plans_with_fewer_samples_when_its_budget_is_short():
    """A budget no call can meet drops K to its floor after the first timed answer (the first,
    a warm-up, is not timed); an ample one keeps the configured K; the answers say which K
    planned them."""
    course = ToyCourse.straight_with_blob()
    obs = [course.observe(np.array([0.5 * k, 0.0, 0.0]), 6.0, 0.0, np.zeros(2)) for k in range(6)]
    base = PlannerSpec(ControllerConfig(smppi=SMPPIConfig(num_samples=1000, horizon=20),
                                        cost=CostConfig(map_resolution=course.map_resolution)), seed=3)
    for budget_s, expect in ((1e-6, 200), (30.0, 1000)):
        spec = replace(base, sample_budget=SampleBudgetConfig(budget_s=budget_s, min_samples=200))
        with PlannerProcess(spec, observation_layout(obs[0]), deadline_s=10.0) as planner:
            for o in obs:
                assert np.isfinite(planner.act(o)).all()
            st = planner.stats
        assert st.samples[:2] == [1000, 1000] and st.samples[-1] == expect and st.late == 0, st.samples


def test_the_timing_table_sums_late_plans_over_a_rows_trials_and_skips_inline_rows():
    from experiments.navigation import timing_lines

    def trial(late, requests, k):
        return {"act_ms_median": 70.0, "wall_s": 50.0, "simulated_s": 40.0,
                "planner_stats": {"late": late, "requests": requests, "act_ms_p99": 95.0,
                                  "samples_median": k, "samples_min": int(k) - 300}}

    rows = {"metaverse": {"runs": [trial(3, 400, 4200.0), trial(1, 600, 4000.0)]},
            "elevation": {"runs": [{"act_ms_median": 60.0, "wall_s": 9.0, "simulated_s": 6.0, "planner_stats": None}]}}
    lines = timing_lines(rows)
    assert len(lines) == 3  # header, rule, the one real-time row
    assert "4 of 1000 (0.4%)" in lines[2] and "4100 (min 3700)" in lines[2] and "| 1.25 |" in lines[2]
    assert timing_lines({"elevation": rows["elevation"]}) == []

"""The planner process: it starts and answers as the in-process controller would, a late answer
yields the previous plan's next action, a killed planner is restarted while the loop goes on,
and close leaves no process."""
from __future__ import annotations

import os
import signal
import time

import numpy as np
import pytest

from controllers.costs import CostConfig
from controllers.planner_process import BRAKE, PlannerProcess, PlannerSpec, build_controller, observation_layout
from controllers.smppi import SMPPIConfig
from controllers.smppi_controller import ControllerConfig
from controllers.toy_course import ToyCourse

COURSE = ToyCourse.straight_with_blob()
SPEC = PlannerSpec(ControllerConfig(smppi=SMPPIConfig(num_samples=256, horizon=20),
                                    cost=CostConfig(map_resolution=COURSE.map_resolution)), seed=3)


def observations(n: int) -> list[dict]:
    return [COURSE.observe(np.array([0.5 * k, 0.0, 0.0]), 6.0, 0.0, np.zeros(2)) for k in range(n)]


@pytest.fixture(scope="module")
def planner():
    p = PlannerProcess(SPEC, observation_layout(observations(1)[0]), deadline_s=5.0)
    yield p
    p.close()


def test_the_planner_answers_as_the_in_process_controller(planner):
    local = build_controller(SPEC)
    planner.reset()
    for obs in observations(3):
        np.testing.assert_allclose(planner.act(obs), local.act(obs), atol=1e-6)
    assert planner.stats.on_time >= 3 and planner.stats.late == 0
    obs = observations(4)[3]
    committed = np.float32([0.2, 0.3])  # applied while it plans: the answer is for the period after
    planner.request(obs, committed_action=committed)
    np.testing.assert_allclose(planner.collect(), local.act(obs, committed_action=committed), atol=1e-6)
    with pytest.raises(ValueError, match="committed_action"):
        planner.request(obs, committed_action=np.float32([0.0, np.nan]))


def test_the_in_process_overlap_loop_applies_what_the_real_time_loop_applies():
    """``InlinePlanner(overlap=True)`` takes up its period of latency as the real-time loop does
    (the plan from one period ahead, for the period after the applied action), so with the same
    seeds both give the same actions, step for step (a fresh planner process, whose sampler stream
    starts where the local one's does; never late: a 5 s deadline)."""
    from experiments.planners import InlinePlanner

    inline, plain = InlinePlanner(build_controller(SPEC), overlap=True), build_controller(SPEC)
    obs = observations(5)
    planner = PlannerProcess(SPEC, observation_layout(obs[0]), deadline_s=5.0)
    try:
        a_inline, a_remote = inline.first(obs[0]), planner.act(obs[0])
        plain.act(obs[0])
        differs = False
        for o in obs[1:]:
            inline.request(o, a_inline)
            planner.request(o, committed_action=a_remote)
            a_inline, a_remote = inline.next(o, False), planner.collect()
            np.testing.assert_allclose(a_inline, a_remote, atol=1e-6)
            differs |= not np.allclose(plain.act(o), a_inline, atol=1e-4)  # a plan from now, not ahead
        assert differs, "the plans from now and from one period ahead never differed: the test shows nothing"
    finally:
        planner.close()
        inline.close()


def test_a_late_planner_yields_the_previous_plans_next_action(planner):
    planner.reset()
    obs = observations(2)
    planner.act(obs[0])  # a plan: its action now and the actions for the steps after it
    plan = planner._plan.copy()
    late_before = planner.stats.late
    planner.deadline_s = 0.02
    os.kill(planner.pid, signal.SIGSTOP)  # the planner cannot answer in time, however loaded the host
    try:
        t0 = time.perf_counter()
        late = planner.act(obs[1])
        assert time.perf_counter() - t0 < 0.5  # never blocks long past its deadline
    finally:
        os.kill(planner.pid, signal.SIGCONT)
        planner.deadline_s = 5.0
    assert planner.stats.late == late_before + 1
    np.testing.assert_array_equal(late, plan[1])  # the previous plan's action for this step
    assert planner._receive(5.0)  # the late answer still arrives and becomes the newest plan
    assert planner._plan_seq == planner._seq and not np.array_equal(planner._plan, plan)


def test_the_fallback_runs_down_the_plan_and_then_brakes():
    p = PlannerProcess.__new__(PlannerProcess)  # only the fallback bookkeeping, no process
    p._plan = np.array([[0.1, 0.5], [0.2, 0.4], [0.3, 0.3]], np.float32)
    p._plan_seq = p._plan_step = 0
    seen = []
    for step in range(1, 6):
        p._step = step - 1  # steps since the one the plan's first action is for
        seen.append(p.fallback_action())
    np.testing.assert_array_equal(seen[:3], p._plan)
    np.testing.assert_array_equal(seen[3], np.float32([0.3, BRAKE]))
    np.testing.assert_array_equal(seen[4], np.float32([0.3, BRAKE]))
    # a plan made with a committed action starts one step after its request; a late request that
    # also carries one is for the step after it: the plan's second action
    p._plan_seq, p._plan_step, p._seq, p._step = 4, 5, 5, 6
    np.testing.assert_array_equal(p.fallback_action(), p._plan[1])


def test_a_killed_planner_is_restarted_and_the_loop_goes_on():
    obs = observations(1)[0]
    p = PlannerProcess(SPEC, observation_layout(obs), deadline_s=5.0)
    try:
        first = p.pid
        p.act(obs)
        os.kill(first, signal.SIGKILL)
        p._proc.join(timeout=5.0)
        p.deadline_s = 0.05
        t0 = time.perf_counter()
        a = p.act(obs)  # dead: the fallback, at once
        assert time.perf_counter() - t0 < 1.0 and a.shape == (2,)
        assert p.stats.restarts == 1 and p.pid != first
        p.deadline_s = 5.0
        end = time.perf_counter() + 60.0
        while not p._ready and time.perf_counter() < end:
            p._receive(0.5)
        on_time = p.stats.on_time
        p.act(obs)
        assert p.stats.on_time == on_time + 1  # the new planner answers
    finally:
        p.close()
    assert p._proc is None


def test_close_leaves_no_process_and_bad_observations_raise():
    obs = observations(1)[0]
    p = PlannerProcess(SPEC, observation_layout(obs), deadline_s=5.0)
    proc = p._proc
    with pytest.raises(ValueError, match="cost_map"):
        p.request({k: v for k, v in obs.items() if k != "cost_map"})
    with pytest.raises(ValueError, match="shape"):
        p.request({**obs, "state": np.zeros(3, np.float32)})
    p.close()
    p.close()  # idempotent
    assert not proc.is_alive() and proc.exitcode is not None
    with pytest.raises(ValueError, match="threads"):
        PlannerSpec(threads=0)


@pytest.mark.skipif(not __import__("torch").cuda.is_available(), reason="no CUDA device")
def test_the_controller_on_a_gpu_acts_like_the_cpu_one():
    obs = observations(1)[0]
    for dynamics in ("bicycle", "controllers/dynamics/weights/ensemble.pt"):
        cpu = build_controller(PlannerSpec(SPEC.config, dynamics=dynamics, seed=3))
        gpu = build_controller(PlannerSpec(SPEC.config, dynamics=dynamics, seed=3, device="cuda"))
        a = gpu.act(obs)
        assert a.shape == (2,) and np.isfinite(a).all()
        assert np.abs(a - cpu.act(obs)).max() < 0.5  # different random streams: close, not equal

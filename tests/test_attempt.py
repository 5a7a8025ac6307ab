"""One lap attempt through the public API (experiments.run_attempt): a few lines, the real env,
the real controller; the trace hash pins behaviour (equal specs drive alike, a different sampler
seed drives differently)."""
from __future__ import annotations

import json

import gymnasium as gym
import pytest

from controllers.costs import CostConfig
from experiments import AttemptSpec, controller_spec, make_env, run_attempt


def test_one_attempt_in_a_few_lines(tmp_path) -> None:
    spec = AttemptSpec(preset="tiny", provider="slope", dynamics="bicycle", samples=200, max_steps=15,
                       progress_every=0)
    summary = run_attempt(spec, out=tmp_path)
    assert summary["steps"] == 15 and summary["ended_by"] == "time" and not summary["success"]
    assert summary["progress_m"] > 1.0  # it drove
    saved = json.loads((tmp_path / "summary.json").read_text())
    assert saved["trace_sha256"] == summary["trace_sha256"] and saved["spec"]["provider"] == "slope"
    assert (tmp_path / "trail.npz").exists() and (tmp_path / "trajectory.png").exists()
    again = run_attempt(spec)
    assert again["trace_sha256"] == summary["trace_sha256"]  # one spec, one behaviour
    other = run_attempt(AttemptSpec(**{**spec.__dict__, "controller_seed": 99}))
    assert other["trace_sha256"] != summary["trace_sha256"]
    seen: list[int] = []

    class Counting(gym.Wrapper):
        def step(self, action):
            seen.append(1)
            return self.env.step(action)

    watched = run_attempt(spec, wrap=Counting)  # a recording wrapper sees every step, changes nothing
    assert len(seen) == 15 and watched["trace_sha256"] == summary["trace_sha256"]
    plans: list[int] = []  # the plan hook sees every plan with its rollouts and start, changes nothing
    hooked = run_attempt(spec, on_plan=lambda ctl, obs, a: plans.append(
        ctl.optimizer.last_states.shape[1] - len(ctl.config.ancillary_speeds) if ctl.last_start is not None else -1))
    assert hooked["trace_sha256"] == summary["trace_sha256"] and len(plans) == 15 and set(plans) == {200}  # K
    spun = run_attempt(AttemptSpec(**{**spec.__dict__, "vehicle_options": {"traction_control": False}}))
    assert spun["spec"]["vehicle_options"] == {"traction_control": False}  # another vehicle, recorded


def test_the_controller_reads_the_maps_contract() -> None:
    """Rule maps: a saturated mean is lethal; the privileged map: never (obstacles by std)."""
    for provider, lethal in (("slope", True), ("privileged", False)):
        env = make_env(AttemptSpec(preset="tiny", provider=provider, map_speeds=(2.0, 6.0)))
        try:
            c = env.unwrapped.cost_map_contract
            cost = controller_spec(env, AttemptSpec(preset="tiny", provider=provider)).config.cost
            assert (cost.map_resolution, cost.cost_scale, cost.std_scale) == (c.resolution, c.cost_scale, c.std_scale)
            assert cost.map_speeds == (2.0, 6.0) == c.speeds
            assert (cost.obstacle_threshold <= cost.cost_scale) == lethal
            assert cost.alpha_speed == 2.0 and cost.alpha_track > cost.alpha_stable > cost.alpha_speed
            assert cost.lateral_accel_limit == 5.0 and CostConfig().lateral_accel_limit == float("inf")
            paper = controller_spec(env, AttemptSpec(preset="tiny", provider=provider,
                                                     cost_options={"alpha_speed": 1.0})).config.cost
            assert (paper.alpha_track, paper.alpha_stable, paper.alpha_speed) == (10000.0, 10.0, 1.0)  # eq. 4
            tuned = controller_spec(env, AttemptSpec(preset="tiny", provider=provider,
                                                     cost_options={"alpha_speed": 5.0})).config.cost
            assert tuned.alpha_speed == 5.0 and tuned.map_resolution == cost.map_resolution
        finally:
            env.close()


def test_bad_specs_name_the_field() -> None:
    with pytest.raises(ValueError, match="AttemptSpec.planner"):
        AttemptSpec(planner="thread")
    with pytest.raises(ValueError, match="AttemptSpec.samples"):
        AttemptSpec(samples=0)
    with pytest.raises(ValueError, match="alpha_sped"):
        AttemptSpec(cost_options={"alpha_sped": 5.0})
    with pytest.raises(ValueError, match="traction_contol"):
        AttemptSpec(vehicle_options={"traction_contol": False})
    with pytest.raises(ValueError, match="on_plan"):
        run_attempt(AttemptSpec(planner="process"), on_plan=lambda *a: None)


def test_every_episode_says_how_it_ended() -> None:
    env = gym.make("OffRoad-v0", config=__import__("offroad_env").env_preset("tiny").with_overrides(
        provider="privileged", max_episode_steps=3))
    env.reset(seed=0)
    for _ in range(3):
        _, _, term, trunc, info = env.step([0.0, 0.0])
    assert trunc and info["ended_by"] == "time"
    env.close()


def test_the_navigation_command_line_builds_its_run() -> None:
    from experiments.navigation import parse_run

    run = parse_run(["--quick", "--rows", "privileged", "pointwise", "--sb3", "--seeds", "7", "8"])
    assert (run.preset, run.seeds, run.max_steps, run.samples, run.quick) == ("tiny-evaluation", (7,), 30, 500, True)
    assert run.rows == ("privileged", "pointwise") and run.sb3 == () and run.out == "outputs/navigation_quick"
    with pytest.raises(SystemExit):
        parse_run(["--rows", "no_such_row"])
    from experiments.navigation import plan_tasks

    run = parse_run(["--rows", "metaverse_sync", "--sb3", "--seeds", "7", "--provider-options", '{"online": {"lr": 0.01}}'])
    (task,) = plan_tasks(run, {})
    assert task["spec"].provider_options == {"online": {"mode": "sync", "lr": 0.01}}  # the row's key kept


def _tiny_task(out) -> dict:
    spec = AttemptSpec(preset="tiny", provider="slope", dynamics="bicycle", samples=100, max_steps=5, progress_every=0)
    return {"kind": "smppi", "spec": spec, "row": "slope", "seed": 0, "dir": str(out)}


def test_a_saved_trial_is_reused_only_under_the_same_simulator(tmp_path) -> None:
    """The navigation benchmark reuses a trial on disk only if the simulator it ran had the same
    configuration (a vehicle whose defaults changed since drives another trial)."""
    import argparse

    from experiments.navigation import reusable

    task = _tiny_task(tmp_path / "trial")
    run_attempt(task["spec"], out=task["dir"])
    args = argparse.Namespace(force=False, preset="tiny")
    assert reusable(task, args)["row"] == "slope"
    summary_file = tmp_path / "trial" / "summary.json"
    saved = json.loads(summary_file.read_text())
    saved["sim_config_sha256"] = "0" * 64  # as if run before a change of the vehicle's defaults
    summary_file.write_text(json.dumps(saved))
    assert reusable(task, args) is None
    del saved["sim_config_sha256"]  # a summary that predates the record
    summary_file.write_text(json.dumps(saved))
    assert reusable(task, args) is None


def test_a_trial_on_another_node_sends_its_files_back(tmp_path) -> None:
    """What a Ray worker runs: the trial in a temporary folder, its summary and files returned."""
    from experiments.trials import trial_with_files

    summary, files = trial_with_files(_tiny_task(tmp_path / "unused"))
    assert {"summary.json", "trail.npz", "trajectory.png"} <= set(files) and summary["row"] == "slope"
    assert json.loads(files["summary.json"])["trace_sha256"] == summary["trace_sha256"]
    assert not (tmp_path / "unused").exists()  # nothing written where the task would have run here


def test_trials_on_a_local_ray_cluster(tmp_path) -> None:
    pytest.importorskip("ray")
    from experiments.trials import run_trials

    tasks = [_tiny_task(tmp_path / str(i)) for i in range(2)]
    done = run_trials(tasks, workers=1, ray_address="local")
    assert len(done) == 2 and all((tmp_path / str(i) / "summary.json").exists() for i in range(2))
    assert done[0][1]["trace_sha256"] == done[1][1]["trace_sha256"]  # the same spec, the same drive
    import ray

    assert not ray.is_initialized()  # the local cluster stopped with its last trial


def test_a_planner_that_fails_to_start_gives_the_cores_back(monkeypatch):
    """The process planner pins this process to the first core while it runs; when the planner
    process cannot start, the affinity is restored before the error goes up."""
    import os
    from types import SimpleNamespace

    import experiments.planners as planners
    from controllers.planner_process import PlannerSpec

    before = os.sched_getaffinity(0)
    if len(before) < 2:
        pytest.skip("needs two cores")

    def no_planner(*args, **kwargs):
        raise RuntimeError("planner did not start")

    monkeypatch.setattr(planners, "PlannerProcess", no_planner)
    monkeypatch.setattr(planners, "observation_layout", lambda space: None)
    env = SimpleNamespace(observation_space=None, unwrapped=SimpleNamespace(config=SimpleNamespace(control_rate=10.0)))
    with pytest.raises(RuntimeError, match="did not start"):
        planners.ProcessPlanner(PlannerSpec(), env, sorted(before))
    assert os.sched_getaffinity(0) == before

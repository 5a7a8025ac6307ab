"""The example scripts run end to end on tiny worlds (smoke tests of the real code paths)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest


EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
sys.path.insert(0, str(EXAMPLES))


def test_train_sb3_ppo_smoke_and_resume(tmp_path) -> None:
    import train_sb3

    args = ["--preset", "tiny-fast", "--steps", "128", "--envs", "1", "--n-steps", "64",
            "--run-dir", str(tmp_path), "--checkpoint-every", "64", "--episodes", "1"]
    train_sb3.main(args)
    assert (tmp_path / "ppo_final.zip").exists()
    assert train_sb3.latest_checkpoint(tmp_path, "ppo") is not None
    train_sb3.main(args + ["--resume"])  # picks up the newest checkpoint


def test_train_sb3_sac_smoke_and_export_drives_alike(tmp_path) -> None:
    """SAC trains at tiny size; the exported file (optimiser state dropped) is smaller and its
    deterministic policy gives the same actions as the trained one."""
    import gymnasium as gym
    import train_sb3

    from experiments.policy_attempt import load_policy

    run = tmp_path / "run"
    train_sb3.main(["--algo", "sac", "--preset", "tiny-fast", "--steps", "140", "--envs", "1", "--buffer-size", "200",
                    "--run-dir", str(run), "--checkpoint-every", "1000", "--episodes", "1"])
    final = run / "sac_final.zip"
    with pytest.raises(ValueError, match="must contain 'sac'"):
        train_sb3.main(["--export", str(final), "--to", str(tmp_path / "policy.zip")])
    small = tmp_path / "sac_small.zip"
    train_sb3.main(["--export", str(final), "--to", str(small)])
    assert small.stat().st_size < 0.75 * final.stat().st_size
    a, b = load_policy(final), load_policy(small)
    assert b.num_timesteps == a.num_timesteps
    env = gym.make("OffRoad-fast-v0", config=train_sb3.env_config("OffRoad-fast-v0", "tiny-fast", "drive"))
    obs, _ = env.reset(seed=5)
    for _ in range(3):
        act_a, _ = a.predict(obs, deterministic=True)
        act_b, _ = b.predict(obs, deterministic=True)
        np.testing.assert_array_equal(act_a, act_b)
        obs, *_ = env.step(act_a)
    env.close()


def test_train_sb3_time_box_resumes_where_it_stopped_and_the_curve_ends_at_the_final_policy(tmp_path, capsys) -> None:
    """A run ended by --max-minutes keeps its end point as a checkpoint (SAC: with its replay
    buffer), so --resume goes on from there rather than from the last periodic checkpoint, and the
    learning curve's last point is the final policy's evaluation, not run twice; a SAC checkpoint
    without its buffer resumes with a warning."""
    import train_sb3
    from stable_baselines3 import SAC

    run = tmp_path / "run"
    args = ["--algo", "sac", "--preset", "tiny-fast", "--steps", "100000", "--envs", "1", "--buffer-size", "300",
            "--run-dir", str(run), "--checkpoint-every", "100000", "--episodes", "1"]
    result = train_sb3.main(args + ["--max-minutes", "0.05"])
    stopped = train_sb3.checkpoints(run, "sac")
    assert len(stopped) == 1  # no periodic checkpoint in 100,000 steps: only the end point
    steps, path = stopped[0]
    assert 0 < steps < 100000
    assert SAC.load(run / "sac_final.zip").num_timesteps == steps == SAC.load(path).num_timesteps
    assert (run / f"sac_replay_buffer_{steps}_steps.pkl").exists()
    curve = json.loads((run / "curve.json").read_text())
    assert curve["checkpoints"][str(steps)]["progress_mean_m"] == result["progress_mean_m"]
    train_sb3.main(args + ["--max-minutes", "0.05", "--resume"])
    ends = [s for s, _ in train_sb3.checkpoints(run, "sac")]
    assert ends[0] == steps and len(ends) == 2 and ends[1] > steps  # went on from the stop, not from 0
    assert SAC.load(run / "sac_final.zip").num_timesteps == ends[1]
    (run / f"sac_replay_buffer_{ends[1]}_steps.pkl").unlink()  # a checkpoint without its buffer goes on, and says so
    train_sb3.main(args + ["--max-minutes", "0.02", "--resume"])
    assert f"no replay buffer sac_replay_buffer_{ends[1]}_steps.pkl" in capsys.readouterr().err


def test_smppi_completes_an_easy_course_with_the_lidar_map(tmp_path) -> None:
    """The reference controller finishes a lap of the easy tiny course from the observation
    alone (OffRoad-v0's default map, the online-adapted METAVerse map from the LiDAR; EKF state),
    and the example writes its outputs."""
    import smppi_offroad

    # sync adaptation (in the env step, not a worker thread) makes the run deterministic. This loop
    # (bicycle model, K = 1000) does not lap the easy course from every seed: 2026-12-17, seeds 0-7,
    # 5 of 8 laps on the shipped weights (seeds 0, 4 and 5 leave the course), 6 of 8 on the weights
    # before the gated non-traversability branch (4 and 5); seed 1 laps on both
    summary = smppi_offroad.main(["--preset", "tiny-easy", "--seed", "1", "--dynamics", "bicycle", "--samples", "1000",
                                  "--max-steps", "600", "--out", str(tmp_path), "--no-video",
                                  "--provider-options", json.dumps({"online": {"mode": "sync"}})])
    assert (tmp_path / "trajectory.png").exists()
    saved = json.loads((tmp_path / "summary.json").read_text())
    assert saved["steps"] == summary["steps"] and saved["fallbacks"] == 0
    assert summary["success"] and summary["ended_by"] == "lap_complete", summary


def test_smppi_video_shows_what_the_controller_sees(tmp_path) -> None:
    """The video's frame: the top-down view beside the map's mean and std panels, with the plan."""
    import imageio.v2 as imageio
    import smppi_offroad

    summary = smppi_offroad.main(["--preset", "tiny", "--dynamics", "bicycle", "--samples", "200",
                                  "--max-steps", "8", "--out", str(tmp_path)])
    frame = imageio.get_reader(tmp_path / "lap.mp4").get_data(1)
    assert frame.shape == (480, 720, 3)
    column = frame[:, 480:].astype(int)
    assert (np.abs(column[..., 0] - column[..., 2]) > 30).any()  # coloured panels, not a blank column
    assert summary["map"]["scored_labels"] >= 0 and "updates_applied" in summary["map"]


def test_smppi_with_the_planner_in_its_own_process(tmp_path) -> None:
    """``--planner process``: every step gets an action by its deadline (the planner's or the
    fallback), the summary counts them, and no planner process outlives the run."""
    import multiprocessing

    import smppi_offroad

    summary = smppi_offroad.main(["--preset", "tiny", "--dynamics", "bicycle", "--samples", "200",
                                  "--max-steps", "20", "--lidar-rate", "5", "--planner", "process",
                                  "--out", str(tmp_path), "--no-video"])
    st = summary["planner_stats"]
    assert summary["steps"] == 20 and summary["lidar_rate_hz"] == 5.0
    assert st["requests"] == summary["steps"] + 1 and st["on_time"] + st["late"] == st["requests"]
    assert st["on_time"] >= 10 and st["restarts"] == 0 and not st["errors"]
    assert not [p for p in multiprocessing.active_children() if p.name == "smppi-planner"]


def test_map_device_goes_into_the_learned_maps_options_beside_the_others() -> None:
    """``--map-device`` puts the map's network (and its adaptation) on that device, keeping the
    other provider options; without it the provider's own default (cpu) stands."""
    import smppi_offroad

    spec, _ = smppi_offroad.parse_spec(["--map-device", "cpu", "--provider-options", '{"blend": 0.7}'])
    assert spec.provider_options == {"blend": 0.7, "device": "cpu"}
    assert "device" not in smppi_offroad.parse_spec([])[0].provider_options


def test_a_real_time_run_that_misses_deadlines_points_to_the_sample_budget() -> None:
    import smppi_offroad

    spec, _ = smppi_offroad.parse_spec(["--planner", "process"])
    late = {"planner_stats": {"requests": 100, "late": 40, "late_share": 0.4}}
    assert "--sample-budget-ms" in smppi_offroad.late_hint(late, spec) and "40%" in smppi_offroad.late_hint(late, spec)
    assert smppi_offroad.late_hint({"planner_stats": {"requests": 100, "late_share": 0.01}}, spec) is None
    assert smppi_offroad.late_hint({"planner_stats": None}, spec) is None  # the inline planner has no deadline
    budgeted, _ = smppi_offroad.parse_spec(["--planner", "process", "--sample-budget-ms", "80"])
    assert smppi_offroad.late_hint(late, budgeted) is None

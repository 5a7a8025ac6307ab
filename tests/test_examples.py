"""The example scripts run end to end on tiny worlds (smoke tests of the real code paths)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np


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


def test_smppi_completes_an_easy_course_with_the_lidar_map(tmp_path) -> None:
    """The reference controller finishes a lap of the easy tiny course from the observation
    alone (OffRoad-v0's default map, the online-adapted METAVerse map from the LiDAR; EKF state),
    and the example writes its outputs."""
    import smppi_offroad

    summary = smppi_offroad.main(["--preset", "tiny-easy", "--dynamics", "bicycle", "--samples", "1000",
                                  "--max-steps", "400", "--out", str(tmp_path), "--no-video"])
    assert (tmp_path / "trajectory.png").exists()
    saved = json.loads((tmp_path / "summary.json").read_text())
    assert saved["steps"] == summary["steps"] and saved["fallbacks"] == 0
    assert summary["success"] and summary["ended_by"] == ["lap_complete"], summary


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


def test_benchmark_navigation_runs_trials_and_resumes(tmp_path, capsys) -> None:
    """One world, two sampler seeds: two trial folders, a results.json, and a second call that
    reuses the saved summaries instead of driving again."""
    import benchmark_navigation

    args = ["--providers", "elevation", "--seeds", "0", "--controller-seeds", "0", "1", "--dynamics", "bicycle",
            "--samples", "300", "--preset", "tiny-easy", "--out", str(tmp_path)]
    rows = benchmark_navigation.main(args)
    runs = rows["elevation"]["runs"]
    assert [r["controller_seed"] for r in runs] == [0, 1] and all(r["seed"] == 0 for r in runs)
    assert (tmp_path / "elevation_bicycle_0" / "summary.json").exists()
    assert (tmp_path / "elevation_bicycle_0_c1" / "summary.json").exists()
    assert rows["elevation"]["success_rate"] == sum(r["success"] for r in runs) / 2
    capsys.readouterr()
    again = benchmark_navigation.main(args)
    assert capsys.readouterr().err.count("reusing summary.json") == 2
    assert again["elevation"]["success_rate"] == rows["elevation"]["success_rate"]
    assert json.loads((tmp_path / "results.json").read_text())["elevation"]["success_rate"] == rows["elevation"]["success_rate"]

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


def test_smppi_completes_an_easy_course_with_the_lidar_map(tmp_path) -> None:
    """The reference controller finishes a lap of the easy tiny course from the observation
    alone (OffRoad-v0's default map, the online-adapted METAVerse map from the LiDAR; EKF state),
    and the example writes its outputs."""
    import smppi_offroad

    # sync adaptation (in the env step, not a worker thread) makes the run deterministic: on the
    # current map the lap takes 391 steps; with the default worker thread the adapted map sometimes
    # stalls the vehicle in front of a costly patch (2026-12-16: 1 of 2 runs stopped at 79 m)
    summary = smppi_offroad.main(["--preset", "tiny-easy", "--dynamics", "bicycle", "--samples", "1000",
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


def _recomputed_row(trial_dirs: list[Path]) -> list[float]:
    """A table row recomputed from the trials' own summary.json files: laps, trials, then per
    statistic the mean of the trials' means and the max of their maxima."""
    from offroad_env.metrics import STAT_NAMES

    runs = [json.loads((d / "summary.json").read_text()) for d in trial_dirs]
    vals = [float(sum(r["success"] for r in runs)), float(len(runs))]
    for n in STAT_NAMES:
        vals += [float(np.mean([r["motion"][f"{n}_mean"] for r in runs])), max(r["motion"][f"{n}_max"] for r in runs)]
    return vals


def test_benchmark_navigation_quick_mode_table_comes_from_the_trials(tmp_path, capsys) -> None:
    """``--quick`` drives every default row on the tiny evaluation world; the CSV and markdown
    tables have one row per method and the paper's 12 motion columns, every number equals what
    the trials' own summary.json files give, and a second call reuses the trials."""
    from experiments import navigation as benchmark_navigation

    assert benchmark_navigation.DEFAULT_SB3.exists()

    args = ["--quick", "--out", str(tmp_path), "--workers", "2"]
    result = benchmark_navigation.main(args)
    rows = list(benchmark_navigation.DEFAULT_ROWS) + ["sb3:ppo_fast"]  # the shipped PPO policy
    assert list(result["rows"]) == rows and result["meta"]["quick"]
    csv = (tmp_path / "table.csv").read_text().splitlines()
    assert len(csv) == 1 + len(rows) and all(len(line.split(",")) == 4 + 2 + 12 for line in csv)
    md = (tmp_path / "table.md").read_text().splitlines()
    assert len(md) == 2 + len(rows) and all(line.count("|") == 16 for line in md)
    for line, row in zip(csv[1:], rows):
        cells = line.split(",")
        assert cells[0] == row
        got = [float(cells[1]), float(cells[2])] + [float(v) for v in cells[6:]]
        trial_dirs = sorted((tmp_path / benchmark_navigation.row_dir(row)).iterdir())
        assert len(trial_dirs) == 1 and (trial_dirs[0] / "trail.npz").exists()
        assert got == pytest.approx(_recomputed_row(trial_dirs), rel=1e-5)
        steps = json.loads((trial_dirs[0] / "summary.json").read_text())["steps"]
        assert 1 <= steps <= 100
    assert (tmp_path / "trajectories.png").stat().st_size > 10_000
    capsys.readouterr()
    again = benchmark_navigation.main(args)
    assert f"{len(rows)} reused" in capsys.readouterr().err
    assert again["rows"]["privileged"]["motion"] == result["rows"]["privileged"]["motion"]


def test_benchmark_adaptation_quick_mode(tmp_path) -> None:
    """``--quick``: both settings on the tiny adaptation scene, the per-bump-type table built from
    the learned map's scored labels, and the Fig. 6 plots."""
    from experiments import adaptation as benchmark_adaptation

    summary = benchmark_adaptation.main(["--quick", "--out", str(tmp_path), "--workers", "2"])
    assert set(summary["rows"]) == {"metaverse_static", "metaverse"}
    for row, per_bump in summary["bump_types"].items():
        tr = np.load(tmp_path / row / "2000" / "trail.npz")
        assert len(tr["scored"]) == sum(v["labels"] for v in per_bump.values()) > 0
        sel = tr["scored_region"] % 3 == 0
        first = per_bump[benchmark_adaptation.BUMP_TYPES[0]]
        assert first["measured_mean"] == pytest.approx(float(tr["scored"][sel, 3].mean()), rel=1e-5)
    assert (tmp_path / "vertical_acc.png").exists() and (tmp_path / "rotation.png").exists()
    assert (tmp_path / "bump_types.md").read_text().count("| bump #") >= 1
"""The example scripts run end to end on tiny worlds (smoke tests of the real code paths)."""

from __future__ import annotations

import json
import sys
from pathlib import Path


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
    alone (elevation map from the LiDAR, EKF state), and the example writes its outputs."""
    import smppi_offroad

    summary = smppi_offroad.main(["--preset", "tiny-easy", "--dynamics", "bicycle", "--samples", "1000",
                                  "--max-steps", "400", "--out", str(tmp_path), "--no-video"])
    assert (tmp_path / "trajectory.png").exists()
    saved = json.loads((tmp_path / "summary.json").read_text())
    assert saved["steps"] == summary["steps"] and saved["fallbacks"] == 0
    assert summary["success"] and summary["ended_by"] == ["lap_complete"], summary

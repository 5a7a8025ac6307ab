"""experiments.motion_by_speed on trails written to disk as a navigation run writes them."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from experiments import motion_by_speed as mod


def _trial(folder: Path, speed: float, steps: int, acc: float, success: bool = True) -> None:
    folder.mkdir(parents=True)
    x = np.arange(steps) * speed * 0.1
    np.savez(folder / "trail.npz", xy=np.stack([x, np.zeros(steps)], axis=1).astype(np.float32),
             vertical_acc=np.full(steps, acc, np.float32))
    (folder / "summary.json").write_text(json.dumps({"success": success, "steps": steps, "simulated_s": 0.1 * steps}))


def test_a_row_that_is_rough_only_because_it_drives_fast_matches_a_slow_smooth_one(tmp_path, capsys):
    # both rows: 2 m/s -> 1 m/s^2, 9 m/s -> 5 m/s^2; "fast" drives 9 m/s three times as long
    for row, (slow_steps, fast_steps) in {"fast": (50, 150), "slow": (150, 50)}.items():
        _trial(tmp_path / row / "1", 2.0, slow_steps, 1.0)
        _trial(tmp_path / row / "2", 9.0, fast_steps, 5.0)
    _trial(tmp_path / "slow" / "3", 9.0, 400, 50.0, success=False)  # a crash, left out by --laps-only
    assert mod.main([str(tmp_path), "--bins", "0,4,12", "--laps-only", "--reference", "slow", "--boot", "50"]) == 0
    rows = mod.read_run(tmp_path, ["fast", "slow"], laps_only=True)
    table = mod.by_speed(rows, np.array([0.0, 4.0, 12.0]))
    assert table["fast"]["mean_acc"] == pytest.approx(4.0) and table["slow"]["mean_acc"] == pytest.approx(2.0)
    assert table["fast"]["speed_matched"] == pytest.approx(3.0) == table["slow"]["speed_matched"]
    assert table["fast"]["mean_speed"] > table["slow"]["mean_speed"]
    assert table["slow"]["worlds"] == 2  # the crash is not kept
    out = capsys.readouterr().out
    assert "| fast |" in out and "minus slow" in out


def test_the_world_bootstrap_is_paired_and_seeded(tmp_path):
    # row "b" is row "a" plus 1 m/s^2 on every world; the worlds differ from one another, so the
    # rows' own intervals are wide while their paired difference is exactly +1
    for seed, acc in enumerate((1.0, 3.0, 6.0, 10.0)):
        _trial(tmp_path / "a" / str(seed), 5.0, 60, acc)
        _trial(tmp_path / "b" / str(seed), 5.0, 60, acc + 1.0)
    rows = mod.read_run(tmp_path, None, laps_only=False)
    table = mod.by_speed(rows, np.array([0.0, 12.0]), boot=200, rng=np.random.default_rng(3), reference="a")
    lo, hi = table["a"]["matched_ci"]
    assert lo < table["a"]["speed_matched"] < hi and hi - lo > 2.0
    assert table["b"]["vs_reference_ci"] == pytest.approx([1.0, 1.0])
    again = mod.by_speed(rows, np.array([0.0, 12.0]), boot=200, rng=np.random.default_rng(3), reference="a")
    assert again["a"]["matched_ci"] == table["a"]["matched_ci"]
    with pytest.raises(ValueError, match="rng"):
        mod.by_speed(rows, np.array([0.0, 12.0]), boot=10)
    with pytest.raises(ValueError, match="reference row 'c'"):
        mod.by_speed(rows, np.array([0.0, 12.0]), boot=10, rng=np.random.default_rng(0), reference="c")


def test_bad_bins_a_missing_row_and_an_empty_folder_are_named(tmp_path, capsys):
    with pytest.raises(SystemExit):
        mod.main([str(tmp_path), "--bins", "4,2"])
    assert "increasing edges" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        mod.main([str(tmp_path / "missing")])
    assert "no such folder" in capsys.readouterr().err
    _trial(tmp_path / "a" / "1", 5.0, 30, 1.0)
    with pytest.raises(SystemExit):
        mod.main([str(tmp_path), "--rows", "a", "zz"])
    assert "zz" in capsys.readouterr().err

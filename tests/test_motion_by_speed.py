"""benchmarks/motion_by_speed.py on trails written to disk as a navigation run writes them."""
from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "motion_by_speed.py"


@pytest.fixture(scope="module")
def mod():
    spec = importlib.util.spec_from_file_location("motion_by_speed", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _trial(folder: Path, speed: float, steps: int, acc: float, success: bool = True) -> None:
    folder.mkdir(parents=True)
    x = np.arange(steps) * speed * 0.1
    np.savez(folder / "trail.npz", xy=np.stack([x, np.zeros(steps)], axis=1).astype(np.float32),
             vertical_acc=np.full(steps, acc, np.float32))
    (folder / "summary.json").write_text(json.dumps({"success": success, "steps": steps, "simulated_s": 0.1 * steps}))


def test_a_row_that_is_rough_only_because_it_drives_fast_matches_a_slow_smooth_one(mod, tmp_path, capsys):
    # both rows: 2 m/s -> 1 m/s^2, 9 m/s -> 5 m/s^2; "fast" drives 9 m/s three times as long
    for row, (slow_steps, fast_steps) in {"fast": (50, 150), "slow": (150, 50)}.items():
        _trial(tmp_path / row / "1", 2.0, slow_steps, 1.0)
        _trial(tmp_path / row / "2", 9.0, fast_steps, 5.0)
    _trial(tmp_path / "slow" / "3", 9.0, 400, 50.0, success=False)  # a crash, left out by --laps-only
    assert mod.main([str(tmp_path), "--bins", "0,4,12", "--laps-only"]) == 0
    table = mod.by_speed({r: mod.row_samples(tmp_path / r, True) for r in ("fast", "slow")}, np.array([0.0, 4.0, 12.0]))
    assert table["fast"]["mean_acc"] == pytest.approx(4.0) and table["slow"]["mean_acc"] == pytest.approx(2.0)
    assert table["fast"]["speed_matched"] == pytest.approx(3.0) == table["slow"]["speed_matched"]
    assert table["fast"]["mean_speed"] > table["slow"]["mean_speed"]
    assert "| fast |" in capsys.readouterr().out


def test_bad_bins_and_an_empty_folder_are_named(mod, tmp_path):
    with pytest.raises(SystemExit):
        mod.main([str(tmp_path), "--bins", "4,2"])
    with pytest.raises(SystemExit):
        mod.main([str(tmp_path / "missing")])

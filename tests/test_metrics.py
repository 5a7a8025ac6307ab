"""Table III motion statistics on analytic signals."""
from __future__ import annotations

import math

import pytest

from offroad_env.metrics import STAT_NAMES, MotionStats, format_row


def feed_sines(ms: MotionStats, n: int, amps, omega: float) -> None:
    for k in range(n):
        s = math.sin(omega * k * ms.dt)
        ms.add(amps[0] * s, amps[1] * s, amps[2] * s, amps[3] * s)


def test_sine_mean_abs_and_max():
    dt, omega = 0.001, 2 * math.pi  # 1 Hz, 5 whole periods
    amps = (0.3, 4.0, 0.2, -0.7)
    ms = MotionStats(dt)
    feed_sines(ms, 5000, amps, omega)
    s = ms.episode_summary()
    assert s["n_samples"] == 5000
    for name, a in zip(STAT_NAMES[:4], amps):
        assert s[f"{name}_mean"] == pytest.approx(2 * abs(a) / math.pi, rel=1e-3)
        assert s[f"{name}_max"] == pytest.approx(abs(a), rel=1e-4)
    # finite-differenced accelerations of A sin(wt): A w cos(wt)
    for name, a in (("roll_acc", amps[2]), ("pitch_acc", amps[3])):
        assert s[f"{name}_mean"] == pytest.approx(2 * abs(a) * omega / math.pi, rel=2e-3)
        assert s[f"{name}_max"] == pytest.approx(abs(a) * omega, rel=2e-3)


def test_finite_difference_exact_and_first_sample_skipped():
    ms = MotionStats(0.1)
    for r, p in ((0.0, 0.0), (0.1, -0.2), (0.3, -0.2)):
        ms.add(0.0, 0.0, r, p)
    s = ms.episode_summary()
    assert s["roll_acc_mean"] == pytest.approx(1.5) and s["roll_acc_max"] == pytest.approx(2.0)
    assert s["pitch_acc_mean"] == pytest.approx(1.0) and s["pitch_acc_max"] == pytest.approx(2.0)
    ms.reset()
    ms.add(0.0, 0.0, 5.0, 5.0)  # history cleared: no difference against the old 0.3
    s = ms.episode_summary()
    assert math.isnan(s["roll_acc_mean"]) and s["roll_rate_max"] == 5.0


def test_given_accelerations_override_differences():
    ms = MotionStats(0.01)
    ms.add(0.0, 0.0, 0.0, 0.0, roll_acc=3.0, pitch_acc=-4.0)
    ms.add(0.0, 0.0, 1.0, 1.0, roll_acc=1.0, pitch_acc=0.0)
    s = ms.episode_summary()
    assert s["roll_acc_max"] == 3.0 and s["pitch_acc_mean"] == pytest.approx(2.0)
    with pytest.raises(ValueError, match="both"):
        ms.add(0.0, 0.0, 0.0, 0.0, roll_acc=1.0)


def test_step_windows_and_episode():
    ms = MotionStats(0.5)
    ms.add(1.0, 0.0, 0.0, 0.0)
    ms.add(-3.0, 0.0, 1.0, 0.0)
    w1 = ms.step_summary()
    ms.add(2.0, 0.0, 1.0, 0.0)
    w2 = ms.step_summary()
    assert w1["vertical_vel_mean"] == pytest.approx(2.0) and w1["vertical_vel_max"] == 3.0
    assert w2["vertical_vel_mean"] == 2.0 and w2["n_samples"] == 1
    assert w1["roll_acc_max"] == pytest.approx(2.0)
    assert w2["roll_acc_max"] == pytest.approx(0.0)  # difference across the window boundary
    e = ms.episode_summary()
    assert e["vertical_vel_mean"] == pytest.approx(2.0) and e["vertical_vel_max"] == 3.0
    empty = ms.step_summary()
    assert empty["n_samples"] == 0 and math.isnan(empty["vertical_vel_mean"])


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), -float("inf"), "x", None])
def test_non_finite_rejected(bad):
    ms = MotionStats(0.01)
    with pytest.raises(ValueError, match="vertical_acc"):
        ms.add(0.0, bad, 0.0, 0.0)
    with pytest.raises(ValueError, match="roll_acc"):
        ms.add(0.0, 0.0, 0.0, 0.0, roll_acc=bad if bad is not None else float("nan"),
               pitch_acc=0.0)
    assert ms.episode_summary()["n_samples"] == 0  # nothing half-added


@pytest.mark.parametrize("dt", [0.0, -0.1, float("nan"), float("inf")])
def test_bad_dt(dt):
    with pytest.raises(ValueError, match="dt"):
        MotionStats(dt)


def test_format_row_table3_order():
    summary = {}
    for i, name in enumerate(STAT_NAMES):
        summary[f"{name}_mean"] = i + 0.1
        summary[f"{name}_max"] = i + 0.9
    row = format_row(summary, 0.46, "Elevation Based")
    assert row.endswith(r"\\")
    cells = [c.strip() for c in row[:-2].split("&")]
    assert cells[:2] == ["Elevation Based", "0.46"]
    assert [float(c) for c in cells[2:]] == pytest.approx(
        [v for i in range(6) for v in (i + 0.1, i + 0.9)])
    assert MotionStats.format_row(summary, 1.0) == format_row(summary, 1.0)
    with pytest.raises(ValueError, match="success_rate"):
        format_row(summary, 1.5)
    del summary["pitch_acc_max"]
    with pytest.raises(ValueError, match="pitch_acc_max"):
        format_row(summary, 0.5)


def test_start_run_pools_trials_without_cross_trial_difference():
    ms = MotionStats(0.1)
    ms.add(1.0, 0.0, 0.0, 0.0)
    ms.add(1.0, 0.0, 0.1, 0.0)
    ms.start_run()
    ms.add(3.0, 0.0, 9.0, 0.0)  # no (9.0 - 0.1) / 0.1 spike across the trials
    ms.add(3.0, 0.0, 9.2, 0.0)
    s = ms.episode_summary()
    assert s["n_samples"] == 4 and s["vertical_vel_mean"] == pytest.approx(2.0)
    assert s["roll_acc_max"] == pytest.approx(2.0) and s["roll_acc_mean"] == pytest.approx(1.5)

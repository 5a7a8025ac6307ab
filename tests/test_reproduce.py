"""``python -m experiments.reproduce --quick``: every stage of the paper's comparison on tiny
worlds, with the real env, controller, networks and shipped policies; the tables come from the
trials' own files and a second call reuses the trials."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from experiments import reproduce as rep
from experiments.navigation import NavigationRun
from offroad_env.metrics import STAT_NAMES


def _recomputed_row(trial_dirs: list[Path]) -> list[float]:
    """A table row recomputed from the trials' summary.json files: laps, trials, then per
    statistic the mean of the trials' means and the max of their maxima."""
    runs = [json.loads((d / "summary.json").read_text()) for d in trial_dirs]
    vals = [float(sum(r["success"] for r in runs)), float(len(runs))]
    for n in STAT_NAMES:
        vals += [float(np.mean([r["motion"][f"{n}_mean"] for r in runs])), max(r["motion"][f"{n}_max"] for r in runs)]
    return vals


@pytest.fixture(scope="module")
def quick(tmp_path_factory):
    out = tmp_path_factory.mktemp("results")
    return out, rep.reproduce(rep.ReproduceConfig(out=str(out), quick=True))


def test_table3_rows_come_from_the_trials(quick) -> None:
    out, _ = quick
    t3 = out / "table3"
    csv = (t3 / "table.csv").read_text().splitlines()
    assert [line.split(",")[0] for line in csv[1:]] == list(rep.TABLE3_ROWS)
    assert all(len(line.split(",")) == 4 + 2 + 12 for line in csv)
    for line in csv[1:]:
        cells = line.split(",")
        got = [float(cells[1]), float(cells[2])] + [float(v) for v in cells[6:]]
        trial_dirs = sorted((t3 / cells[0].replace(":", "_")).iterdir())
        assert len(trial_dirs) == 1 and (trial_dirs[0] / "trail.npz").exists()
        assert got == pytest.approx(_recomputed_row(trial_dirs), rel=1e-5)
        assert 1 <= json.loads((trial_dirs[0] / "summary.json").read_text())["steps"] <= NavigationRun().quick_form().max_steps
    assert (t3 / "trajectories.png").stat().st_size > 10_000
    ride = json.loads((t3 / "motion_by_speed.json").read_text())  # the SMPPI rows' ride at equal speeds
    assert list(ride) == [r for r in rep.TABLE3_ROWS if not r.startswith("sb3:")]
    assert all(r["worlds"] == 1 and r["periods"] > 0 and len(r["matched_ci"]) == 2 for r in ride.values())
    assert "minus metaverse, 95 % interval" in (t3 / "motion_by_speed.md").read_text()
    assert (t3 / "motion_by_speed.png").stat().st_size > 10_000


def test_the_lap_table_reads_the_policy_trials_too(quick) -> None:
    """navigation_table's rows over the protocol's trials: every Table III row once, the SB3
    policies (whose attempts record no dynamics or K) by their policy file."""
    from experiments.navigation_table import rows

    out, _ = quick
    got = rows([out / "table3"])
    assert len(got) == len(rep.TABLE3_ROWS)
    policies = sorted(r["name"] for r in got if "sb3:" in r["name"])
    assert policies == ["fast / sb3:ppo_fast.zip", "metaverse / sb3:ppo_learned.zip", "metaverse / sb3:sac_learned.zip"]
    for r in got:
        assert r["n"] == 1 and 0 <= r["k"] <= 1
        assert ("K = " in r["name"]) == ("sb3:" not in r["name"])


def test_table4_bump_types_come_from_the_scored_labels(quick) -> None:
    out, _ = quick
    summary = json.loads((out / "table4" / "adaptation.json").read_text())
    assert set(summary["rows"]) == {"metaverse_static", "metaverse"}
    from experiments.adaptation import BUMP_TYPES

    for row, per_bump in summary["bump_types"].items():
        tr = np.load(out / "table4" / row / "2000" / "trail.npz")
        assert len(tr["scored"]) == sum(v["labels"] for v in per_bump.values()) > 0
        sel = tr["scored_region"] % 3 == 0
        assert sel.any()  # the quick drive reaches bump #1 (~10,800 of ~11,900 labels at 100 steps)
        assert per_bump[BUMP_TYPES[0]]["measured_mean"] == pytest.approx(float(tr["scored"][sel, 3].mean()), rel=1e-5)
        # adaptation swapped weights in at least once (first at step ~42, then every 2 s), the static map never
        assert (len(tr["updates"]) >= 1) == (row == "metaverse")
        assert len(tr["step_region"]) == len(tr["xy"]) and len(tr["update_delay_s"]) == len(tr["updates"])
        assert tr["step_region"][0] == 0  # the drive starts at the course's arc 0, in region 0
    tr = np.load(out / "table4" / "metaverse" / "2000" / "trail.npz")
    from traversability.online_config import OnlineConfig

    # each swap's newest label had settled (settle_s) before the update that used it was submitted
    assert np.all(tr["update_delay_s"] >= OnlineConfig().settle_s - 1e-6) and np.all(tr["update_window_s"] > 0)
    from experiments.adaptation import weights_type_match

    match = summary["weights_type_match"]  # pooled over the one adapted trial: that trial's figures
    expected = weights_type_match(tr["step_region"] % 3, tr["updates"], tr["update_delay_s"], tr["update_window_s"])
    assert match == {**expected, "trials": 1, "trials_skipped": 0} and match["steps"] > 0
    assert (out / "table4" / "vertical_acc.png").exists() and (out / "table4" / "rotation.png").exists()


def test_weights_type_match_reads_each_swaps_label_window() -> None:
    from experiments.adaptation import weights_type_match

    types = np.array([0] * 50 + [1] * 50)
    # weights swapped in at step 30, their newest label 0.5 s before, a 1 s window: steps 15-24, type 0;
    # they stay in use to the end: the 20 steps 30-49 are on type 0, the 50 steps 50-99 are not
    m = weights_type_match(types, np.array([30]), np.array([0.5]), np.array([1.0]))
    assert m == {"steps": 70, "all_same": pytest.approx(20 / 70), "mean_share": pytest.approx(20 / 70)}
    # a second swap at step 60 reads steps 45-54: half on each type, in use on type 1 for 40 steps
    m = weights_type_match(types, np.array([30, 60]), np.array([0.5, 0.5]), np.array([1.0, 1.0]))
    assert m["steps"] == 70 and m["all_same"] == pytest.approx(20 / 70)
    assert m["mean_share"] == pytest.approx((20 + 10 * 0.0 + 40 * 0.5) / 70)
    assert weights_type_match(types, np.array([], int), np.array([]), np.array([])) is None  # the static map
    # a window reaching back before the first step is cut at step 0: swap at 10 reads steps 0-4
    m = weights_type_match(np.array([1] * 5 + [0] * 95), np.array([10]), np.array([0.5]), np.array([1.0]))
    assert m["steps"] == 90 and m["all_same"] == 0.0 and m["mean_share"] == 0.0
    # a swap whose delay was not measured credits no step
    assert weights_type_match(types, np.array([30]), np.array([np.nan]), np.array([1.0])) is None


def test_table2_has_the_pointwise_row_and_the_report_every_table(quick) -> None:
    out, summary = quick
    table2 = (out / "table2" / "table2.md").read_text()
    assert "| pointwise | no |" in table2 and "| METAVerse | yes" in table2
    report = Path(summary["report"]).read_text()
    for title in ("Table II", "Table III", "Table IV"):
        assert f"## {title}" in report
    assert "speed-matched" in report  # Table III's ride at equal speeds
    assert "host: " in report and set(summary["wall_s"]) == set(rep.STAGES)


def test_a_second_call_reuses_the_trials(quick, capsys) -> None:
    out, _ = quick
    capsys.readouterr()
    rep.run_table3(rep.ReproduceConfig(out=str(out), quick=True))
    assert f"{len(rep.TABLE3_ROWS)} reused" in capsys.readouterr().err


def _saved_trial(out: Path, key: str, which: str) -> tuple[dict, Path]:
    """The first saved Table III summary that holds ``key`` (and, for ``which`` given, a record
    that names it), with its path."""
    for path in sorted((out / "table3").glob("*/*/summary.json")):
        s = json.loads(path.read_text())
        if key in s and (not which or any(k.endswith(which) for k in s[key])):
            return s, path
    raise AssertionError(f"no saved trial recorded {key!r}")


def _rerun_reuses_all_but_it(out: Path, capsys, s: dict, path: Path) -> dict:
    """Write the altered summary ``s`` to ``path``, run Table III again: every trial but that one
    is reused. Returns the trial's summary as written anew."""
    path.write_text(json.dumps(s))
    capsys.readouterr()
    rep.run_table3(rep.ReproduceConfig(out=str(out), quick=True))
    assert f"{len(rep.TABLE3_ROWS) - 1} reused" in capsys.readouterr().err
    return json.loads(path.read_text())


def test_a_trial_whose_weights_changed_is_run_again(quick, capsys) -> None:
    """A saved trial records the sha256 of the weight files it read; one whose record no longer
    matches the file (new shipped weights) is not reused."""
    out, _ = quick
    s, path = _saved_trial(out, "weights", "_cpu.pt")  # a learned-map trial
    s["weights"] = {k: "0" * 64 for k in s["weights"]}
    assert _rerun_reuses_all_but_it(out, capsys, s, path)["weights"] != s["weights"]  # digests recorded anew


def test_a_trial_run_under_another_running_cost_is_run_again(quick, capsys) -> None:
    """A saved SMPPI trial records the harness's running cost (eq. 4's weights among it); one run
    under another (here the paper's alpha3 = 1) is not reused."""
    out, _ = quick
    s, path = _saved_trial(out, "harness_cost", "")
    s["harness_cost"] = {**s["harness_cost"], "alpha_speed": 1.0}
    assert _rerun_reuses_all_but_it(out, capsys, s, path)["harness_cost"]["alpha_speed"] == 2.0  # the harness's


def test_table2_is_scored_again_when_the_shipped_weights_change(tmp_path, monkeypatch) -> None:
    """Table II is reused only while ``table2/weights.json`` holds the shipped files' digests (the
    evaluation itself is replaced by a recorder here: what is tested is the decision)."""
    import traversability.evaluate as ev

    calls = []
    monkeypatch.setattr(ev, "evaluate", lambda *a, **k: calls.append(a) or {"scored": len(calls)})
    monkeypatch.setattr(rep, "ensure_heldout", lambda cfg: tmp_path)
    cfg = rep.ReproduceConfig(out=str(tmp_path), quick=True)
    (tmp_path / "table2").mkdir()
    (tmp_path / "table2" / "eval.json").write_text('{"scored": 0}')  # a table without a weights record
    assert rep.run_table2(cfg) == {"scored": 1}
    (tmp_path / "table2" / "eval.json").write_text('{"scored": 1}')
    assert rep.run_table2(cfg) == {"scored": 1} and len(calls) == 1  # same weights: reused
    record = tmp_path / "table2" / "weights.json"
    record.write_text(json.dumps({k: "0" * 64 for k in json.loads(record.read_text())}))
    assert rep.run_table2(cfg) == {"scored": 2}  # other weights: scored again


def test_the_report_marks_a_stage_it_did_not_rerun_and_drops_a_stale_one(quick) -> None:
    """``results.md`` of a call that ran only Table III: Table II's saved table is reported (its
    weights unchanged) and flagged as not rerun; once its weights record or a Table IV trial's
    digests no longer match the files, that stage's table is replaced by a stale notice."""
    out, _ = quick
    cfg = rep.ReproduceConfig(out=str(out), quick=True, stages=("table3",))
    text = rep.write_report(cfg, {"table3": 1.0}, "cmd").read_text()
    assert "Saved by an earlier call" in text and "| Method | Adaptation |" in text and "stale" not in text
    record = out / "table2" / "weights.json"
    record.write_text(json.dumps({k: "0" * 64 for k in json.loads(record.read_text())}))
    results = out / "table4" / "results.json"
    r = json.loads(results.read_text())
    run = next(iter(r["rows"].values()))["runs"][0]
    run["weights"] = {k: "0" * 64 for k in run["weights"]}
    results.write_text(json.dumps(r))
    text = rep.write_report(cfg, {"table3": 1.0}, "cmd").read_text()
    assert "| Method | Adaptation |" not in text and "stale: scored with weight files" in text
    assert "stale: 1 of 2 trials read weight files that changed since" in text
    assert "## Table III" in text and "| Elevation Based |" in text  # the stage this call ran
    run["sim_config_sha256"] = "0" * 64  # a trial of a simulator whose defaults changed since
    results.write_text(json.dumps(r))
    text = rep.write_report(cfg, {"table3": 1.0}, "cmd").read_text()
    assert ("stale: 1 of 2 trials read weight files that changed since; "
            "1 of 2 trials ran under another simulator configuration") in text

"""Training, resuming, torchrun and evaluation of the METAVerse network on a tiny real collection."""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from offroad_env.collect import collect
from traversability.episode_format import FOOTPRINT_ROLES
from traversability.episode_reader import open_dataset
from traversability.evaluate import EvalConfig, evaluate
from traversability.ground_truth import GROUND, RIM, role_grid
from traversability.grid import BevGrid
from traversability.model import CheckpointError, load_checkpoint
from traversability.train import TrainConfig, train

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def tiny_data(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("tiny_sim")
    collect(d, n_episodes=2, episode_seconds=20.0, seed=3, workers=1, preset="tiny", progress=False,
            lead_in=1.0, lead_out=1.0)
    return d


def test_episodes_carry_ground_truth_footprints(tiny_data):
    eps = open_dataset(tiny_data).episodes
    for ep in eps:
        assert ep.footprints.shape[1] == 7 and len(ep.footprints) == len(ep.footprint_role) > 0
        assert np.all(ep.footprints[:, 3:5] > 0)
        assert set(ep.footprint_role.tolist()) <= set(range(len(FOOTPRINT_ROLES)))


def test_role_grid_marks_footprints_in_the_vehicle_frame():
    g = BevGrid(0.0, 8.0, -4.0, 4.0, 0.5)
    # a 1 m x 0.5 m half-extent rectangle obstacle 5 m ahead of a vehicle at (10, 0) facing +y
    fp = np.array([[10.0, 5.0, np.pi / 2, 1.0, 0.5, 1.0, 0.0],  # world x 10, y 5: 5 m ahead
                   [10.02, 2.01, 0.0, 0.05, 0.05, 1.0, 1.0]])  # a 5 cm stem 2 m ahead
    roles = np.array([FOOTPRINT_ROLES.index("obstacle"), FOOTPRINT_ROLES.index("vegetation")])
    r = role_grid(fp, roles, np.array([10.0, 0.0, 0.0, 0.0, 0.0, np.pi / 2]), g)
    ob = np.argwhere(r == FOOTPRINT_ROLES.index("obstacle"))
    xc, yc = g.cell_centres()
    assert len(ob) > 0
    assert np.all(np.abs(xc[ob[:, 0]] - 5.0) <= 1.0 + 1e-9) and np.all(np.abs(yc[ob[:, 1]]) <= 0.5 + 1e-9)
    veg = np.argwhere(r == FOOTPRINT_ROLES.index("vegetation"))
    assert len(veg) == 1 and xc[veg[0, 0]] == pytest.approx(2.25) and yc[veg[0, 1]] == pytest.approx(-0.25)
    assert (r == GROUND).sum() == r.size - len(ob) - 1


def test_rim_rule_excludes_the_low_edge_of_a_rock_but_not_a_trunk():
    g = BevGrid(0.0, 8.0, -4.0, 4.0, 0.2)
    ob = FOOTPRINT_ROLES.index("obstacle")
    # a dome of radius 1 m and height 1 m 4 m ahead (vehicle at the origin facing +x), a trunk of
    # radius 0.3 m 4 m ahead and 2.5 m to the left
    fp = np.array([[4.0, 0.0, 0.0, 1.0, 1.0, 1.0, 1.0], [4.0, 2.5, 0.0, 0.3, 0.3, 6.0, 1.0]])
    r = role_grid(fp, np.array([ob, ob]), np.zeros(6), g)
    xc, yc = g.cell_centres()
    X, Y = np.meshgrid(xc, yc, indexing="ij")
    rho = np.hypot(X - 4.0, Y)
    # the dome stands >= 0.3 m where rho^2 <= 0.7: obstacle inside, rim outside, ground beyond
    assert np.all(r[(rho < 0.8)] == ob)
    assert np.all(r[(rho > 0.86) & (rho < 0.98)] == RIM)
    assert np.all(r[rho > 1.02][np.hypot(X - 4.0, Y - 2.5)[rho > 1.02] > 0.45] == GROUND)
    trunk = np.hypot(X - 4.0, Y - 2.5) <= 0.3
    assert trunk.any() and np.all(r[trunk] == ob)  # no rim: vertical sides
    flat = role_grid(fp, np.array([ob, ob]), np.zeros(6), g, min_obstacle_height=0.0)
    assert not np.any(flat == RIM)


@pytest.mark.parametrize("mode", ["baseline", "meta"])
def test_training_writes_checkpoints_logs_and_resumes(tiny_data, tmp_path, mode):
    tc = TrainConfig.for_preset(mode, "tiny", epochs=2, steps_per_epoch=1, workers=0)
    final = train(tc, tiny_data, tmp_path, progress=False)
    model, payload = load_checkpoint(final, preset="tiny", kind="metaverse" if mode == "meta" else "baseline")
    assert payload["extra"]["progress"]["global_step"] == 2 and payload["label_scale"] > 0
    assert set(payload["train_config"]["split"]) == {"train", "val", "test"}
    assert list((tmp_path / "tb").iterdir())  # TensorBoard event file
    # resuming a finished run does nothing more and keeps the weights
    again = train(tc, tiny_data, tmp_path, resume=True, progress=False)
    m2, p2 = load_checkpoint(again)
    assert p2["extra"]["progress"]["global_step"] == 2
    assert all(torch.equal(a, b) for a, b in zip(model.state_dict().values(), m2.state_dict().values()))
    # one more epoch continues from the optimiser state
    more = train(TrainConfig.for_preset(mode, "tiny", epochs=3, steps_per_epoch=1, workers=0), tiny_data,
                 tmp_path, resume=True, progress=False)
    assert load_checkpoint(more)[1]["extra"]["progress"]["global_step"] == 3
    other = "baseline" if mode == "meta" else "meta"
    with pytest.raises(CheckpointError, match="last.pt"):
        train(TrainConfig.for_preset(other, "tiny", workers=0), tiny_data, tmp_path, resume=True, progress=False)


def test_same_seed_same_weights(tiny_data, tmp_path):
    tc = TrainConfig.for_preset("meta", "tiny", epochs=1, steps_per_epoch=1, workers=0)
    a = load_checkpoint(train(tc, tiny_data, tmp_path / "a", progress=False))[0]
    b = load_checkpoint(train(tc, tiny_data, tmp_path / "b", progress=False))[0]
    assert all(torch.equal(x, y) for x, y in zip(a.state_dict().values(), b.state_dict().values()))


def test_two_process_torchrun_matches_one_process(tiny_data, tmp_path):
    """Data parallel over tasks: 2 gloo processes x 1 task = 1 process x 2 tasks (same meta-gradient)."""
    args = ["-m", "traversability.train", "meta", "--data", str(tiny_data), "--preset", "tiny", "--epochs", "1",
            "--steps-per-epoch", "1", "--tasks-per-step", "2", "--workers", "0", "--no-progress"]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    run = subprocess.run([sys.executable, "-m", "torch.distributed.run", "--nproc-per-node", "2",
                          "--master-port", "29517", *args, "--out", str(tmp_path / "ddp")],
                         cwd=ROOT, env=env, capture_output=True, text=True, timeout=240)
    assert run.returncode == 0, run.stderr[-3000:]
    single = subprocess.run([sys.executable, *args, "--out", str(tmp_path / "one")], cwd=ROOT, env=env,
                            capture_output=True, text=True, timeout=240)
    assert single.returncode == 0, single.stderr[-3000:]
    a = load_checkpoint(tmp_path / "ddp" / "final.pt")[0].state_dict()
    b = load_checkpoint(tmp_path / "one" / "final.pt")[0].state_dict()
    for k in a:
        torch.testing.assert_close(a[k], b[k], rtol=1e-4, atol=1e-6)


def test_evaluate_writes_tables_and_figures(tiny_data, tmp_path):
    base = train(TrainConfig.for_preset("baseline", "tiny", workers=0), tiny_data, tmp_path / "b", progress=False)
    meta = train(TrainConfig.for_preset("meta", "tiny", workers=0), tiny_data, tmp_path / "m", progress=False)
    s = evaluate(tiny_data, base, meta, tmp_path / "eval", EvalConfig(max_steps=2, max_windows=2, nontrav_frames=3),
                 progress=False, split="val", extra={"META (copy)": meta})
    for name in ("table2.md", "table2.csv", "fig4a.png", "nontrav.md", "nontrav.csv", "frame.png", "frame_models.png", "eval.json"):
        assert (tmp_path / "eval" / name).stat().st_size > 0
    rows = s["table2"]
    assert rows[0] == ["Method", "Adaptation", "unpaved", "grassland", "profiled_road", "rough", "all"]
    assert [r[0] for r in rows[1:6]] == ["Baseline", "METAVerse", "METAVerse", "META (copy)", "META (copy)"]
    assert rows[4][2:] == rows[2][2:]  # the same checkpoint scores the same
    curves = json.loads((tmp_path / "eval" / "eval.json").read_text())["curves"]
    n_a = TrainConfig.for_preset("meta", "tiny").inner_steps
    assert len(curves["metaverse"]) == max(2, n_a) + 1 and np.all(np.isfinite(curves["metaverse"]))
    # the table's METAVerse rows are the curve at step 0 and at N_A steps
    assert float(rows[2][-1]) == pytest.approx(curves["metaverse"][0], abs=1e-3)
    assert float(rows[3][-1]) == pytest.approx(curves["metaverse"][n_a], abs=1e-3)
    boot = s["table2_intervals"]  # the episode bootstrap, when two or more episodes were scored
    if boot is not None:
        r2 = boot["rows"]["R^2 METAVerse, adaptation no"]
        var = float(rows[-2][-1]) if rows[-2][0] == "(label variance)" else float("nan")
        assert r2["point"][-1] == pytest.approx(1 - float(rows[2][-1]) / var, abs=0.05)
        assert (tmp_path / "eval" / "table2_intervals.md").stat().st_size > 0


@pytest.mark.timeout(450)
def test_reproduce_runs_every_stage_from_nothing(tmp_path):
    """The one command (tiny sizes): collect, both trainings side by side, evaluation, stage times.
    The trainings and evaluations get one torch thread (the later ``--threads 1`` wins over the
    command's own 2): beside a busy core, two threads took 44 s / 32 s of train / evaluate, one 8 s / 4.5 s."""
    out, data = tmp_path / "out", tmp_path / "data"
    cmd = [sys.executable, "-m", "traversability.reproduce", "--out", str(out), "--data", str(data),
           "--preset", "tiny", "--episodes", "2", "--seconds", "20", "--collect-preset", "tiny",
           "--collect-args=--no-progress --lead-in 1 --lead-out 1", "--train-args=--no-progress --threads 1",
           "--eval-split", "val", "--eval-args=--max-windows 2 --nontrav-frames 2 --no-progress --threads 1",
           "--nontrav-minutes", "0.05", "--nontrav-steps", "3", "--heldout", str(tmp_path / "heldout"),
           "--heldout-episodes", "2", "--heldout-seconds", "10"]
    run = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=400)
    assert run.returncode == 0, (run.stdout[-2000:], run.stderr[-3000:])
    stages = json.loads((out / "reproduce.json").read_text())["stages"]
    assert set(stages) == {"collect_s", "diagnose_s", "train_s", "nontrav_s", "evaluate_s", "heldout_s",
                           "total_s"} and stages["total_s"] > 0
    assert (out / "eval" / "table2.md").exists() and (out / "meta" / "final.pt").exists()
    assert (out / "eval_heldout" / "table2.md").exists() and (out / "diagnose" / "table.md").exists()
    assert len(list(data.glob("ep*.h5"))) == 2


def test_nontrav_branch_retraining_leaves_the_cost_branch_untouched(tiny_data, tmp_path):
    from traversability.train_nontrav import train_nontrav

    base = train(TrainConfig.for_preset("baseline", "tiny", workers=0), tiny_data, tmp_path / "b", progress=False)
    out = train_nontrav(base, tiny_data, tmp_path / "nt.pt", max_steps=3, frames_per_step=2, progress=False)
    a, pa = load_checkpoint(base)
    b, pb = load_checkpoint(out, kind="baseline", preset="tiny")
    changed = {k for k in a.state_dict() if not torch.equal(a.state_dict()[k], b.state_dict()[k])}
    assert changed and all(k.startswith("nontrav_") for k in changed)
    assert pb["train_config"]["nontrav"]["steps"] == 3 and pb["label_scale"] == pa["label_scale"]
    # the branch given the ray evidence: a new input convolution, the cost branch still untouched
    rays = train_nontrav(base, tiny_data, tmp_path / "nt_rays.pt", max_steps=2, frames_per_step=2, progress=False,
                         rays=True)
    r, pr = load_checkpoint(rays, kind="baseline", preset="tiny")
    assert r.cfg.nontrav_rays and pr["train_config"]["nontrav"]["rays"] is True
    assert r.nontrav_conv.in_channels == a.nontrav_conv.in_channels + 2
    assert all(torch.equal(v, r.state_dict()[k]) for k, v in a.state_dict().items() if not k.startswith("nontrav_"))
    from traversability.evaluate_nontrav import evaluate_nontrav

    sweeps = evaluate_nontrav(tiny_data, {"heights": out, "rays": rays}, tmp_path / "ntv", split="all", frames=4)
    assert set(sweeps) == {"heights", "rays"} and (tmp_path / "ntv" / "nontrav.md").exists()
    scored = sweeps["rays"][0.4]
    assert sum(scored[role]["cells"] for role in ("obstacle", "vegetation", "bump", "puddle", "ground")) > 0
    from traversability.train_nontrav import copy_branch

    meta = train(TrainConfig.for_preset("meta", "tiny", workers=0), tiny_data, tmp_path / "m", progress=False)
    c, pc = load_checkpoint(copy_branch(meta, out, tmp_path / "m_nt.pt"), kind="metaverse")
    m0 = load_checkpoint(meta)[0].state_dict()
    for k, v in c.state_dict().items():
        assert torch.equal(v, b.state_dict()[k] if k.startswith("nontrav_") else m0[k])

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from controllers.dynamics.base import PastContext, RolloutDynamics, rollout_by_steps
from controllers.dynamics.bicycle import BicycleConfig, KinematicBicycle
from controllers.dynamics.ensemble import EnsembleConfig, ProbabilisticEnsemble
from controllers.dynamics.synthetic import synthetic_sequences
from controllers.dynamics.checkpoint import load_ensemble, save_ensemble
from controllers.dynamics.training import TrainConfig, train_ensemble


def test_bicycle_straight_turn_and_speed_lag():
    m = KinematicBicycle()
    assert isinstance(m, RolloutDynamics)
    T = 60
    A = torch.zeros(T, 3, 2)
    A[:, 1, 0] = 0.5  # left turn
    A[:, 2, 0] = -0.5  # right turn
    A[:, :, 1] = (2 * 6.0 / 15.0) - 1.0  # v* = 6 m/s
    traj = rollout_by_steps(m, torch.tensor([0.0, 0.0, 0.0, 2.0]), A)
    assert torch.allclose(traj[:, 0, 1], torch.zeros(T), atol=1e-5)
    assert traj[-1, 1, 2] > 0.5 and traj[-1, 2, 2] < -0.5
    assert abs(float(traj[-1, 0, 3]) - 6.0) < 0.05
    # accel limit: speed rises by at most accel_max * dt per step
    assert float((traj[1:, 0, 3] - traj[:-1, 0, 3]).max()) <= m.config.accel_max * m.config.dt + 1e-5


def test_bicycle_vectorised_rollout_matches_steps():
    m = KinematicBicycle()
    g = torch.Generator().manual_seed(0)
    A = torch.rand(40, 64, 2, generator=g) * 2 - 1
    s0 = torch.tensor([0.0, 0.0, 0.0, 7.0])
    assert torch.allclose(m.rollout(s0, A), rollout_by_steps(m, s0, A), atol=1e-4)


def test_bicycle_rollout_results_survive_the_next_rollout():
    """The rollout reuses scratch buffers between calls: what it returned must not change."""
    model = KinematicBicycle()
    g = torch.Generator().manual_seed(3)
    a1, a2 = torch.rand(12, 50, 2, generator=g) * 2 - 1, torch.rand(12, 50, 2, generator=g) * 2 - 1
    s0 = torch.tensor([0.5, -1.0, 0.3, 4.0])
    first = model.rollout(s0, a1)
    kept = first.clone()
    second = model.rollout(s0, a2)
    assert torch.equal(first, kept) and not torch.equal(first, second)
    assert torch.equal(model.rollout(s0, a1), kept)  # same input, same floats, scratch or not


@pytest.mark.parametrize("field,kw", [("wheelbase", {"wheelbase": 0.0}), ("delta_max", {"delta_max": 2.0}),
                                      ("dt", {"dt": float("nan")})])
def test_bicycle_bad_config(field, kw):
    with pytest.raises(ValueError, match=field):
        BicycleConfig(**kw)


@pytest.mark.parametrize("field,kw", [("n_members", {"n_members": 0}), ("hidden", {"hidden": 0}),
                                      ("propagation", {"propagation": "ts2"}), ("n_layers", {"n_layers": 1})])
def test_ensemble_bad_config(field, kw):
    with pytest.raises(ValueError, match=field):
        EnsembleConfig(**kw)


def test_train_config_bad_field():
    with pytest.raises(ValueError, match="val_fraction"):
        TrainConfig(val_fraction=1.5)


def test_ts_inf_and_ts1_propagation():
    cfg = EnsembleConfig(hidden=16, n_members=5)
    m = ProbabilisticEnsemble(cfg, generator=torch.Generator().manual_seed(1))
    B = 50
    s = torch.tensor([0.0, 0.0, 0.0, 5.0]).expand(B, 4)
    a = torch.tensor([0.2, 0.1]).expand(B, 2)
    past = PastContext(torch.full((4,), 5.0), torch.zeros(4), torch.zeros(4, 2))
    h = m.init_history(B, past, torch.device("cpu"), torch.Generator().manual_seed(2))
    nxt, _ = m.step_with(s, a, h, ts1=False, sample=False)
    groups = nxt.view(5, 10, 4)
    assert torch.allclose(groups, groups[:, :1].expand_as(groups))  # one member per group
    assert (groups[:, 0] - groups[0, 0]).abs().sum() > 0  # members differ
    n1, _ = m.step_with(s, a, h, ts1=True, sample=False)
    n2, _ = m.step_with(s, a, h, ts1=True, sample=False)
    member_out = groups[:, 0]
    # TS1: every particle gets some member's output, re-drawn each step
    assert all(((member_out - p).abs().sum(-1) < 1e-5).any() for p in n1)
    assert not torch.allclose(n1, n2)
    ns, h2 = m.step_with(s, a, h, ts1=False, sample=True)
    assert torch.isfinite(ns).all() and h2.past.shape == (B, 3, 4)
    # batch not divisible by E
    n3, _ = m.step(s[:7], a[:7], m.init_history(7, past, torch.device("cpu")))
    assert n3.shape == (7, 4) and torch.isfinite(n3).all()


@pytest.fixture(scope="module")
def trained():
    seqs = synthetic_sequences(30, 100, np.random.default_rng(0))
    cfg = TrainConfig(ensemble=EnsembleConfig(hidden=32), epochs=25, batch_size=128, progress=False)
    return train_ensemble(seqs, cfg, torch.Generator().manual_seed(0))


def test_training_lowers_nll_and_beats_kinematic(trained):
    model, rep = trained
    assert rep.n_val_sequences == 6 and rep.n_train_sequences == 24
    assert rep.val_nll < rep.val_nll_init - 1.0
    # the synthetic vehicle has understeer, drag and a slower speed lag: the kinematic model drifts
    assert rep.one_step_pos_err_ensemble < 0.5 * rep.one_step_pos_err_bicycle
    assert rep.open_loop_final_pos_err_ensemble < 0.5 * rep.open_loop_final_pos_err_bicycle


def test_save_load_round_trip(trained, tmp_path):
    model, _ = trained
    pt, js = save_ensemble(model, tmp_path / "ens")
    assert pt.exists() and js.exists() and not list(tmp_path.glob("*.tmp"))
    assert json.loads(js.read_text())["config"]["hidden"] == 32
    m2 = load_ensemble(tmp_path / "ens")
    x = torch.randn(5, 7, model.config.in_dim, generator=torch.Generator().manual_seed(3))
    with torch.no_grad():
        for u, v in zip(model(x), m2(x)):
            assert torch.equal(u, v)
    assert torch.equal(m2.in_std, model.in_std) and torch.equal(m2.out_mean, model.out_mean)


def test_loading_weights_does_not_import_the_trainer():
    """controllers/dynamics/checkpoint.py loads the shipped weights without the trainer or the CLI."""
    code = ("import sys; from controllers.dynamics.checkpoint import load_ensemble; "
            "load_ensemble('controllers/dynamics/weights/ensemble'); "
            "print(sorted(m for m in sys.modules if m.startswith('controllers.dynamics.')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         cwd=Path(__file__).resolve().parents[1]).stdout
    assert "controllers.dynamics.training" not in out and "controllers.dynamics.train'" not in out, out


def test_train_module_keeps_the_old_names():
    from controllers.dynamics import checkpoint, evaluation, train, training

    assert train.load_ensemble is checkpoint.load_ensemble and train.save_ensemble is checkpoint.save_ensemble
    assert train.train_ensemble is training.train_ensemble and train.TrainConfig is training.TrainConfig
    assert train.heldout_table is evaluation.heldout_table and train.REPORT_BICYCLE is evaluation.REPORT_BICYCLE


def test_training_rejects_bad_sequences():
    seqs = synthetic_sequences(3, 20, np.random.default_rng(0))
    seqs[1][0][5, 0] = math.nan
    with pytest.raises(ValueError, match="non-finite"):
        train_ensemble(seqs, TrainConfig(epochs=1, progress=False))


@pytest.mark.parametrize("batch", [1, 2, 3, 7])
def test_ensemble_steps_batches_smaller_than_or_not_divisible_by_the_members(batch):
    model = ProbabilisticEnsemble(EnsembleConfig(hidden=16))
    h = model.init_history(batch, None, torch.device("cpu"), torch.Generator().manual_seed(0))
    x, _ = model.step(torch.zeros(batch, 4), torch.zeros(batch, 2), h)
    assert x.shape == (batch, 4) and torch.isfinite(x).all()


@pytest.mark.parametrize("activation", ["silu", "hardswish", "relu"])
@pytest.mark.parametrize("batch", [2, 7, 64])
@pytest.mark.parametrize("layers_history", [(4, 4), (2, 1)])
def test_ensemble_fast_rollout_matches_steps(activation, batch, layers_history):
    """The vectorised ts_inf rollout (folded normalisers, feature-major buffer) equals stepping,
    with and without hidden-to-hidden layers and with one history entry."""
    g = torch.Generator().manual_seed(1)
    n_layers, history = layers_history
    model = ProbabilisticEnsemble(EnsembleConfig(hidden=16, activation=activation, n_layers=n_layers,
                                                 history=history), generator=g)
    d = 4 * history
    model.set_normalisers(torch.rand(d, generator=g), 0.5 + torch.rand(d, generator=g),
                          0.1 * torch.randn(4, generator=g), 0.05 + 0.1 * torch.rand(4, generator=g))
    past = PastContext(torch.tensor([3.0, 3.5, 3.8, 4.0]), torch.tensor([0.1, -0.2, 0.1, 0.05]),
                       torch.rand(4, 2, generator=g) * 2 - 1)
    A = torch.rand(12, batch, 2, generator=g) * 2 - 1
    s0 = torch.tensor([1.0, -2.0, 0.3, 4.0])
    with torch.no_grad():
        fast = model.rollout(s0, A, past=past)
        ref = rollout_by_steps(model, s0, A, past)
    assert fast.shape == (12, batch, 4)
    assert torch.allclose(fast, ref, atol=1e-4), float((fast - ref).abs().max())
    # the fast path is the mean-propagated ts_inf one: other settings step
    ts1 = ProbabilisticEnsemble(EnsembleConfig(hidden=16, propagation="ts1"))
    assert ts1.rollout(s0, A, past=past, generator=torch.Generator().manual_seed(0)).shape == (12, batch, 4)


SHIPPED = "controllers/dynamics/weights/ensemble.pt"


def test_loading_flushes_subnormal_weights_without_changing_rollouts(tmp_path):
    """Trained weights can hold subnormal values (slow on x86; an earlier shipped file had 127):
    loading zeroes them and the rollout of the flushed model is bit-identical to that of the raw
    state dict. Here the shipped file with 60 of its weights set to +-1e-40."""
    raw_sd = torch.load(SHIPPED, weights_only=True)
    g0 = torch.Generator().manual_seed(5)
    for k in [k for k in raw_sd if k.startswith("weights")][:3]:
        flat = raw_sd[k].view(-1)
        idx = torch.randperm(flat.numel(), generator=g0)[:20]
        flat[idx] = torch.where(flat[idx] < 0, -1e-40, 1e-40)
    tiny = torch.finfo(torch.float32).tiny
    assert sum(int(((v != 0) & (v.abs() < tiny)).sum()) for v in raw_sd.values()) == 60
    meta = Path(SHIPPED).with_suffix(".json")
    torch.save(raw_sd, tmp_path / "ensemble.pt")
    (tmp_path / "ensemble.json").write_text(meta.read_text())
    model = load_ensemble(tmp_path / "ensemble.pt")
    assert all(not ((v != 0) & (v.abs() < tiny)).any() for v in model.state_dict().values())
    raw = ProbabilisticEnsemble(model.config)
    raw.load_state_dict(raw_sd)
    g = torch.Generator().manual_seed(0)
    A = torch.rand(20, 500, 2, generator=g) * 2 - 1
    s0 = torch.tensor([0.0, 0.0, 0.0, 6.0])
    with torch.no_grad():
        assert torch.equal(model.rollout(s0, A), raw.rollout(s0, A))
    assert model.flush_subnormals_() == 0


def test_batched_members_equal_a_loop_over_members():
    """One ``baddbmm`` per layer for all members equals running each member's MLP alone."""
    g = torch.Generator().manual_seed(2)
    model = ProbabilisticEnsemble(EnsembleConfig(hidden=32), generator=g)
    x = torch.randn(model.config.n_members, 300, model.config.in_dim, generator=g)
    with torch.no_grad():
        batched = model.mean(x)
        for e in range(model.config.n_members):
            h = x[e]
            for w, b in zip(model.weights[:-1], model.biases[:-1]):
                h = torch.relu(h @ w[e] + b[e])
            alone = h @ model.weights[-1][e, :, :4] + model.biases[-1][e, :, :4]
            assert torch.allclose(batched[e], alone, atol=1e-6), float((batched[e] - alone).abs().max())


def test_speed_table_bins_every_window_by_its_start_speed_and_reports_empty_bins():
    from controllers.dynamics.evaluation import REPORT_BICYCLE, format_speed_table, speed_table

    seqs = synthetic_sequences(4, 30, np.random.default_rng(1))
    model = ProbabilisticEnsemble(EnsembleConfig(hidden=16))
    horizon, H = 5, model.config.history
    rows = speed_table(model, KinematicBicycle(REPORT_BICYCLE), seqs, horizon, bins=(0.0, 4.0, 100.0, 200.0))
    # a window from every step that has H - 1 past steps and horizon steps ahead
    assert sum(r["n"] for r in rows) == sum(len(s) - horizon - (H - 1) for s, _ in seqs)
    starts = np.concatenate([s[H - 1: len(s) - horizon, 3] for s, _ in seqs])
    assert rows[0]["n"] == int((starts < 4.0).sum()) and rows[2]["n"] == 0  # no start at 100-200 m/s
    assert all(np.isfinite(r[k]) for r in rows[:2] if r["n"] for k in ("pos_e", "pos_b", "dv_mean", "dv_abs"))
    text = format_speed_table(rows, horizon)
    assert "| 100-200 | 0 | - | - |" in text and "0.5 s" in text


def test_standstill_spread_gives_every_members_speed_per_command():
    from controllers.dynamics.evaluation import standstill_spread

    model = ProbabilisticEnsemble(EnsembleConfig(hidden=16))
    spread = standstill_spread(model, commands=(-1.0, 1.0), steps=3)
    assert sorted(spread) == [-1.0, 1.0]
    assert all(len(v) == model.config.n_members and np.all(np.isfinite(v)) for v in spread.values())
    assert spread == standstill_spread(model, commands=(-1.0, 1.0), steps=3)  # means only: no sampling


def test_shipped_members_agree_from_a_standstill():
    """The shipped ensemble was trained on starts from rest (standing stops in its data): 0.5 s
    after a standstill at full throttle its members agree within 0.6 m/s and all predict the car
    moving (0.5-2 m/s; the car made 1.3 at OffRoad-v0 world 4). Weights trained without such starts
    spread 0.0-2.5 m/s, and the sampling planner followed the fastest member."""
    from controllers.dynamics.evaluation import standstill_spread

    speeds = standstill_spread(load_ensemble(SHIPPED), commands=(1.0,), steps=5)[1.0]
    assert max(speeds) - min(speeds) < 0.6 and 0.5 < min(speeds) and max(speeds) < 2.0, speeds

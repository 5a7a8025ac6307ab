"""Control stream of the episode files, dynamics sequences from recorded driving, the train CLI on
episodes, and the shipped ensemble weights."""
from __future__ import annotations

import json
from pathlib import Path

import h5py
import numpy as np
import pytest
import torch

from controllers.dynamics.base import PastContext
from controllers.dynamics.data import sequences_from_episodes
from controllers.dynamics.checkpoint import load_ensemble
from controllers.dynamics.train import main as train_main
from offroad_env.collect import collect
from traversability.dataset import Episode, EpisodeMeta, EpisodeWriter, open_dataset

WEIGHTS = Path(__file__).resolve().parents[1] / "controllers" / "dynamics" / "weights" / "ensemble.pt"
CLASSES = ("unpaved", "grassland", "profiled_road", "rough")


def _write(path: Path, control: bool) -> Path:
    """A small synthetic episode: straight drive at 5 m/s, 100 Hz IMU / poses, frames at 2 Hz."""
    with EpisodeWriter(path, EpisodeMeta(terrain_classes=CLASSES)) as w:
        t = np.arange(1, 1001) * 0.01
        pose = np.zeros((t.size, 6))
        pose[:, 0] = 5.0 * t
        w.add_pose(t, pose)
        imu = np.zeros((t.size, 7))
        imu[:, 0], imu[:, 3] = t, 9.81
        w.add_imu(imu)
        for k in range(1, 20):
            w.add_frame(0.5 * k, pose[50 * k - 1], np.array([5.0, 0.0]), np.zeros((4, 3)), 3)
        if control:
            ct = np.arange(100) * 0.1
            w.add_control(ct[:50], np.tile([0.0, -1 / 3], (50, 1)))  # 5 m/s of 15
            w.add_control(ct[50:], np.tile([0.1, -1 / 3], (50, 1)))
    return path


def test_control_round_trip_and_optional(tmp_path):
    ep = Episode(_write(tmp_path / "a.h5", control=True))
    assert ep.control_t.shape == (100,) and ep.control.shape == (100, 2)
    np.testing.assert_allclose(ep.control_t, np.arange(100) * 0.1)
    np.testing.assert_allclose(ep.control[60], [0.1, -1 / 3], atol=1e-6)
    old = Episode(_write(tmp_path / "b.h5", control=False))  # version-1 file without control/
    assert old.control_t.shape == (0,) and old.control.shape == (0, 2)
    with h5py.File(tmp_path / "b.h5") as f:
        assert "control" not in f and int(f.attrs["version"]) == 1


@pytest.mark.parametrize("t, a, msg", [
    ([0.0, 0.1], [[0.0, 0.0], [1.5, 0.0]], "in \\[-1, 1\\]"),
    ([0.0, 0.1], [[0.0, np.nan], [0.0, 0.0]], "non-finite"),
    ([0.1, 0.1], [[0.0, 0.0], [0.0, 0.0]], "increasing"),
    ([0.0, 0.1], [[0.0, 0.0]], "shape"),
])
def test_control_validation(tmp_path, t, a, msg):
    w = EpisodeWriter(tmp_path / "c.h5", EpisodeMeta(terrain_classes=CLASSES))
    try:
        with pytest.raises(ValueError, match=msg):
            w.add_control(np.asarray(t), np.asarray(a))
        w.add_control(np.array([0.0]), np.array([[0.0, 0.0]]))
        with pytest.raises(ValueError, match="increasing"):  # across calls too
            w.add_control(np.array([0.0]), np.array([[0.0, 0.0]]))
    finally:
        w.abort()


def test_sequences_from_synthetic_episode(tmp_path):
    ep = Episode(_write(tmp_path / "a.h5", control=True))
    (s, a, m), = sequences_from_episodes([ep], dt=0.1)
    # t = 0 lacks poses at t - dt/2 (they start at 0.01 s): cut; the rest is one sequence
    np.testing.assert_allclose(m.t, np.arange(1, 100) * 0.1)
    np.testing.assert_allclose(s[:, 0], 5.0 * m.t, atol=1e-9)
    np.testing.assert_allclose(s[:, 3], 5.0, atol=1e-9)
    assert np.all(m.terrain_class == 3) and m.class_of(0) == "rough"
    assert sequences_from_episodes([ep], terrain_filter=["unpaved"]) == []
    with pytest.raises(ValueError, match="control period"):
        sequences_from_episodes([ep], dt=0.05)


@pytest.fixture(scope="module")
def tiny_data(tmp_path_factory):
    out = tmp_path_factory.mktemp("dyn")
    for seed in (0, 1):  # two one-episode collections -> two episodes to split
        collect(out / f"c{seed}", preset="tiny", n_episodes=1, episode_seconds=12, workers=1, seed=seed,
                progress=False)
        (out / f"c{seed}" / "ep00000.h5").rename(out / f"ep{seed:05d}.h5")
    return out


def test_recorded_sequences(tiny_data):
    eps = open_dataset(tiny_data).episodes
    assert len(eps) == 2 and all(len(e.control_t) > 100 for e in eps)
    np.testing.assert_allclose(np.diff(eps[0].control_t), 0.1, atol=1e-6)
    seqs = sequences_from_episodes(eps)
    assert len(seqs) >= 2
    for s, a, m in seqs:
        assert s.shape == (len(a), 4) == (len(m.t), 4) and len(m.terrain_class) == len(a)
        assert np.isfinite(s).all() and np.isfinite(a).all() and np.abs(a).max() <= 1.0
        assert np.ptp(a[:, 1]) > 0.05  # the driver changes speed: the actions are really recorded
        step = np.hypot(*np.diff(s[:, :2], axis=0).T)
        v_mean = 0.5 * (s[1:, 3] + s[:-1, 3]) * 0.1
        assert np.abs(step - np.abs(v_mean)).max() < 0.05  # m per 0.1 s
        assert s[:, 3].max() > 2.0
        known = m.terrain_class[m.terrain_class >= 0]
        assert known.size > 0.5 * len(a) and known.max() < len(m.class_names)


def test_cli_trains_on_episodes(tiny_data, tmp_path, capsys):
    train_main(["--data", str(tiny_data), "--epochs", "2", "--out", str(tmp_path / "w" / "ens"), "--holdout", "0.5"])
    printed = capsys.readouterr().out
    assert "| all |" in printed and "1-step pos m ens / bic" in printed
    model = load_ensemble(tmp_path / "w" / "ens")
    meta = json.loads((tmp_path / "w" / "ens.json").read_text())
    assert meta["training"]["episodes_heldout"] == [str(tiny_data / "ep00001.h5")]
    assert "all" in meta["training"]["heldout_table"]
    assert model.config.n_members == 5 and model.config.hidden == 32 and model.config.activation == "relu"


def test_shipped_weights_roll_out():
    assert WEIGHTS.exists() and WEIGHTS.stat().st_size < 2_000_000
    model = load_ensemble(WEIGHTS)
    c = model.config
    assert (c.n_members, c.n_layers, c.hidden, c.activation, c.dt) == (5, 4, 32, "relu", 0.1)
    B = 64
    g = torch.Generator().manual_seed(0)
    hist = model.init_history(B, None, torch.device("cpu"), g)
    state = torch.zeros(B, 4)
    state[:, 3] = 5.0
    actions = torch.rand(40, B, 2, generator=g) * 2 - 1
    for t in range(40):
        state, hist = model.step(state, actions[t], hist)
    assert torch.isfinite(state).all()
    # steady 7.5 m/s straight (history consistent with the state; a standstill history with
    # v = 7.5 is outside the driving data and the members disagree) goes ~15 m in 2 s, straight
    past = PastContext(torch.full((4,), 7.5), torch.zeros(4), torch.zeros(4, 2))
    hist = model.init_history(c.n_members, past, torch.device("cpu"), g)
    s = torch.tensor([[0.0, 0.0, 0.0, 7.5]]).repeat(c.n_members, 1)
    for _ in range(20):
        s, hist = model.step(s, torch.zeros(c.n_members, 2), hist)
    assert ((s[:, 0] - 15.0).abs() < 1.0).all() and (s[:, 1].abs() < 0.5).all()
    assert ((s[:, 3] - 7.5).abs() < 0.5).all()

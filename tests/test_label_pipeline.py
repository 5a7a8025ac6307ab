"""The learnable-label pipeline on real files: the [0, 1] normalisation, relabelling a collection
from its stored IMU, the predictability report, and the normaliser inside checkpoints."""
from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import h5py
import numpy as np
import pytest
import torch

from offroad_env.collect import collect
from traversability.episode_reader import open_dataset
from traversability.diagnose import PREDICTORS, diagnose, main as diagnose_main
from traversability.labels import CostConfig
from traversability.model import MetaVerseNet, load_checkpoint, model_preset, save_checkpoint
from traversability.normalise import CostNormaliser, as_normaliser, fit_normaliser
from traversability.projection import LabelConfig
from traversability.relabel import relabel, relabel_episode


@pytest.fixture(scope="module")
def tiny_collection(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("tiny_labels")
    collect(d, n_episodes=4, episode_seconds=10.0, seed=11, workers=1, preset="tiny", progress=False,
            lead_in=1.0, lead_out=1.0)
    return d


def test_log_normaliser_is_monotone_bounded_and_inverts():
    rng = np.random.default_rng(0)
    c = rng.lognormal(0.0, 1.5, 20000)  # heavy-tailed like the eq. 1 cost
    n = fit_normaliser(c)
    assert n.kind == "log" and n.c_ref == pytest.approx(np.median(c)) and n.c_top == pytest.approx(np.quantile(c, 0.995))
    u = n.forward(np.sort(c))
    assert np.all(np.diff(u) >= 0) and u.min() >= 0 and u.max() == 1.0
    inside = c[c <= n.c_top]
    np.testing.assert_allclose(n.inverse(n.forward(inside)), inside, rtol=1e-9)
    t = torch.tensor(inside[:100], dtype=torch.float64)
    torch.testing.assert_close(n.forward(t), torch.from_numpy(n.forward(inside[:100])))
    # the top 5 % decide far less of the variance than in label units
    top = c >= np.quantile(c, 0.95)
    share = lambda v: float(((v[top] - v.mean()) ** 2).sum() / ((v - v.mean()) ** 2).sum())  # noqa: E731
    assert share(c) > 0.8 and share(n.forward(c)) < 0.5 * share(c)
    assert CostNormaliser.from_dict(n.to_dict()) == n
    assert as_normaliser(4.0) == CostNormaliser.linear(4.0) and as_normaliser(n) is n
    for bad in ({"kind": "exp"}, {"c_ref": 0.0}, {"c_ref": 2.0, "c_top": 1.0}):
        with pytest.raises(ValueError, match="CostNormaliser"):
            CostNormaliser(**bad)
    with pytest.raises(ValueError):
        as_normaliser(-1.0)


def test_checkpoints_carry_the_normaliser(tmp_path):
    m = MetaVerseNet(model_preset("tiny"))
    n = CostNormaliser("log", 0.4, 9.0)
    save_checkpoint(tmp_path / "a.pt", m, kind="metaverse", preset="tiny", normaliser=n)
    _, pay = load_checkpoint(tmp_path / "a.pt")
    assert pay["normaliser"] == n and pay["label_transform"] == n.to_dict()
    save_checkpoint(tmp_path / "b.pt", m, kind="baseline", preset="tiny", label_scale=3.0)  # the old form
    _, pay = load_checkpoint(tmp_path / "b.pt")
    assert pay["normaliser"] == CostNormaliser.linear(3.0)
    with pytest.raises(ValueError, match="exactly one"):
        save_checkpoint(tmp_path / "c.pt", m, kind="baseline", preset="tiny")


def test_relabel_rewrites_labels_from_the_stored_imu_and_resumes(tiny_collection, tmp_path):
    import shutil

    d = tmp_path / "copy"
    shutil.copytree(tiny_collection, d)
    before = {ep.path.name: ep.labels.cost.copy() for ep in open_dataset(d).episodes}
    old = (dataclasses.replace(CostConfig(), wavelet="morl"), dataclasses.replace(LabelConfig(), attribution="all"))
    assert relabel(d, *old, progress=False) == (4, 0)
    after = {ep.path.name: ep for ep in open_dataset(d).episodes}
    for name, ep in after.items():
        assert ep.labels.cost.shape == before[name].shape and not np.allclose(ep.labels.cost, before[name])
        with h5py.File(ep.path) as f:
            assert json.loads(f.attrs["cost_config"])["wavelet"] == "morl"
            assert json.loads(f.attrs["label_config"])["attribution"] == "all"
    assert relabel(d, *old, progress=False) == (0, 4)  # already current: skipped
    assert relabel(d, progress=False) == (4, 0)  # back to the defaults: the collector's own labels
    for ep in open_dataset(d).episodes:
        np.testing.assert_array_equal(ep.labels.cost, before[ep.path.name])
    assert not list(d.glob("*.tmp"))
    with pytest.raises(FileNotFoundError):
        relabel(tmp_path / "empty")
    bad = d / "ep00000.h5"
    with h5py.File(bad, "r+") as f:
        f.attrs["complete"] = False
    with pytest.raises(ValueError, match="ep00000.h5"):
        relabel_episode(bad, CostConfig(), LabelConfig())


def test_diagnose_reports_predictability_contrast_and_consistency(tiny_collection, tmp_path, capsys):
    r = diagnose(tiny_collection, cell=0.5, windows_s=(1.0, 3.0))
    pred = r["predictability"]
    for units in ("label", "normalised"):
        assert set(PREDICTORS) <= set(pred[units])
        assert np.isfinite(pred[units]["constant"]["all"]) and pred[units]["variance"]["all"] > 0
        # a group mean of a coarser grouping scored on held-out cells can be worse, never > 1
        assert all(v <= 1.0 for name in PREDICTORS for v in pred[units][name].values() if np.isfinite(v))
    b = r["bump_contrast"]
    assert b["inside"]["cells"] > 0 and b["away"]["cells"] > 0 and b["inside"]["mean"] > b["away"]["mean"]
    lc = r["local_consistency"]
    assert 0.0 <= lc["3"] <= lc["1"] <= 1.0  # longer windows cross region borders more often
    lo, med, hi = r["cost"]["autocorrelation_s"]
    assert 0 < lo <= med <= hi < 5.0
    assert diagnose_main([str(tiny_collection), "--out", str(tmp_path / "rep")]) == 0
    text = (tmp_path / "rep" / "table.md").read_text()
    assert "speed x class x feature" in text and "inside / beside" in text
    assert json.loads((tmp_path / "rep" / "report.json").read_text())["episodes"] == 4


@pytest.mark.parametrize("kind", ["metaverse", "baseline"])
def test_shipped_weights_beat_a_constant_on_a_held_out_collection(kind, tiny_collection):
    """The shipped cpu weights on a collection no training saw (the tiny world, seed 11): the
    squared error of their predictions on the labelled cells (normalised units) is below the labels'
    own variance, i.e. below the best constant that knows those labels' mean."""
    from traversability.windows import FrameDataset
    from traversability.model import load_shipped
    from traversability.model.batch import frames_to_batch

    model, payload = load_shipped(kind, "cpu")
    norm = payload["normaliser"]
    assert norm.kind == "log" and payload["label_transform"] == norm.to_dict()
    ds = FrameDataset(open_dataset(tiny_collection).episodes, model.cfg.grid, augment=None)
    pred, target = [], []
    for i in range(0, len(ds), max(1, len(ds) // 24)):
        fs = ds.load(i, np.random.default_rng(0))
        b = frames_to_batch(fs, model.cfg, norm)
        mu = model.predict(fs.points, fs.speed).mu
        pred.append(mu[b.mask].clamp(0, 1).numpy())
        target.append(b.cost[b.mask].numpy())
    pred, target = np.concatenate(pred), np.concatenate(target)
    assert target.size > 500
    assert np.mean((pred - target) ** 2) < np.var(target)

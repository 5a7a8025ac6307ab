"""Episode bootstrap of the Table II analogue (traversability.evaluate_intervals)."""
from __future__ import annotations

import numpy as np
import pytest

from traversability.evaluate_intervals import episode_bootstrap, write_intervals_table

CATS = ["unpaved", "grassland", "profiled_road", "rough"]


def _res(errors: np.ndarray, labels: np.ndarray, n_steps: int = 3) -> dict:
    """A result of adaptation_curves' shape: ``errors (E, C)`` per-cell squared error of METAVerse
    (the baseline's is twice it, the adapted one half of it), ``labels (E, C, n)`` label samples."""
    E, C, n = labels.shape
    lab = np.stack([np.full((E, C), n), labels.sum(-1), (labels ** 2).sum(-1)], axis=-1).astype(float)
    def acc(scale_by_step):
        a = np.zeros((E, n_steps + 1, C, 2))
        for s in range(n_steps + 1):
            a[:, s, :, 0] = errors * n * scale_by_step(s)
            a[:, s, :, 1] = n
        return a
    meta = acc(lambda s: 0.5 if s == n_steps else 1.0)
    base = acc(lambda s: 2.0)
    return {"categories": CATS, "by_episode": {"metaverse": meta, "baseline": base}, "labels_by_episode": lab,
            "acc": {"metaverse": meta.sum(0), "baseline": base.sum(0)}, "labels": lab.sum(0)}


def test_point_estimates_are_the_pooled_scores_and_identical_episodes_give_no_spread(tmp_path) -> None:
    rng = np.random.default_rng(0)
    one = rng.normal(0.3, 0.2, (1, 4, 50))
    labels = np.repeat(one, 6, axis=0)  # six identical episodes
    errors = np.full((6, 4), 0.01)
    boot = episode_bootstrap(_res(errors, labels), 3, draws=300)
    var = one[0].var(axis=1)
    r = boot["rows"]["R^2 METAVerse, adaptation no"]
    np.testing.assert_allclose(r["point"][:4], 1 - 0.01 / var, rtol=1e-9)
    np.testing.assert_allclose(r["lo"], r["point"], rtol=1e-9)
    np.testing.assert_allclose(r["hi"], r["point"], rtol=1e-9)
    ratio = boot["rows"]["MSE ratio METAVerse adapted (3 steps) / unadapted"]
    np.testing.assert_allclose(ratio["point"], 0.5)
    diff = boot["rows"]["MSE METAVerse - baseline, adaptation no"]
    np.testing.assert_allclose(diff["point"][:4], -0.01, rtol=1e-9)
    rows = write_intervals_table(boot, tmp_path / "t")
    assert rows[0] == ["Score (episode bootstrap, 95 %)"] + CATS + ["all"]
    assert (tmp_path / "t.md").read_text().count("\n") == len(rows) + 1


def test_episodes_that_disagree_give_an_interval_around_the_point() -> None:
    rng = np.random.default_rng(1)
    labels = rng.normal(0.3, 0.2, (8, 4, 40))
    errors = rng.uniform(0.005, 0.08, (8, 4))  # the model is good on some episodes, bad on others
    boot = episode_bootstrap(_res(errors, labels), 3, draws=1000, seed=3)
    r = boot["rows"]["R^2 METAVerse, adaptation no"]
    lo, p, hi = (np.array(r[k]) for k in ("lo", "point", "hi"))
    assert np.all(lo < p) and np.all(p < hi) and np.all(hi - lo > 0.05)
    again = episode_bootstrap(_res(errors, labels), 3, draws=1000, seed=3)
    assert again == boot  # seeded


def test_one_episode_is_refused() -> None:
    with pytest.raises(ValueError, match="at least 2"):
        episode_bootstrap(_res(np.full((1, 4), 0.01), np.ones((1, 4, 5))), 3)


def test_contrast_interval_brackets_the_pooled_ratio() -> None:
    from traversability.evaluate_intervals import contrast_interval

    rng = np.random.default_rng(2)
    ratio = rng.uniform(1.5, 2.5, 10)  # each episode's own bump / ground ratio
    cells = rng.integers(100, 400, (10, 2)).astype(float)
    ground = rng.uniform(4, 8, 10)
    sums = np.stack([np.stack([ratio * ground * cells[:, 0], cells[:, 0]], 1),
                     np.stack([ground * cells[:, 1], cells[:, 1]], 1)], axis=1)  # (E, 2, 2)
    pooled = (sums[:, 0, 0].sum() / sums[:, 0, 1].sum()) / (sums[:, 1, 0].sum() / sums[:, 1, 1].sum())
    lo, hi = contrast_interval(sums)
    assert lo < pooled < hi and 1.5 < lo and hi < 2.5
    same = np.repeat(sums[:1], 5, axis=0)
    lo, hi = contrast_interval(same)
    assert lo == pytest.approx(hi) == pytest.approx(ratio[0])

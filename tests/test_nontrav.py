"""The non-traversability branch: the step of a cell, the stratified PU loss, rocks against tufts."""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import torch

from traversability.model import MetaVerseNet, make_batch, model_preset, nnpu_loss, pillarize
from traversability.model.loss import stratified_nnpu_loss
from traversability.model.network import FLAT_LOGIT
from traversability.model.pillars import cell_step

# 0.4 m cells as in the cpu preset, on a 12.8 m square so that a test trains in seconds
SMALL = replace(model_preset("tiny"), resolution=0.4, x_max=12.8, y_min=-6.4, y_max=6.4, max_points_per_pillar=24)
GROUND_Z = -1.5  # m, vehicle frame


def _ground(rng: np.random.Generator, n: int, keep=lambda x, y: np.ones(len(x), bool)) -> np.ndarray:
    xy = rng.uniform([SMALL.x_min, SMALL.y_min], [SMALL.x_max, SMALL.y_max], (n, 2))
    xy = xy[keep(xy[:, 0], xy[:, 1])]
    return np.column_stack([xy, rng.normal(GROUND_Z, 0.01, len(xy))])


def _rock(rng: np.random.Generator, x: float, y: float, radius: float = 0.9, height: float = 1.0) -> np.ndarray:
    """Points on a dome's surface (the world's rock cap): ``height (1 - rho^2)`` over its disc."""
    rho, t = np.sqrt(rng.uniform(0, 1, 600)), rng.uniform(0, 2 * np.pi, 600)
    return np.column_stack([x + radius * rho * np.cos(t), y + radius * rho * np.sin(t),
                            GROUND_Z + height * (1 - rho ** 2)])


def _tuft(rng: np.random.Generator, x: float, y: float, height: float = 1.0) -> np.ndarray:
    """Six stems of 5 cm radius in a 1 m clump (the world's vegetation), ground seen between them."""
    stems = []
    for _ in range(6):
        sx, sy = x + rng.normal(0, 0.35), y + rng.normal(0, 0.35)
        a = rng.uniform(0, 2 * np.pi, 30)
        stems.append(np.column_stack([sx + 0.05 * np.cos(a), sy + 0.05 * np.sin(a),
                                      GROUND_Z + rng.uniform(0, height, 30)]))
    return np.concatenate(stems)


def _cells_of(points: np.ndarray) -> np.ndarray:
    """(H, W) bool: the cells these points fall in."""
    out = np.zeros(SMALL.grid.shape, bool)
    i, j, valid = SMALL.grid.cell_index(points[:, :2])
    out[i[valid], j[valid]] = True
    return out


def test_cell_step_is_the_highest_point_above_the_local_ground() -> None:
    rng = np.random.default_rng(0)
    post = np.column_stack([np.full(20, 6.1), np.full(20, 0.1), np.linspace(GROUND_Z, GROUND_Z + 0.8, 20)])
    p = pillarize([np.concatenate([_ground(rng, 4000), post]).astype(np.float32)], SMALL)
    step = cell_step(p, SMALL.grid.shape)[0]
    (i, j) = np.argwhere(_cells_of(post))[0]
    assert float(step[i, j]) == pytest.approx(0.8, abs=0.04)
    others = p.occupied[0].clone()
    others[max(i - 1, 0):i + 2, max(j - 1, 0):j + 2] = False  # the post is its neighbours' highest point too
    assert float(step[others].max()) < 0.1  # flat ground: the noise (1 cm std)
    assert float(step[~p.occupied[0]].abs().max()) == 0.0  # unobserved cells: 0


def test_stratified_pu_loss_is_one_pu_risk_per_stratum() -> None:
    gen = torch.Generator().manual_seed(0)
    logit = torch.randn(2, 6, 6, generator=gen)
    observed = torch.rand(2, 6, 6, generator=gen) < 0.9
    positive = observed & (torch.rand(2, 6, 6, generator=gen) < 0.3)
    step = torch.rand(2, 6, 6, generator=gen)
    tall = step >= 0.5
    got = stratified_nnpu_loss(logit, positive, observed, step, 0.5, 0.6, 0.99)
    want = nnpu_loss(logit, positive & tall, observed & tall, 0.6) + nnpu_loss(logit, positive & ~tall, observed & ~tall, 0.99)
    assert float(got) == pytest.approx(float(want), rel=1e-6)
    # without tall cells it is the flat stratum's risk alone
    none = stratified_nnpu_loss(logit, positive, observed, step * 0.0, 0.5, 0.6, 0.99)
    assert float(none) == pytest.approx(float(nnpu_loss(logit, positive, observed, 0.99)), rel=1e-6)
    with pytest.raises(ValueError, match="prior_tall"):
        stratified_nnpu_loss(logit, positive, observed, step, 0.5, 1.0, 0.99)


def test_driven_tufts_teach_the_branch_that_rocks_of_the_same_height_are_the_obstacles() -> None:
    """Rocks and grass tufts of the same 1 m height; the vehicle drives through the tufts on its
    strip and never touches a rock. Trained by the stratified PU loss alone, the branch flags the
    rocks and lets the tufts off the strip (never driven, never labelled) pass. The class prior of
    the tall cells is about their share of traversable ones among the never-driven (here 22 tuft
    cells of 75): PU learning flags the (1 - prior) share of them that looks least like the driven."""
    torch.manual_seed(0)
    rng = np.random.default_rng(3)
    rocks_at = [(3.0, -4.0), (7.0, 4.0), (10.5, -3.5)]
    tufts_on, tufts_off = [(2.5, 0.0), (6.0, 0.2), (9.5, -0.2)], [(4.5, 3.5), (8.5, -4.0), (11.0, 4.0)]

    def off_rocks(x, y):
        return np.all([np.hypot(x - a, y - b) > 0.9 for a, b in rocks_at], axis=0)

    def frame() -> np.ndarray:
        parts = [_ground(rng, 6000, off_rocks)] + [_rock(rng, *c) for c in rocks_at]
        parts += [_tuft(rng, *c) for c in tufts_on + tufts_off]
        pts = np.concatenate(parts).astype(np.float32)
        return pts[rng.permutation(len(pts))]  # the per-pillar cap keeps a fair sample

    H, W = SMALL.grid.shape
    drive = np.zeros((H, W), bool)
    drive[:, 14:18] = True  # the strip through x in [0, 12.8), y in [-0.8, 0.8)
    model = MetaVerseNet(SMALL)
    params = [p for n, p in model.named_parameters() if n.startswith("nontrav_")]
    opt = torch.optim.Adam(params, lr=1e-2)
    batches = [make_batch([frame(), frame()], [5.0, 5.0], np.zeros((2, H, W), np.float32),
                          np.stack([drive, drive]), SMALL, 1.0) for _ in range(3)]
    for it in range(90):
        b = batches[it % 3]
        opt.zero_grad()
        loss = stratified_nnpu_loss(model.nontrav_logits(b.pillars), b.mask, b.pillars.occupied,
                                    cell_step(b.pillars, SMALL.grid.shape), 0.3, 0.3, 0.995)
        loss.backward()
        opt.step()
    cloud = frame()
    p = pillarize([cloud], SMALL)
    prob = model.predict([cloud], [5.0]).nontrav_prob[0].numpy()
    tall = (cell_step(p, SMALL.grid.shape)[0] >= 0.3).numpy()
    rock = tall & np.any([_cells_of(_rock(rng, *c)) for c in rocks_at], axis=0)
    tuft_off = tall & np.any([_cells_of(_tuft(np.random.default_rng(0), *c)) for c in tufts_off], axis=0) & ~rock
    flat = p.occupied[0].numpy() & ~tall  # predict() calls these traversable outright: the branch's own view
    flat_prob = torch.sigmoid(model.nontrav_logits(p))[0].detach().numpy()[flat]
    assert rock.sum() >= 9 and tuft_off.sum() >= 3
    assert prob[rock].mean() > 0.6, prob[rock]
    assert prob[tuft_off].mean() < 0.3, prob[tuft_off]
    assert (flat_prob >= 0.4).mean() < 0.02  # the flat stratum's prior 0.995 flags next to nothing


def test_predict_calls_cells_lower_than_the_minimum_step_traversable() -> None:
    """``ModelConfig.nontrav_min_step``: below it predict() gives FLAT_LOGIT whatever the branch
    says; at or above it, the branch's own logit (the same weights without the rule)."""
    torch.manual_seed(1)
    rng = np.random.default_rng(1)
    gated = MetaVerseNet(SMALL)
    plain = MetaVerseNet(replace(SMALL, nontrav_min_step=0.0))
    plain.load_state_dict(gated.state_dict())
    cloud = np.concatenate([_ground(rng, 5000), _rock(rng, 6.0, 2.0), _tuft(rng, 9.0, -2.0)]).astype(np.float32)
    a, b = gated.predict([cloud], [5.0]), plain.predict([cloud], [5.0])
    tall = (cell_step(pillarize([cloud], SMALL), SMALL.grid.shape)[0] >= 0.3)
    assert int(tall.sum()) >= 5 and int((~tall).sum()) > 100
    na, nb = a.nontrav[0], b.nontrav[0]
    assert torch.equal(na[tall], nb[tall])
    assert bool((na[~tall] == FLAT_LOGIT).all()) and not bool((nb[~tall] == FLAT_LOGIT).any())
    with pytest.raises(ValueError, match="nontrav_min_step"):
        replace(SMALL, nontrav_min_step=-0.1)

"""The METAVerse network on tiny configs of the real code: pillars, shapes, masking, eq. 2 and 3,
adaptation, MAML, non-traversability and checkpoints."""
from __future__ import annotations

import copy
import math

import numpy as np
import pytest
import torch

from traversability.adapt import adapt, adapted_names, frame_loss, parameters_of
from traversability.meta import MetaConfig, meta_gradient, meta_step, task_loss
from traversability.model import (CheckpointError, LossConfig, MetaVerseNet, ModelConfig, fourier_features, load_shipped,
                                  fourier_frequencies, gaussian_nll, load_checkpoint, make_batch, model_preset,
                                  nnpu_loss, pillarize, save_checkpoint)
from traversability.model.batch import FrameBatch

TINY = model_preset("tiny")


def ground_cloud(rng: np.random.Generator, n: int = 3000, cfg: ModelConfig = TINY) -> np.ndarray:
    xy = rng.uniform([cfg.x_min, cfg.y_min], [cfg.x_max, cfg.y_max], (n, 2))
    return np.column_stack([xy, rng.normal(-1.5, 0.02, n)]).astype(np.float32)


def const_batch(rng, n, value, cfg=TINY, frac=0.3, scale=1.0) -> FrameBatch:
    clouds = [ground_cloud(rng, cfg=cfg) for _ in range(n)]
    mask = rng.random((n,) + cfg.grid.shape) < frac
    cost = np.where(mask, value, 0.0).astype(np.float32)
    return make_batch(clouds, rng.uniform(3, 8, n), cost, mask, cfg, scale)


def test_presets_match_the_paper_and_fit_the_grid():
    p = model_preset("paper")
    assert p.grid.shape == (256, 256) and p.resolution == 0.2 and p.max_points_per_pillar == 20
    assert p.pillar_channels == 128 and p.dense_channels == 64 and p.levels == 5
    assert p.fourier_features == 10 and (p.z_min, p.z_max) == (-5.0, 10.0)
    # eq. 2 on the normalised speed clip(v / 20 m/s, 0, 1), b ~ N(0, 2^2) (docs/METAVERSE.md)
    assert p.speed_scale == 20.0 and p.fourier_std == 2.0
    assert model_preset("cpu").grid.shape == (128, 128) and model_preset("cpu").levels == 5
    with pytest.raises(ValueError, match="unknown model preset"):
        model_preset("huge")
    with pytest.raises(ValueError, match="divisible"):
        ModelConfig(resolution=0.4, unet_widths=(8,) * 9)
    with pytest.raises(ValueError, match="norm"):
        ModelConfig(norm="batch")


def test_pillarize_crops_caps_and_computes_features():
    cfg = ModelConfig(x_max=1.6, y_min=-0.8, y_max=0.8, resolution=0.4, max_points_per_pillar=3, nontrav_channels=2,
                      unet_widths=(2, 2), pillar_channels=2, dense_channels=2, head_hidden=2, norm_groups=1)
    pts = np.array([[0.1, 0.1, 0.0]] * 5  # five points in one pillar, cap 3
                   + [[1.5, -0.7, 9.0],  # inside
                      [1.5, -0.7, 11.0],  # above z_max
                      [-0.1, 0.0, 0.0],  # behind x_min
                      [np.nan, 0.0, 0.0], [0.2, np.inf, 0.0]], np.float32)
    p = pillarize([pts, np.empty((0, 3), np.float32)], cfg)
    assert p.nonfinite_dropped == 2 and p.batch_size == 2
    assert p.features.shape == (4, 4)  # 3 capped + 1
    assert int(p.occupied[0].sum()) == 2 and not p.occupied[1].any()
    i, j = int(0.1 // 0.4), int((0.1 + 0.8) // 0.4)
    assert p.occupied[0, i, j] and p.occupied[0, 3, 0]
    f = p.features[p.index == 3 * 4 + 0][0]  # the point at (1.5, -0.7, 9): pillar (3, 0), centre (1.4, -0.6)
    np.testing.assert_allclose(f[:2].numpy(), [0.25, -0.25], atol=1e-5)  # offsets / pillar side
    np.testing.assert_allclose(f[2].item(), 9.0 - 2.5, atol=1e-5)
    np.testing.assert_allclose(f[3].item(), math.sqrt(1.5**2 + 0.7**2 + 81) / 10, atol=1e-5)


def test_local_features_measure_heights_against_the_pillar_and_the_local_ground():
    cfg = ModelConfig(x_max=1.6, y_min=-0.8, y_max=0.8, resolution=0.4, unet_widths=(2, 2), pillar_channels=2,
                      dense_channels=2, head_hidden=2, nontrav_channels=2, norm_groups=1)
    pts = np.array([[0.1, 0.1, -1.5],  # ground, pillar (0, 2)
                    [0.5, 0.1, 0.0], [0.5, 0.1, 0.5], [0.5, 0.1, 1.0],  # a post, pillar (1, 2)
                    [1.5, -0.7, -1.0]], np.float32)  # a lone point far from both, pillar (3, 0)
    p = pillarize([pts], cfg)
    loc = p.local.numpy()  # every point kept, in cloud order
    np.testing.assert_allclose(loc[2], [0.5, 0.5, 2.0, 2.5], atol=1e-6)  # the post's middle: ground -1.5 next door
    np.testing.assert_allclose(loc[0], [0.0, 0.0, 0.0, 0.0], atol=1e-6)
    np.testing.assert_allclose(loc[4], [0.0, 0.0, 0.0, 0.0], atol=1e-6)  # a lone point is its own ground


def test_forward_shapes_positive_sigma_and_empty_clouds():
    torch.manual_seed(0)
    m = MetaVerseNet(TINY)
    rng = np.random.default_rng(0)
    pred = m.predict([ground_cloud(rng), np.empty((0, 3), np.float32),
                      np.array([[-50.0, 0, 0], [np.nan, 1, 1]], np.float32)], [3.0, 5.0, 7.0])
    assert pred.mu.shape == pred.sigma.shape == pred.nontrav.shape == (3,) + TINY.grid.shape
    assert torch.all(pred.sigma >= TINY.sigma_floor) and torch.all(torch.isfinite(pred.mu))
    assert pred.occupied[0].any() and not pred.occupied[1].any() and not pred.occupied[2].any()
    with pytest.raises(ValueError, match="speed"):
        m.predict([ground_cloud(rng)], [1.0, 2.0])
    with pytest.raises(ValueError, match="finite"):
        m.predict([ground_cloud(rng)], [float("nan")])


def test_fourier_features_are_fixed_by_the_seed_and_follow_eq2():
    a, b = fourier_frequencies(TINY), fourier_frequencies(TINY)
    assert torch.equal(a, b) and a.shape == (10,)
    c = fourier_frequencies(ModelConfig(**{**TINY.to_dict(), "fourier_seed": 1, "unet_widths": TINY.unet_widths}))
    assert not torch.equal(a, c)
    big = fourier_frequencies(ModelConfig(fourier_features=4000))
    assert abs(float(big.std()) - 2.0) < 0.15  # b_i ~ N(0, 2^2)
    v = torch.tensor([0.0, 2.0, 30.0])
    ff = fourier_features(v, a, speed_scale=20.0)
    assert ff.shape == (3, 20)
    np.testing.assert_allclose(ff[1, 0].item(), math.cos(2 * math.pi * a[0].item() * 0.1), atol=1e-5)
    np.testing.assert_allclose(ff[1, 1].item(), math.sin(2 * math.pi * a[0].item() * 0.1), atol=1e-5)
    assert torch.equal(ff[2], fourier_features(torch.tensor([20.0]), a, 20.0)[0])  # clamped at 1
    raw = fourier_features(v, a)  # speed_scale 0: the paper's literal eq. 2 on m/s
    np.testing.assert_allclose(raw[1, 0].item(), math.cos(2 * math.pi * a[0].item() * 2.0), atol=1e-5)
    assert torch.equal(MetaVerseNet(TINY).fourier_b, a)  # stored as a buffer (so in checkpoints)


def _speed_fit_r2(speed_scale: float, fourier_std: float) -> float:
    """Train the tiny network's head (on its random U-Net's features) on one ground cloud whose
    every cell costs f(v) (a smooth sigmoid of speed over 0-15 m/s); held-out R^2 of the predicted
    cost against f."""
    cfg = ModelConfig(**{**TINY.to_dict(), "unet_widths": TINY.unet_widths, "speed_scale": speed_scale,
                         "fourier_std": fourier_std})
    torch.manual_seed(0)
    rng = np.random.default_rng(0)
    net = MetaVerseNet(cfg)
    cloud = ground_cloud(rng, cfg=cfg)
    f = lambda v: 0.2 + 0.6 / (1 + np.exp(-(v - 7.0) / 1.5))  # noqa: E731
    opt = torch.optim.Adam(net.parameters(), lr=1e-2)
    mask = np.ones((16,) + cfg.grid.shape, bool)
    # the 16 frames are the one cloud at every step: pillarised once, only the speeds and costs change
    pillars = make_batch([cloud] * 16, np.zeros(16), np.zeros(mask.shape), mask, cfg, 1.0).pillars
    # and so are the U-Net's features: computed once, the head alone (where the speed enters) learns
    with torch.no_grad():
        dense = net.dense_features(pillars)
    for _ in range(250):
        v = rng.uniform(0, 15, 16)
        b = FrameBatch(pillars, torch.as_tensor(v, dtype=torch.float32),
                       torch.from_numpy(np.broadcast_to(f(v).astype(np.float32)[:, None, None], mask.shape).copy()),
                       torch.from_numpy(mask))
        mu, _, _ = net(b.pillars, b.speed, dense=dense, with_nontrav=False)
        loss = ((mu - b.cost) ** 2).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    v = np.linspace(0.3, 14.7, 49)
    pred = net.predict([cloud] * len(v), v).mu.mean(dim=(1, 2)).numpy()
    return 1.0 - float(np.mean((pred - f(v)) ** 2) / np.var(f(v)))


def test_normalised_speed_features_let_the_head_fit_a_smooth_speed_curve():
    """Eq. 2 on clip(v / 20, 0, 1) with b ~ N(0, 2^2) (the presets) fits a smooth speed-cost curve on
    held-out speeds; the paper's literal form (raw m/s, b ~ N(0, 5^2)) hashes the speed and cannot."""
    assert _speed_fit_r2(20.0, 2.0) >= 0.95
    assert _speed_fit_r2(0.0, 5.0) < 0.5


def test_gaussian_nll_ignores_unlabelled_cells():
    mu = torch.zeros(2, 4, 4, requires_grad=True)
    sigma = torch.ones(2, 4, 4)
    cost = torch.zeros(2, 4, 4)
    mask = torch.zeros(2, 4, 4, dtype=torch.bool)
    mask[0, 1, 2] = True
    cost[0, 1, 2] = 2.0
    loss = gaussian_nll(mu, sigma, cost, mask)
    assert loss.item() == pytest.approx(0.5 * (0.0 + 4.0))
    cost2 = cost.clone()
    cost2[~mask] = 1e6  # any value where unlabelled
    assert gaussian_nll(mu, sigma, cost2, mask).item() == loss.item()
    loss.backward()
    g = mu.grad.clone()
    g[0, 1, 2] = 0
    assert torch.all(g == 0)
    assert gaussian_nll(mu, sigma, cost, torch.zeros_like(mask)).item() == 0.0
    # eq. 3's sigma is a variance: the optimum of log s + r^2 / s is s = r^2
    s = torch.linspace(0.5, 8, 400)
    assert float(s[torch.argmin(torch.log(s) + 4.0 / s)]) == pytest.approx(4.0, abs=0.05)


def test_beta_nll_gives_mu_the_squared_errors_pull_and_keeps_sigmas_optimum():
    """beta = 1: every labelled cell pulls mu by its error alone, whatever its sigma (eq. 3 divides
    by sigma, so a cell with a large sigma barely moves mu); beta = 0 is eq. 3 to the bit; sigma's
    optimum is still the squared error; the loss keeps eq. 3's scale on equal sigmas."""
    sigma = torch.tensor([0.05, 0.2, 1.0, 4.0])
    cost = torch.tensor([1.0, 1.0, 1.0, 1.0])
    mask = torch.ones(4, dtype=torch.bool)
    grads = {}
    for beta in (0.0, 1.0):
        mu = torch.zeros(4, requires_grad=True)
        grads[beta], = torch.autograd.grad(gaussian_nll(mu, sigma, cost, mask, beta), mu)
    assert torch.allclose(grads[1.0], torch.full((4,), grads[1.0][0].item()))  # equal pull
    assert grads[0.0][0] / grads[0.0][3] == pytest.approx(80.0)  # eq. 3: 4.0 / 0.05
    mu0 = torch.zeros(4)
    assert gaussian_nll(mu0, sigma, cost, mask, 0.0).item() == gaussian_nll(mu0, sigma, cost, mask).item()
    same = torch.full((4,), 0.3)
    assert gaussian_nll(mu0, same, cost, mask, 1.0).item() == pytest.approx(gaussian_nll(mu0, same, cost, mask).item())
    # sigma's optimum under the weighting (held constant for the gradient) is still r^2 = 4
    s = torch.tensor([1.0, 9.0], requires_grad=True)
    for _ in range(3000):
        g, = torch.autograd.grad(gaussian_nll(torch.zeros(2), s, torch.tensor([2.0, 2.0]), torch.ones(2, dtype=bool), 1.0), s)
        with torch.no_grad():
            s -= 2.0 * g
    assert s.detach().numpy() == pytest.approx([4.0, 4.0], abs=0.05)
    with pytest.raises(ValueError, match="nll_beta"):
        LossConfig(nll_beta=1.5)
    assert LossConfig.of_checkpoint({"config": {"nll_beta": 1.0}}).nll_beta == 1.0
    assert LossConfig.of_checkpoint(None).nll_beta == 0.0


def test_adaptation_improves_a_shifted_task_and_is_pure():
    torch.manual_seed(0)
    rng = np.random.default_rng(1)
    m = MetaVerseNet(TINY)
    sup, qry = const_batch(rng, 3, 2.0), const_batch(rng, 3, 2.0)
    p0 = {n: p.detach().clone() for n, p in parameters_of(m).items()}
    losses = []
    new = adapt(m, parameters_of(m), sup, 10, 0.05, "all", on_step=lambda k, l: losses.append(l))
    assert all(torch.equal(p0[n], p) for n, p in parameters_of(m).items())  # inputs untouched
    before = float(frame_loss(m, p0, qry, LossConfig(), False))
    after = float(frame_loss(m, new, qry, LossConfig(), False))
    assert after < 0.8 * before and losses[-1] < losses[0]
    head = adapt(m, parameters_of(m), sup, 10, 0.05, "head")
    changed = {n for n in p0 if not torch.equal(p0[n], head[n])}
    assert changed and changed <= set(adapted_names(m, "head")) and all(n.startswith("head_") for n in changed)
    assert float(frame_loss(m, head, qry, LossConfig(), False)) < before
    with pytest.raises(ValueError, match="scope"):
        adapt(m, p0, sup, 1, 0.1, "encoder")


def test_second_order_meta_gradient_matches_an_explicit_autograd_unroll():
    """torch.func's nested grad against the textbook unroll with ``create_graph=True`` (finite
    differences are no referee here: the pillar max and ReLUs make the loss kinked at 1e-5)."""
    cfg = TINY
    torch.manual_seed(0)
    m = MetaVerseNet(cfg).double()
    rng = np.random.default_rng(2)

    def dbl(b: FrameBatch) -> FrameBatch:
        p = b.pillars
        p.features, p.local = p.features.double(), p.local.double()
        return FrameBatch(p, b.speed.double(), b.cost.double(), b.mask)

    sup, qry = dbl(const_batch(rng, 2, 1.5, cfg)), dbl(const_batch(rng, 2, 1.5, cfg))
    mc, lc = MetaConfig(inner_steps=2, inner_lr=0.05), LossConfig()
    g, _ = meta_gradient(m, [(sup, qry)], mc, lc)
    leaf = {n: p.detach().clone().requires_grad_(True) for n, p in parameters_of(m).items()}
    fast = dict(leaf)
    for _ in range(2):
        gs = torch.autograd.grad(frame_loss(m, fast, sup, lc, False), list(fast.values()), create_graph=True,
                                 allow_unused=True, materialize_grads=True)
        fast = {n: fast[n] - 0.05 * gi for n, gi in zip(fast, gs)}
    ref = dict(zip(leaf, torch.autograd.grad(frame_loss(m, fast, qry, lc, True), list(leaf.values()))))
    for n in g:
        torch.testing.assert_close(g[n], ref[n], rtol=1e-9, atol=1e-12)
    g1, _ = meta_gradient(m, [(sup, qry)], MetaConfig(inner_steps=2, inner_lr=0.05, first_order=True), lc)
    assert any(not torch.allclose(g[n], g1[n]) for n in g)  # first order is a different estimate


def test_anchor_adds_the_unadapted_meta_eval_gradient():
    """MetaConfig.anchor = a adds a x the gradient of the unadapted meta-eval loss (cost branch) to
    the meta-gradient, in both orders (the task loss Algorithm 1 optimises, plus the anchor)."""
    torch.manual_seed(0)
    m = MetaVerseNet(TINY)
    rng = np.random.default_rng(4)
    sup, qry = const_batch(rng, 2, 0.6), const_batch(rng, 2, 0.6)
    lc = LossConfig()
    params = {n: p.detach().clone().requires_grad_(True) for n, p in parameters_of(m).items()}
    g0 = dict(zip(params, torch.autograd.grad(frame_loss(m, params, qry, lc, False), list(params.values()),
                                              allow_unused=True, materialize_grads=True)))
    for first_order in (True, False):
        base = MetaConfig(inner_steps=2, inner_lr=0.05, first_order=first_order, scope="head")
        g, _ = meta_gradient(m, [(sup, qry)], base, lc)
        ga, _ = meta_gradient(m, [(sup, qry)], MetaConfig(**{**base.__dict__, "anchor": 0.5}), lc)
        for n in g:
            torch.testing.assert_close(ga[n], g[n] + 0.5 * g0[n], rtol=1e-4, atol=1e-6)


def test_maml_on_a_task_family_with_hidden_offsets():
    """Tasks differ by a hidden constant offset of the cost: the adapted query loss is below the
    unadapted one, and meta steps lower the adapted query loss on fresh tasks."""
    torch.manual_seed(0)
    rng = np.random.default_rng(3)
    m = MetaVerseNet(TINY)

    def tasks(k):
        out = []
        for _ in range(k):
            o = rng.uniform(0.0, 3.0)
            out.append((const_batch(rng, 2, o), const_batch(rng, 2, o)))
        return out

    mc = MetaConfig(inner_steps=1, inner_lr=0.1)
    held = tasks(4)

    def adapted_query(model, steps):
        cfg = MetaConfig(inner_steps=steps, inner_lr=0.1)
        return np.mean([float(task_loss(model, parameters_of(model), s, q, cfg, LossConfig(nontrav_weight=0), False))
                        for s, q in held])

    assert adapted_query(m, 1) < adapted_query(m, 0)
    before = adapted_query(m, 1)
    opt = torch.optim.Adam(m.parameters(), lr=3e-3)
    for _ in range(12):
        meta_step(m, opt, tasks(2), mc, LossConfig(nontrav_weight=0))
    assert adapted_query(m, 1) < before


def test_nontraversability_separates_an_obstacle_from_driven_ground():
    cfg = TINY
    torch.manual_seed(0)
    rng = np.random.default_rng(4)
    m = MetaVerseNet(cfg)
    H, W = cfg.grid.shape
    obst = np.zeros((H, W), bool)
    obst[10:13, 20:23] = True  # a 4.8 m block of tall posts, never driven
    drive = np.zeros((H, W), bool)
    drive[:, 14:17] = True  # the driven strip

    def frame():
        pts = [ground_cloud(rng, 4000)]
        xc, yc = cfg.grid.cell_centres()
        ii, jj = np.nonzero(obst)
        for i, j in zip(ii, jj):
            z = rng.uniform(-1.5, 2.5, 40)
            pts.append(np.column_stack([np.full(40, xc[i]) + rng.uniform(-0.7, 0.7, 40),
                                        np.full(40, yc[j]) + rng.uniform(-0.7, 0.7, 40), z]).astype(np.float32))
        return np.concatenate(pts)

    batches = [make_batch([frame(), frame()], [5.0, 5.0], np.zeros((2, H, W), np.float32),
                          np.stack([drive, drive]), cfg, 1.0) for _ in range(3)]
    opt = torch.optim.Adam(m.parameters(), lr=1e-2)
    for it in range(60):
        b = batches[it % 3]
        opt.zero_grad()
        mu, sigma, nt = m(b.pillars, b.speed)
        nnpu_loss(nt, b.mask, b.pillars.occupied, prior=0.9).backward()
        opt.step()
    pred = m.predict([frame()], [5.0])
    p = pred.nontrav_prob[0]
    assert float(p[torch.from_numpy(obst)].mean()) > 0.5
    assert float(p[torch.from_numpy(drive)].mean()) < 0.2
    assert float(p[torch.from_numpy(obst)].mean()) > float(p[torch.from_numpy(drive)].mean()) + 0.4


def test_nnpu_loss_reduces_to_the_positive_risk_without_unlabelled():
    logit = torch.zeros(1, 2, 2)
    pos = torch.tensor([[[True, False], [False, False]]])
    assert nnpu_loss(logit, pos, pos, 0.9).item() == 0.0  # no unlabelled cells: zero
    obs = torch.ones(1, 2, 2, dtype=torch.bool)
    # g = 0: softplus = ln 2 everywhere: 0.9 ln 2 + (ln 2 - 0.9 ln 2)
    assert nnpu_loss(logit, pos, obs, 0.9).item() == pytest.approx(math.log(2))
    # unlabelled scored far more traversable than the positives: the negative-risk estimate is < 0
    # and the reversed step's value -(R_u^- - prior R_p^-) is returned
    g = torch.tensor([[[0.0, -5.0], [-5.0, -5.0]]])  # nontrav logit = -g
    sp = torch.nn.functional.softplus
    r_neg = float(sp(torch.tensor(-5.0)) - 0.9 * sp(torch.tensor(0.0)))
    assert r_neg < 0 and nnpu_loss(-g, pos, obs, 0.9).item() == pytest.approx(-r_neg)
    with pytest.raises(ValueError, match="prior"):
        LossConfig(prior=1.0)


def test_checkpoint_round_trip_and_clear_errors(tmp_path):
    torch.manual_seed(0)
    m = MetaVerseNet(TINY)
    path = save_checkpoint(tmp_path / "m.pt", m, kind="metaverse", preset="tiny", label_scale=4.0,
                           train_config={"config": {"mode": "meta"}})
    m2, payload = load_checkpoint(path, preset="tiny", kind="metaverse")
    assert payload["label_scale"] == 4.0 and m2.cfg == TINY
    assert all(torch.equal(a, b) for a, b in zip(m.state_dict().values(), m2.state_dict().values()))
    assert not list(tmp_path.glob("*.tmp"))
    with pytest.raises(CheckpointError, match=r"m\.pt.*preset 'tiny', expected 'cpu'"):
        load_checkpoint(path, preset="cpu")
    with pytest.raises(CheckpointError, match="kind"):
        load_checkpoint(path, kind="baseline")
    trunc = tmp_path / "trunc.pt"
    trunc.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    with pytest.raises(CheckpointError, match=r"trunc\.pt: not a readable checkpoint"):
        load_checkpoint(trunc)
    foreign = tmp_path / "foreign.pt"
    torch.save({"weights": torch.zeros(3)}, foreign)
    with pytest.raises(CheckpointError, match=r"foreign\.pt: not an offroad-metaverse-model"):
        load_checkpoint(foreign)
    text = tmp_path / "text.pt"
    text.write_text("hello")
    with pytest.raises(ValueError, match="text.pt"):
        load_checkpoint(text)
    with pytest.raises(CheckpointError, match="no such"):
        load_checkpoint(tmp_path / "missing.pt")
    bad = copy.deepcopy(m)
    with torch.no_grad():
        next(bad.parameters()).fill_(float("nan"))
    save_checkpoint(tmp_path / "nan.pt", bad, kind="baseline", preset="tiny", label_scale=1.0)
    with pytest.raises(CheckpointError, match="non-finite"):
        load_checkpoint(tmp_path / "nan.pt")


def test_head_scope_reuses_the_unet_features_and_matches_the_full_path():
    """The head-only inner loop computes the U-Net once; its result equals the plain unroll."""
    torch.manual_seed(0)
    rng = np.random.default_rng(5)
    m = MetaVerseNet(TINY).double()
    b = const_batch(rng, 2, 1.0)
    b.pillars.features, b.pillars.local = b.pillars.features.double(), b.pillars.local.double()
    b = FrameBatch(b.pillars, b.speed.double(), b.cost.double(), b.mask)
    fast = adapt(m, parameters_of(m), b, 3, 0.05, "head")
    ref = {n: p.detach().clone().requires_grad_(n.startswith("head_")) for n, p in parameters_of(m).items()}
    for _ in range(3):
        names = [n for n in ref if n.startswith("head_")]
        gs = torch.autograd.grad(frame_loss(m, ref, b, LossConfig(), False), [ref[n] for n in names])
        ref.update({n: (ref[n] - 0.05 * g).detach().requires_grad_(True) for n, g in zip(names, gs)})
    for n in fast:
        torch.testing.assert_close(fast[n], ref[n].detach(), rtol=1e-10, atol=1e-12)


def test_inner_gradient_clip_bounds_each_step():
    torch.manual_seed(0)
    rng = np.random.default_rng(6)
    m = MetaVerseNet(TINY)
    b = const_batch(rng, 2, 8.0)  # far from the initial prediction: a large gradient
    p0 = {n: p.detach().clone() for n, p in parameters_of(m).items()}
    lr, clip = 0.1, 0.5
    one = adapt(m, parameters_of(m), b, 1, lr, "all", grad_clip=clip)
    moved = torch.sqrt(sum(((one[n] - p0[n]) ** 2).sum() for n in p0))
    free = adapt(m, parameters_of(m), b, 1, lr, "all")
    moved_free = torch.sqrt(sum(((free[n] - p0[n]) ** 2).sum() for n in p0))
    assert float(moved) == pytest.approx(lr * clip, rel=1e-4) and float(moved_free) > lr * clip
    g, _ = meta_gradient(m, [(b, b)], MetaConfig(inner_steps=2, inner_lr=lr, grad_clip=clip))
    assert all(torch.isfinite(v).all() for v in g.values())  # differentiable through the clip


@pytest.mark.parametrize("kind", ["metaverse", "baseline"])
def test_shipped_weights_load_and_predict(kind):
    """The package ships trained cpu weights (docs/MODEL_CARD.md); they load and give finite maps."""
    model, payload = load_shipped(kind, "cpu")
    assert payload["kind"] == kind and payload["preset"] == "cpu" and payload["normaliser"].kind == "log"
    assert "optimizer" not in payload["extra"]
    rng = np.random.default_rng(7)
    pred = model.predict([ground_cloud(rng, 5000, model.cfg)], [6.0])
    assert pred.mu.shape == (1, 128, 128) and torch.isfinite(pred.mu).all() and torch.isfinite(pred.std).all()


def test_frame_stats_give_each_frame_of_a_batch_its_single_frame_maps():
    """Training normalises the pillar features over the batch's points; with ``frame_stats`` each
    frame keeps its own statistics, so a frame predicted in a batch gets what it gets alone."""
    torch.manual_seed(0)
    model = MetaVerseNet(model_preset("tiny")).eval()
    rng = np.random.default_rng(0)
    clouds = [np.column_stack([rng.uniform(0, 40, 800), rng.uniform(-20, 20, 800),
                               rng.normal(0.0, 0.3 * (k + 1), 800)]).astype(np.float32) for k in range(3)]
    speed = torch.tensor([2.0, 5.0, 8.0])
    with torch.no_grad():
        alone = [model(pillarize([c], model.cfg), speed[k:k + 1]) for k, c in enumerate(clouds)]
        per_frame = model(pillarize(clouds, model.cfg), speed, frame_stats=True)
        pooled = model(pillarize(clouds, model.cfg), speed)
    for i in range(3):  # mu, sigma, non-traversability logit
        torch.testing.assert_close(per_frame[i], torch.cat([a[i] for a in alone]), atol=1e-4, rtol=1e-4)
    assert (pooled[0] - torch.cat([a[0] for a in alone])).abs().max() > 1e-3  # the batch's statistics differ


@pytest.mark.parametrize("frames", [1, 3])
def test_inference_layout_computes_the_training_paths_function(frames):
    """Without autograd the canvas is scattered cell-major (channels-last) and the head runs as
    batched products with its 2-output layer transposed; with autograd's code paths (a grad-enabled
    pass in which nothing requires a gradient) the same network gives the same maps to float
    rounding, the training path's canvas being channel-major."""
    torch.manual_seed(0)
    model = MetaVerseNet(model_preset("tiny")).eval()
    rng = np.random.default_rng(3)
    clouds = [np.column_stack([rng.uniform(0, 40, 900), rng.uniform(-20, 20, 900),
                               rng.normal(0.0, 0.4, 900)]).astype(np.float32) for _ in range(frames)]
    p, speed = pillarize(clouds, model.cfg), torch.linspace(2.0, 8.0, frames)
    model.requires_grad_(False)
    with torch.no_grad():
        canvas_fast = model.pillar_net(p, True)
        fast = model(p, speed, frame_stats=True)
    with torch.enable_grad():
        canvas_ref = model.pillar_net(p, True)
        ref = model(p, speed, frame_stats=True)
    assert canvas_fast.is_contiguous(memory_format=torch.channels_last) and canvas_ref.is_contiguous()
    assert torch.equal(canvas_fast, canvas_ref)  # a max per pillar: the same values in another layout
    for a, b in zip(fast, ref):  # mu, sigma, non-traversability logit
        torch.testing.assert_close(a, b, atol=1e-5, rtol=1e-5)
    assert fast[0].std() > 0  # a map, not a constant

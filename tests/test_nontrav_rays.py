"""Ray evidence of the non-traversability branch (traversability/model/rays.py) on ray-cast scenes:
a solid rock stops the rays, a grass tuft of the same height lets them through."""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import torch

from traversability.model import MetaVerseNet, load_checkpoint, model_preset, pillarize, save_checkpoint
from traversability.model.pillars import cell_step
from traversability.model.rays import ray_evidence
from traversability.train_nontrav import copy_branch, with_config

GROUND_Z = -1.5  # m, vehicle frame: the sensor stands 1.5 m above flat ground
ORIGIN = (0.0, 0.0, 0.0)
# 0.4 m cells as in the cpu preset, on a 12.8 m square, rays from ORIGIN
SMALL = replace(model_preset("tiny"), resolution=0.4, x_max=12.8, y_min=-6.4, y_max=6.4, max_points_per_pillar=24,
                nontrav_rays=True, sensor_origin=ORIGIN)


def _cast(cylinders: list[tuple[float, float, float, float]], beams: int = 48, azimuths: int = 600) -> np.ndarray:
    """Returns of a LiDAR at ORIGIN (elevations -35..0 deg, azimuths -60..60 deg) over the ground
    plane and solid vertical cylinders ``(x, y, radius, height)`` standing on it; (N, 3)."""
    el, az = np.meshgrid(np.radians(np.linspace(-35, 0, beams)), np.radians(np.linspace(-60, 60, azimuths)), indexing="ij")
    d = np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], -1).reshape(-1, 3)
    t = np.where(d[:, 2] < -1e-9, (GROUND_Z - ORIGIN[2]) / np.minimum(d[:, 2], -1e-9), np.inf)
    for cx, cy, r, h in cylinders:
        # side: |t d_xy - c|^2 = r^2
        a = d[:, 0] ** 2 + d[:, 1] ** 2
        b = -2 * (d[:, 0] * cx + d[:, 1] * cy)
        disc = b * b - 4 * a * (cx * cx + cy * cy - r * r)
        ts = np.where(disc >= 0, (-b - np.sqrt(np.maximum(disc, 0))) / (2 * a), np.inf)
        with np.errstate(invalid="ignore"):
            zs = ORIGIN[2] + ts * d[:, 2]
        ts = np.where((ts > 0) & (zs >= GROUND_Z) & (zs <= GROUND_Z + h), ts, np.inf)
        # top disc
        tt = np.where(d[:, 2] < -1e-9, (GROUND_Z + h - ORIGIN[2]) / np.minimum(d[:, 2], -1e-9), np.inf)
        inside = (tt * d[:, 0] - cx) ** 2 + (tt * d[:, 1] - cy) ** 2 <= r * r
        t = np.minimum(t, np.minimum(ts, np.where(inside & (tt > 0), tt, np.inf)))
    hit = np.isfinite(t) & (t < 40.0)
    return (d[hit] * t[hit, None]).astype(np.float32)


def _scene(rng: np.random.Generator) -> tuple[np.ndarray, tuple[float, float], tuple[float, float]]:
    rock, tuft = (6.0, -2.5), (6.0, 2.5)
    stems = [(tuft[0] + rng.normal(0, 0.35), tuft[1] + rng.normal(0, 0.35), 0.05, 1.0) for _ in range(6)]
    return _cast([(rock[0], rock[1], 0.6, 1.0)] + stems), rock, tuft


def _near(centre: tuple[float, float], radius: float) -> np.ndarray:
    xc, yc = SMALL.grid.cell_centres()
    X, Y = np.meshgrid(xc, yc, indexing="ij")
    return np.hypot(X - centre[0], Y - centre[1]) <= radius


def test_rays_pass_through_a_tuft_and_stop_at_a_rock_of_the_same_height() -> None:
    cloud, rock, tuft = _scene(np.random.default_rng(0))
    p = pillarize([cloud], SMALL)
    rays = p.rays[0].numpy()
    tall = (cell_step(p, SMALL.grid.shape)[0] >= SMALL.nontrav_min_step).numpy()
    seen = rays.sum(0) > 0
    # cells whose centre lies on the rock (its edge cells are partly seen through, as they are)
    rock_cells, tuft_cells = tall & seen & _near(rock, 0.45), tall & seen & _near(tuft, 1.5)
    assert rock_cells.sum() >= 2 and tuft_cells.sum() >= 3
    assert rays[1][rock_cells].mean() > 0.8, rays[:, rock_cells]  # opaque
    assert rays[0][tuft_cells].mean() > 0.5, rays[:, tuft_cells]  # seen through
    assert rays[0][rock_cells].max() < rays[0][tuft_cells].mean()
    # permeability + opacity = 1 where a ray tells, (0, 0) elsewhere, never on flat cells
    np.testing.assert_allclose(rays.sum(0)[seen], 1.0, atol=1e-6)
    assert not seen[~tall].any()


def test_ray_evidence_is_empty_without_tall_cells_and_checks_the_origin() -> None:
    cloud = _cast([])
    p = pillarize([cloud], SMALL)
    assert float(p.rays.abs().sum()) == 0.0
    H, W = SMALL.grid.shape
    got = ray_evidence(torch.empty(0, 3), ORIGIN, SMALL.grid, torch.zeros(H, W), torch.zeros(H, W) - 1.0, 0.3)
    assert got.shape == (2, H, W) and float(got.abs().sum()) == 0.0
    with pytest.raises(ValueError, match="sensor_origin"):
        replace(SMALL, sensor_origin=(0.0, float("nan"), 1.0))


def test_a_branch_with_rays_keeps_the_cost_maps_and_travels_in_checkpoints(tmp_path) -> None:
    torch.manual_seed(0)
    plain_cfg = replace(SMALL, nontrav_rays=False)
    plain = MetaVerseNet(plain_cfg)
    with_rays = with_config(plain, SMALL)
    cloud, _, _ = _scene(np.random.default_rng(1))
    a, b = plain.predict([cloud], [4.0]), with_rays.predict([cloud], [4.0])
    assert torch.equal(a.mu, b.mu) and torch.equal(a.sigma, b.sigma)  # the cost network is carried over
    assert with_rays.nontrav_conv.in_channels == plain.nontrav_conv.in_channels + 2
    with pytest.raises(ValueError, match="ray evidence"):
        with_rays.nontrav_logits(pillarize([cloud], plain_cfg))
    src = save_checkpoint(tmp_path / "rays.pt", with_rays, kind="baseline", preset="custom", label_scale=1.0)
    dst = save_checkpoint(tmp_path / "plain.pt", plain, kind="metaverse", preset="custom", label_scale=1.0)
    merged, payload = load_checkpoint(copy_branch(dst, src, tmp_path / "merged.pt"))
    assert merged.cfg.nontrav_rays and payload["kind"] == "metaverse"
    c = merged.predict([cloud], [4.0])
    assert torch.equal(c.mu, a.mu) and torch.equal(c.nontrav, b.nontrav)

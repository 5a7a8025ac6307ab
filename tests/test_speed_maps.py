"""Per-speed cost maps: the network's head at several speeds, the observation's ``cost_map_speeds``
and the controller's Stable term read at each rollout state's own speed."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from controllers.costs import CostConfig, RunningCost
from offroad_env import env_preset
from offroad_env.costmaps import CostMap, CostMapSpec, provider_per_speed
from offroad_env.costmaps.base import encode, encode_speed_means
from offroad_env.env import OffRoadEnv
from traversability.model.config import model_preset
from traversability.model.network import MetaVerseNet

SPEEDS = (2.0, 5.0, 8.0)


def _patch_maps(H: int = 40, W: int = 40) -> tuple[torch.Tensor, torch.Tensor]:
    """A costly patch over rows 10-19 (x = 0.25..4.75 m at 0.5 m cells) whose cost grows with
    speed: 0.1 at 2 m/s, 0.4 at 5 m/s, 0.9 at 8 m/s; 0 elsewhere."""
    cm = torch.zeros(3, H, W)
    cm[2] = 1.0
    layers = torch.zeros(len(SPEEDS), H, W)
    for k, c in enumerate((0.1, 0.4, 0.9)):
        layers[k, 10:20] = c
    cm[0] = layers[1]
    return cm, layers


def _cost(layers: torch.Tensor | None, cm: torch.Tensor, speeds=SPEEDS) -> RunningCost:
    cfg = CostConfig(map_resolution=0.5, map_speeds=speeds if layers is not None else ())
    path = torch.tensor([[0.0, 0.0], [1.0, 0.0]])
    return RunningCost(cfg, cm, path, half_width=8.0, target_speed=8.0, speed_maps=layers)


def test_stable_is_read_at_each_state_speed_and_interpolated():
    cm, layers = _patch_maps()
    rc = _cost(layers, cm)
    inside = [2.25, 0.0, 0.0]
    v = torch.tensor([0.0, 2.0, 3.5, 5.0, 6.5, 8.0, 12.0])
    q = rc(torch.tensor([inside + [float(s)] for s in v]))
    speed_term = ((v / 8.0 - 1.0) ** 2).clamp(max=1.0)
    stable = (q - speed_term) / 10.0
    expected = torch.tensor([0.1, 0.1, 0.25, 0.4, 0.65, 0.9, 0.9])  # clamped at both ends
    assert torch.allclose(stable, expected, atol=1e-4)
    # off the patch the speed does not matter
    q_out = rc(torch.tensor([[-3.0, 0.0, 0.0, 2.0], [-3.0, 0.0, 0.0, 8.0]]))
    assert torch.allclose(q_out - ((torch.tensor([2.0, 8.0]) / 8 - 1) ** 2), torch.zeros(2), atol=1e-5)


def test_slowing_over_the_patch_costs_less_than_crossing_it_at_speed():
    """Two rollouts over the same positions: one slows to 2 m/s on the patch, one holds 8 m/s.
    With per-speed maps the slow one's summed Stable cost is lower; with one map (the mean at
    the current speed) both pay the same Stable cost."""
    cm, layers = _patch_maps()
    x = torch.linspace(0.0, 6.0, 25)
    fast = torch.stack([x, torch.zeros_like(x), torch.zeros_like(x), torch.full_like(x, 8.0)], -1)
    slow = fast.clone()
    slow[:, 3] = torch.where((x > 0.0) & (x < 5.0), 2.0, 8.0)
    states = torch.stack([fast, slow], dim=1)  # (T, K=2, 4)
    speed_term = ((states[..., 3] / 8.0 - 1.0) ** 2).clamp(max=1.0).sum(0)
    stable_per_speed = _cost(layers, cm).total(states) - speed_term
    stable_one_map = _cost(None, cm).total(states) - speed_term
    assert stable_per_speed[1] < 0.2 * stable_per_speed[0]
    assert stable_one_map[0] == pytest.approx(float(stable_one_map[1]), rel=1e-5)


def test_speed_maps_are_checked():
    cm, layers = _patch_maps()
    with pytest.raises(ValueError, match="speed_maps"):
        _cost(layers[:2], cm)
    with pytest.raises(ValueError, match="map_speeds"):
        CostConfig(map_speeds=(5.0, 2.0))
    with pytest.raises(ValueError, match="map_speeds"):
        CostConfig(map_speeds=(5.0,))


def test_network_predicts_per_speed_with_one_dense_pass():
    torch.manual_seed(0)
    model = MetaVerseNet(model_preset("tiny"))
    cloud = np.random.default_rng(0).uniform([0, -8, -0.3], [15, 8, 0.5], (3000, 3)).astype(np.float32)
    pred = model.predict([cloud], [3.0], speeds=(1.0, 3.0, 9.0))
    assert pred.mu_at.shape == (1, 3) + tuple(pred.mu.shape[1:])
    assert torch.allclose(pred.mu_at[0, 1], pred.mu[0], atol=1e-6)  # the same speed, the same map
    for k, v in enumerate((1.0, 9.0)):
        alone = model.predict([cloud], [v]).mu[0]
        assert torch.allclose(pred.mu_at[0, 2 * k], alone, atol=1e-6)


def test_encoding_repeats_the_mean_of_a_speed_independent_map():
    spec = CostMapSpec(size=64)
    mean = np.random.default_rng(1).uniform(0, 1, (64, 64)).astype(np.float32)
    known = np.ones((64, 64), bool)
    cmap = CostMap(mean, np.zeros_like(mean), known)
    layers = encode_speed_means(cmap, spec, 3)
    assert layers.shape == (3, 64, 64) and np.array_equal(layers[1], encode(cmap, spec)[0])
    with pytest.raises(ValueError, match="speed_means"):
        CostMap(mean, np.zeros_like(mean), known, speed_means=np.zeros((2, 8, 8)))


def test_env_observes_per_speed_maps(tmp_path):
    assert provider_per_speed("metaverse") and not provider_per_speed("elevation")
    cfg = env_preset("tiny").with_overrides(provider="metaverse_static", map_speeds=SPEEDS,
                                            provider_options={"preset": "cpu"}, max_episode_steps=50)
    env = OffRoadEnv(config=cfg)
    try:
        obs, _ = env.reset(seed=0)
        for _ in range(5):
            obs, *_ = env.step(np.array([0.0, 0.2], np.float32))
        assert env.observation_space.contains(obs)
        layers = obs["cost_map_speeds"].astype(float)
        assert layers.shape == (3, 64, 64)
        known = obs["cost_map"][2] > 0
        assert known.any()
        # the shipped map's cost depends on speed: the layers differ on observed cells
        assert np.abs(layers[2] - layers[0])[known].mean() > 0.5
    finally:
        env.close()
    with pytest.raises(ValueError, match="map_speeds"):
        env_preset("tiny").with_overrides(map_speeds=(3.0,))


def test_one_rule_for_speed_lists_names_the_field():
    from traversability.speeds import validated_speeds

    assert validated_speeds("x", [1, 3.5]) == (1.0, 3.5) and validated_speeds("x", ()) == ()
    assert validated_speeds("x", [4], allow_single=True) == (4.0,)
    for bad in ([4.0], [3.0, 3.0], [-1.0, 2.0], [1.0, float("nan")], "ab"):
        with pytest.raises(ValueError, match="MyConfig.speeds"):
            validated_speeds("MyConfig.speeds", bad)

"""OffRoadVectorEnv: N envs whose learned maps share one batched network pass a step."""
from __future__ import annotations

import json
from dataclasses import replace

import gymnasium as gym
import numpy as np
import pytest
import torch

import offroad_env  # noqa: F401  registers the ids
from offroad_env import env_preset
from offroad_env.vector import OffRoadVectorEnv
from traversability.model.checkpoint import load_checkpoint, shipped_path
from traversability.online import OnlineAdapter, OnlineConfig, predict_shared, shares_dense


def _tiny_learned(provider: str = "metaverse_static", **options):
    base = env_preset("tiny")
    return base.with_overrides(provider=provider, provider_options=options,
                               sim=replace(base.sim, lidar=replace(base.sim.lidar, rate=5.0)))


def _assert_obs_close(a: dict, b: dict) -> None:
    for key in a:
        if a[key].dtype == np.uint8:  # a map quantised to 255 levels: rounding may move a cell by one level
            diff = np.abs(a[key].astype(int) - b[key].astype(int))
            assert diff.max() <= 1 and (diff > 0).mean() < 0.01, key
        else:
            np.testing.assert_allclose(a[key], b[key], atol=1e-4, rtol=0, err_msg=key)


def test_make_vec_gives_the_batched_env_and_it_steps_like_gymnasiums_sync_vector_env() -> None:
    """Same seeds, same actions: the batched env and gymnasium's SyncVectorEnv of single envs give
    the same rewards, endings and autoresets (NEXT_STEP) step for step, the maps to rounding."""
    cfg = _tiny_learned()
    ours = gym.make_vec("OffRoad-v0", num_envs=3, config=cfg, max_episode_steps=4)
    theirs = gym.make_vec("OffRoad-v0", num_envs=3, vectorization_mode="sync", config=cfg, max_episode_steps=4)
    assert isinstance(ours.unwrapped, OffRoadVectorEnv) and ours.unwrapped.batch_maps
    assert ours.observation_space == theirs.observation_space and ours.action_space == theirs.action_space
    a, _ = ours.reset(seed=5)
    b, _ = theirs.reset(seed=5)
    _assert_obs_close(a, b)
    rng = np.random.default_rng(0)
    ended = 0
    for _ in range(10):  # two time-limit endings and their autoreset steps
        act = rng.uniform(-0.3, 0.7, (3, 2)).astype(np.float32)
        a, ra, ta, ua, ia = ours.step(act)
        b, rb, tb, ub, ib = theirs.step(act)
        assert ours.observation_space.contains(a)
        _assert_obs_close(a, b)
        np.testing.assert_array_equal(ra, rb)
        np.testing.assert_array_equal(ta, tb)
        np.testing.assert_array_equal(ua, ub)
        np.testing.assert_allclose(ia["progress"], ib["progress"])
        ended += int(ua.sum())
    assert ended >= 3
    ours.close()
    theirs.close()


def test_same_step_autoreset_returns_the_final_observation() -> None:
    envs = OffRoadVectorEnv(2, config=_tiny_learned(), max_episode_steps=2, autoreset_mode="SameStep")
    obs, _ = envs.reset(seed=1)
    for _ in range(2):
        obs, r, term, trunc, info = envs.step(np.zeros((2, 2), np.float32))
    assert trunc.all() and "final_obs" in info and info["_final_obs"].all()
    assert info["final_obs"][0]["cost_map"].shape == obs["cost_map"].shape[1:]
    np.testing.assert_allclose(info["progress"], 0.0)  # the infos of the new episodes' resets
    envs.close()


def test_bad_arguments_name_the_field() -> None:
    with pytest.raises(ValueError, match="num_envs"):
        OffRoadVectorEnv(0, config=_tiny_learned())
    with pytest.raises(ValueError, match="autoreset_mode"):
        OffRoadVectorEnv(1, config=_tiny_learned(), autoreset_mode="Disabled")
    envs = OffRoadVectorEnv(2, config=_tiny_learned())
    envs.reset(seed=0)
    with pytest.raises(ValueError, match="actions must have shape"):
        envs.step(np.zeros((3, 2), np.float32))
    envs.close()


def test_rule_maps_step_alone() -> None:
    envs = OffRoadVectorEnv(2, config=env_preset("tiny").with_overrides(provider="elevation"))
    assert not envs.batch_maps
    envs.reset(seed=0)
    obs, *_ = envs.step(np.zeros((2, 2), np.float32))
    assert obs["cost_map"].shape[0] == 2
    envs.close()


def test_predict_shared_equals_one_pass_per_adapter_with_their_own_heads() -> None:
    """Three adapters of one checkpoint, two with their heads moved (as adaptation would): the
    batched pass gives each the maps its own predict() gives, to float rounding."""
    torch.manual_seed(0)
    adapters = []
    for k in range(3):
        model, payload = load_checkpoint(shipped_path("metaverse", "cpu"))
        adapters.append(OnlineAdapter(model, payload["normaliser"], OnlineConfig(mode="sync").resolved(
            payload.get("train_config"))))
        with torch.no_grad():
            for name, p in model.named_parameters():
                if name.startswith("head_") and k:
                    p.add_(0.05 * k * torch.randn_like(p))
    assert shares_dense(adapters)
    rng = np.random.default_rng(0)
    clouds = [np.column_stack([rng.uniform(0, 40, 3000), rng.uniform(-20, 20, 3000),
                               rng.normal(0, 0.2, 3000)]).astype(np.float32) for _ in range(3)]
    speeds = [3.0, 6.0, 9.0]
    batched = predict_shared(adapters, clouds, speeds, (2.0, 8.0))
    for a, c, s, got in zip(adapters, clouds, speeds, batched):
        want = a.predict(c, s, (2.0, 8.0))
        for field in ("mu", "sigma", "nontrav", "mu_at"):
            torch.testing.assert_close(getattr(got, field), getattr(want, field), atol=1e-4, rtol=1e-4)
        assert torch.equal(got.occupied, want.occupied)
    assert not torch.allclose(batched[0].mu, batched[1].mu)  # the heads differ, so do the maps
    with torch.no_grad():  # a U-Net weight that differs: no shared pass
        next(p for n, p in adapters[2].model.named_parameters() if n.startswith("unet")).add_(0.1)
    assert not shares_dense(adapters)
    for a in adapters:
        a.close()


def test_sb3_trains_through_the_adapter_and_sees_terminal_observations() -> None:
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecMonitor

    from offroad_env.sb3_vec import SB3VecEnv

    with pytest.raises(ValueError, match="SAME_STEP"):
        SB3VecEnv(OffRoadVectorEnv(1, config=_tiny_learned()))
    envs = OffRoadVectorEnv(2, config=_tiny_learned(), max_episode_steps=3, autoreset_mode="SameStep")
    venv = SB3VecEnv(envs)
    venv.seed(4)
    obs = venv.reset()
    assert obs["cost_map"].shape == (2, 3, 64, 64)
    dones_seen = 0
    for _ in range(3):
        venv.step_async(np.zeros((2, 2), np.float32))
        obs, rewards, dones, infos = venv.step_wait()
        assert rewards.dtype == np.float32 and len(infos) == 2
        for d, info in zip(dones, infos):
            if d:
                dones_seen += 1
                assert info["TimeLimit.truncated"] and info["terminal_observation"]["state"].shape == (10,)
    assert dones_seen == 2
    assert venv.get_attr("config")[0] is envs.envs[0].config
    model = PPO("MultiInputPolicy", VecMonitor(venv), n_steps=4, batch_size=8, n_epochs=1, seed=0)
    model.learn(total_timesteps=8)
    assert model.num_timesteps == 8
    venv.close()

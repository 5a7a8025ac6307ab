"""OffRoad environments: checkers on every id, determinism, options, lifetime, vector envs."""

from __future__ import annotations

import gc
import pickle
import resource
from dataclasses import replace

import gymnasium as gym
import numpy as np
import pybullet as pb
import pytest

import offroad_env
from offroad_env import ENV_IDS, env_preset
from offroad_env.env import STATE_FIELDS, OffRoadEnv
from offroad_env.sim.config import CourseConfig

TINY = env_preset("tiny")


def tiny_for(env_id: str):
    """The registered preset of ``env_id`` on the tiny world (so checks stay quick)."""
    cfg = env_preset(ENV_IDS[env_id])
    return replace(cfg, sim=replace(TINY.sim, physics_rate=cfg.sim.physics_rate, lidar=cfg.sim.lidar,
                                    solver_iterations=cfg.sim.solver_iterations,
                                    terrain=replace(TINY.sim.terrain, scene=cfg.sim.terrain.scene)),
                   max_episode_steps=50, world_mode="reuse")


def test_registration_is_idempotent_and_both_spellings_work() -> None:
    offroad_env.register_envs()
    offroad_env.register_envs()
    for env_id in ENV_IDS:
        assert env_id in gym.registry
    env = gym.make("offroad_env:OffRoad-v0", config=TINY)
    assert isinstance(env.unwrapped, OffRoadEnv)
    env.close()


@pytest.mark.parametrize("env_id", sorted(ENV_IDS))
def test_gymnasium_check_env(env_id: str) -> None:
    from gymnasium.utils.env_checker import check_env

    env = gym.make(env_id, config=tiny_for(env_id))
    # check_env warns that the render-mode check is skipped when render_mode is None; the
    # render path is covered by test_render_rgb_array. No other warning is expected.
    with _no_warnings_except("render"):
        check_env(env.unwrapped, skip_render_check=True)
    env.close()


class _no_warnings_except:
    def __init__(self, allowed: str) -> None:
        self.allowed = allowed

    def __enter__(self):
        import warnings

        self._ctx = warnings.catch_warnings(record=True)
        self._log = self._ctx.__enter__()
        warnings.simplefilter("always")
        return self

    def __exit__(self, *exc):
        self._ctx.__exit__(*exc)
        bad = [str(w.message) for w in self._log if self.allowed not in str(w.message)]
        assert not bad, bad
        return False


def test_sb3_check_env() -> None:
    from stable_baselines3.common.env_checker import check_env

    env = OffRoadEnv(config=tiny_for("OffRoad-fast-v0"))
    # SB3 warns once that "path" (P, 2) is neither an image nor a 1-D vector: its
    # MultiInputPolicy flattens such keys itself (CombinedExtractor), so (P, 2) is kept as the
    # documented vehicle-frame layout of docs/INTERFACES.md.
    check_env(env, warn=True)
    env.close()


def _rollout(env: gym.Env, seed: int, steps: int = 30) -> tuple[list[np.ndarray], list[float]]:
    obs, _ = env.reset(seed=seed)
    rng = np.random.default_rng(0)
    states, rewards = [obs["state"].copy()], []
    for _ in range(steps):
        obs, r, term, trunc, _ = env.step(rng.uniform(-0.3, 0.6, 2).astype(np.float32))
        states.append(np.concatenate([obs["state"], obs["cost_map"].ravel().astype(np.float32)]))
        rewards.append(r)
        if term or trunc:
            break
    return states, rewards


def test_same_seed_same_rollout() -> None:
    a, b = OffRoadEnv(config=TINY), OffRoadEnv(config=TINY)
    sa, ra = _rollout(a, 11)
    sb, rb = _rollout(b, 11)
    assert len(sa) == len(sb)
    for x, y in zip(sa, sb):
        np.testing.assert_array_equal(x, y)
    assert ra == rb
    sc, _ = _rollout(a, 12)
    assert not all(np.array_equal(x, y) for x, y in zip(sa[1:], sc[1:]))
    a.close()
    b.close()


def test_observation_layout_and_path_in_vehicle_frame() -> None:
    env = OffRoadEnv(config=TINY)
    obs, info = env.reset(seed=0)
    assert obs["state"].shape == (len(STATE_FIELDS),)
    assert obs["cost_map"].shape == (3, 64, 64) and obs["cost_map"].dtype == np.uint8
    path = obs["path"]
    assert abs(path[0, 1]) < 1.5 and path[3, 0] > 3.0  # the course starts ahead of the vehicle
    assert obs["state"][STATE_FIELDS.index("half_width")] == TINY.sim.course.half_width
    env.close()
    env = OffRoadEnv(config=replace(TINY, observation_dtype="float32"))
    obs, _ = env.reset(seed=0)
    assert obs["cost_map"].dtype == np.float32 and obs["cost_map"].max() <= 1.0
    env.close()


def test_bad_actions_and_unknown_fields() -> None:
    env = OffRoadEnv(config=TINY)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="finite"):
        env.step(np.array([np.nan, 0.0], np.float32))
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros(3, np.float32))
    env.step(np.array([5.0, -7.0], np.float32))  # clipped, not an error
    assert np.all(env._prev_action == np.array([1.0, -1.0], np.float32))
    env.close()
    with pytest.raises(ValueError, match="no_such_field"):
        gym.make("OffRoad-v0", no_such_field=3)
    with pytest.raises(ValueError, match="provider"):
        OffRoadEnv(config=TINY, provider="no_such_provider")
    with pytest.raises(ValueError, match="unknown key"):
        OffRoadEnv(config=TINY).reset(seed=0, options={"weather": "rain"})


def test_reset_options_choose_the_task_and_an_unseeded_reset_reuses_the_world() -> None:
    env = OffRoadEnv(config=TINY)
    env.reset(seed=0)
    world = env.world
    env.reset()
    assert env.world is world  # re-placed, not rebuilt (timed in benchmarks/bench_env.py)
    env.reset(seed=0)
    assert env.world is not world and env.world.seed == world.seed  # a seeded reset rebuilds: same world
    env.reset(options={"classes": "grassland"})
    assert env.world is not world
    assert {r.terrain_class for r in env.world.plan.regions} == {"grassland"}
    env.reset(options={"vehicle": {"mass": 1600.0}, "scene": "adaptation"})
    assert env.world.config.vehicle.mass == 1600.0 and env.world.config.terrain.scene == "adaptation"
    assert env.sim_config.vehicle.mass == 1600.0  # the config in force, for controllers
    env.close()


def test_seeded_reset_is_a_function_of_the_seed() -> None:
    a, b = OffRoadEnv(config=TINY), OffRoadEnv(config=TINY)
    a.reset(seed=11)
    a.reset(seed=12)
    b.reset(seed=12)
    assert a.world.seed == b.world.seed
    np.testing.assert_array_equal(a.world.plan.base_heights, b.world.plan.base_heights)
    a.close()
    b.close()


def test_pool_and_new_world_modes() -> None:
    env = OffRoadEnv(config=replace(TINY, world_mode="pool", pool_size=2))
    env.reset(seed=0)
    seeds = {env.world.seed}
    for _ in range(6):
        env.reset()
        seeds.add(env.world.seed)
    assert len(seeds) == 2
    env.close()
    env = OffRoadEnv(config=replace(TINY, world_mode="new"))
    env.reset(seed=0)
    first = env.world.seed
    env.reset()
    assert env.world.seed != first
    env.close()


def test_info_has_reward_terms_motion_stats_and_success_flag() -> None:
    env = OffRoadEnv(config=replace(TINY, max_episode_steps=5))
    env.reset(seed=0)
    for _ in range(5):
        obs, r, term, trunc, info = env.step(np.array([0.0, -0.5], np.float32))
    assert trunc and not term and info["success"] is False
    terms = info["reward_terms"]
    assert terms["cost"] == pytest.approx(-TINY.reward.cost_weight * info["experienced_cost"])
    assert terms["off_course"] == terms["rollover"] == terms["collision"] == terms["lap_bonus"] == 0
    assert info["motion_episode"]["vertical_acc_max"] >= 0 and "vertical_vel_mean" in info["motion_step"]
    env.close()


def test_drive_reward_ends_a_stall_and_scores_the_lateral_offset() -> None:
    """OffRoad-fast-v0's "drive" reward: standing still ends the episode after stall_seconds
    with the stall penalty; the lateral term is -w_l (offset / half-width)^2; "lap" is the default."""
    assert offroad_env.reward_preset("lap") == offroad_env.RewardConfig()
    assert env_preset("fast").reward == offroad_env.reward_preset("drive")
    with pytest.raises(ValueError, match="unknown reward"):
        offroad_env.reward_preset("fastest")
    cfg = replace(TINY, reward=offroad_env.reward_preset("drive"), stall_seconds=2.0, max_episode_steps=100)
    env = OffRoadEnv(config=cfg)
    env.reset(seed=0)
    steps = 0
    while True:
        obs, r, term, trunc, info = env.step(np.array([0.0, -1.0], np.float32))  # brake: stand still
        steps += 1
        terms = info["reward_terms"]
        half = env.world.course.half_width
        assert terms["lateral"] == pytest.approx(-cfg.reward.lateral_weight * (info["lateral_offset"] / half) ** 2)
        if term or trunc:
            break
    assert term and info["stalled"] and steps == 20 and not info["success"]
    assert terms["stall"] == -cfg.reward.stall_penalty and r == pytest.approx(sum(terms.values()))
    env.close()


def test_off_course_terminates_with_penalty() -> None:
    env = OffRoadEnv(config=TINY)
    env.reset(seed=0)
    for _ in range(120):
        obs, r, term, trunc, info = env.step(np.array([1.0, 0.0], np.float32))
        if term:
            break
    assert term and (info["off_course"] or info["collision"])
    terms = info["reward_terms"]
    if info["off_course"]:
        assert terms["off_course"] == -TINY.reward.off_course_penalty
    if info["collision"]:
        assert terms["collision"] == -TINY.reward.collision_penalty
    assert r == pytest.approx(sum(terms.values())) and r < -40
    env.close()


def test_render_rgb_array_and_record_video(tmp_path) -> None:
    from gymnasium.wrappers import RecordVideo

    env = gym.make("OffRoad-v0", config=tiny_for("OffRoad-fast-v0"), render_mode="rgb_array")
    env = RecordVideo(env, str(tmp_path / "video"), episode_trigger=lambda i: i == 0, disable_logger=True)
    env.reset(seed=0)
    frame = env.render()
    assert frame.ndim == 3 and frame.shape[2] == 3 and frame.dtype == np.uint8 and frame.std() > 5
    for _ in range(5):
        env.step(np.array([0.0, 0.0], np.float32))
    env.close()
    assert list((tmp_path / "video").glob("*.mp4"))


def test_pickling_and_close() -> None:
    env = OffRoadEnv(config=TINY)
    env.reset(seed=0)
    clone = pickle.loads(pickle.dumps(env))
    assert clone.config == env.config and clone.world is None
    clone.reset(seed=0)
    clone.close()
    env.close()
    env.close()  # closing twice is fine


def test_make_close_cycles_leave_no_client_and_no_growing_memory() -> None:
    cfg = replace(TINY, sim=replace(TINY.sim, terrain=replace(TINY.sim.terrain, size=44.0, region_length=10.0,
                                                               feature_density=0.3),
                                    course=CourseConfig(mean_radius=6.0, radius_variation=0.1, n_harmonics=1)),
                  provider="fast", use_lidar=False)
    rss = []
    for i in range(120):
        env = gym.make("OffRoad-v0", config=cfg)
        env.reset(seed=i)
        env.step(np.zeros(2, np.float32))
        env.close()
        if i in (20, 119):
            gc.collect()
            rss.append(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)
    assert not any(pb.isConnected(c) for c in range(256))
    # kB: no growth beyond noise over 99 cycles (measured: +4.5 MB; a leak of 350 kB a cycle fails)
    assert rss[1] - rss[0] < 35_000, rss


def test_async_vector_env_steps_with_distinct_seeds() -> None:
    cfg = tiny_for("OffRoad-fast-v0")
    envs = gym.vector.AsyncVectorEnv([lambda: gym.make("OffRoad-v0", config=cfg) for _ in range(2)])
    obs, infos = envs.reset(seed=5)
    assert infos["world_seed"][0] != infos["world_seed"][1]
    first = infos["world_seed"].copy()
    for _ in range(3):
        obs, r, term, trunc, infos = envs.step(np.zeros((2, 2), np.float32))
    assert obs["cost_map"].shape == (2, 3, 64, 64)
    envs.close()
    envs = gym.vector.AsyncVectorEnv([lambda: gym.make("OffRoad-v0", config=cfg) for _ in range(2)])
    _, infos = envs.reset(seed=5)
    np.testing.assert_array_equal(infos["world_seed"], first)  # reproducible per worker
    envs.close()


def test_sb3_subproc_vec_env_steps() -> None:
    from stable_baselines3.common.vec_env import SubprocVecEnv

    cfg = tiny_for("OffRoad-fast-v0")
    venv = SubprocVecEnv([lambda: OffRoadEnv(config=cfg) for _ in range(2)])
    venv.seed(3)
    obs = venv.reset()
    obs, r, done, info = venv.step(np.zeros((2, 2), np.float32))
    assert obs["state"].shape == (2, len(STATE_FIELDS)) and r.shape == (2,)
    venv.close()


def test_make_vec_equals_single_envs_step_for_step() -> None:
    """``gymnasium.make_vec("OffRoad-v0", num_envs=2)`` (sync) gives, env by env, what two single
    envs reset with the same seeds give; the learned map (meta-learned weights, no adaptation
    thread, so the step is deterministic) and its LiDAR at 5 Hz included."""
    base = env_preset("tiny")
    cfg = base.with_overrides(provider="metaverse_static",
                              sim=replace(base.sim, lidar=replace(base.sim.lidar, rate=5.0)))
    vec = gym.make_vec("OffRoad-v0", num_envs=2, vectorization_mode="sync", config=cfg)
    singles = [gym.make("OffRoad-v0", config=cfg) for _ in range(2)]
    obs, _ = vec.reset(seed=[21, 22])
    one = [e.reset(seed=s)[0] for e, s in zip(singles, (21, 22))]
    rng = np.random.default_rng(0)
    for _ in range(6):
        for i in range(2):
            for key in one[i]:
                np.testing.assert_array_equal(obs[key][i], one[i][key])
        actions = rng.uniform(-0.3, 0.6, (2, 2)).astype(np.float32)
        obs, r, term, trunc, _ = vec.step(actions)
        steps = [e.step(a) for e, a in zip(singles, actions)]
        one = [s[0] for s in steps]
        np.testing.assert_array_equal(r, [s[1] for s in steps])
    assert obs["cost_map"].shape == (2, 3, 64, 64)
    vec.close()
    for e in singles:
        e.close()

"""offroad_env: the OffRoad Gymnasium environments (pybullet vehicle, LiDAR, IMU, cost maps).

Importing the package registers the environment ids (idempotently):

- ``OffRoad-v0``: mixed terrain classes along the course, cost map from the LiDAR
  (the online-adapted ``metaverse`` provider on the shipped weights).
- ``OffRoad-fast-v0``: for RL; the cost map comes from a privileged raster cast once per world
  (no per-step ray casting), 100 Hz physics, cheap reward cost.
- ``OffRoad-learned-fast-v0``: for RL on the learned map: OffRoad-v0's online-adapted
  METAVerse map from a LiDAR swept every 4th step (2.5 Hz), otherwise the settings of
  ``OffRoad-fast-v0``.
- ``OffRoad-adaptation-v0``: the adaptation scene (three bump types of one look, different
  hidden severity; paper Sec. IV-B3).
- ``OffRoad-evaluation-v0``: the navigation benchmark (Table III analogue): rough, profiled-road
  and grassland ground with large irregular bumps, a ~200 m course, a vehicle outside the data's
  family.
"""

from __future__ import annotations

import gymnasium as gym

from .config import EnvConfig, RewardConfig, env_preset, reward_preset

ENV_IDS = {
    "OffRoad-v0": "default",
    "OffRoad-fast-v0": "fast",
    "OffRoad-learned-fast-v0": "learned-fast",
    "OffRoad-adaptation-v0": "adaptation",
    "OffRoad-evaluation-v0": "evaluation",
}


def register_envs() -> None:
    """Register every id in :data:`ENV_IDS` with its preset's ``max_episode_steps`` (Gymnasium's
    ``TimeLimit``, as its own ids) and :class:`~offroad_env.vector.OffRoadVectorEnv` as its vector
    entry point (``gymnasium.make_vec(id, num_envs=N)``: the envs' learned maps share one network
    pass a step; ``vectorization_mode="sync"`` or ``"async"`` for gymnasium's own); safe to call
    any number of times. A config with a longer limit
    needs ``gym.make(id, config=cfg, max_episode_steps=cfg.max_episode_steps)``: the smaller of the
    two ends the episode."""
    for env_id, preset in ENV_IDS.items():
        if env_id not in gym.registry:
            gym.register(id=env_id, entry_point="offroad_env.env:OffRoadEnv", kwargs={"preset": preset},
                         max_episode_steps=env_preset(preset).max_episode_steps,
                         vector_entry_point="offroad_env.vector:OffRoadVectorEnv")


register_envs()

__all__ = ["ENV_IDS", "EnvConfig", "RewardConfig", "env_preset", "register_envs", "reward_preset"]

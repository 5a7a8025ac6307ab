"""The dataset collector: drives the simulator and writes episodes for ``traversability``.

It lives in ``offroad_env`` because it drives pybullet; ``traversability`` (the learning package)
imports nothing of ``offroad_env``. CLI: ``python -m offroad_env.collect`` or ``offroad-collect``.
"""
from .collector import collect, is_complete, main, run_episode
from .planning import CollectConfig, VehicleFamily, episode_classes, plan_episode
from .driver import CollectionDriver, DriverConfig, normalised_action

__all__ = ["CollectConfig", "VehicleFamily", "collect", "episode_classes", "is_complete", "main", "plan_episode",
           "run_episode", "CollectionDriver", "DriverConfig", "normalised_action"]

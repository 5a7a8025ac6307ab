"""Stable-Baselines3's ``VecEnv`` over a gymnasium vector env (e.g. :class:`~offroad_env.vector.OffRoadVectorEnv`).

    from offroad_env.sb3_vec import SB3VecEnv
    venv = SB3VecEnv(OffRoadVectorEnv(8, preset="learned-fast", autoreset_mode="SameStep"))
    PPO("MultiInputPolicy", VecMonitor(venv)).learn(10_000)

SB3 resets a finished env in the same step and hands the last observation over in
``info["terminal_observation"]``; gymnasium's ``SAME_STEP`` autoreset does the same with
``info["final_obs"]``, so the vector env must run in that mode (checked). The per-env info dicts
SB3 expects are unbatched from gymnasium's ``{key: array, "_key": mask}`` layout, and
``TimeLimit.truncated`` is set where an episode was truncated and not terminated (SB3 bootstraps
the value there).
"""
from __future__ import annotations

from typing import Any, Sequence

import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv
from stable_baselines3.common.vec_env.base_vec_env import VecEnv

__all__ = ["SB3VecEnv"]


def _unbatch(info: dict[str, Any], i: int) -> dict[str, Any]:
    """Env ``i``'s entries of a gymnasium vector info dict (nested dicts included)."""
    out = {}
    for key, value in info.items():
        if key.startswith("_") or not info.get(f"_{key}", np.zeros(i + 1, bool))[i]:
            continue
        out[key] = _unbatch(value, i) if isinstance(value, dict) else value[i]
    return out


class SB3VecEnv(VecEnv):
    """An SB3 ``VecEnv`` stepping a gymnasium ``VectorEnv`` in ``SAME_STEP`` autoreset mode."""

    def __init__(self, venv: VectorEnv) -> None:
        if venv.metadata.get("autoreset_mode") != AutoresetMode.SAME_STEP:
            raise ValueError("SB3VecEnv: the vector env must reset finished envs in the same step "
                             "(autoreset_mode=AutoresetMode.SAME_STEP), got "
                             f"{venv.metadata.get('autoreset_mode')!r}")
        self.venv = venv
        super().__init__(venv.num_envs, venv.single_observation_space, venv.single_action_space)
        self._actions: np.ndarray | None = None

    def reset(self):
        seeds = [None if s is None else int(s) for s in self._seeds]
        seed = None if all(s is None for s in seeds) else seeds
        if seed is not None and any(s is None for s in seed):
            raise ValueError("SB3VecEnv.reset: seed every env or none")
        obs, info = self.venv.reset(seed=seed)
        self.reset_infos = [_unbatch(info, i) for i in range(self.num_envs)]
        self._reset_seeds()
        self._reset_options()
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions)

    def step_wait(self):
        if self._actions is None:
            raise RuntimeError("SB3VecEnv.step_wait called without step_async")
        obs, rewards, terminated, truncated, info = self.venv.step(self._actions)
        self._actions = None
        dones = terminated | truncated
        infos = []
        for i in range(self.num_envs):
            d = _unbatch(info, i)
            if dones[i]:
                d["terminal_observation"] = d.pop("final_obs")
                d.update(d.pop("final_info", {}))
                d["TimeLimit.truncated"] = bool(truncated[i] and not terminated[i])
            infos.append(d)
        return obs, rewards.astype(np.float32), dones, infos

    def close(self) -> None:
        self.venv.close()

    # the env-level access SB3's helpers use (the vector env keeps its envs in ``.envs``)
    def _envs(self, indices) -> list:
        return [self.venv.envs[i] for i in self._get_indices(indices)]

    def get_attr(self, attr_name: str, indices=None) -> list[Any]:
        return [getattr(env, attr_name) for env in self._envs(indices)]

    def set_attr(self, attr_name: str, value: Any, indices=None) -> None:
        for env in self._envs(indices):
            setattr(env, attr_name, value)

    def env_method(self, method_name: str, *method_args, indices=None, **method_kwargs) -> list[Any]:
        return [getattr(env, method_name)(*method_args, **method_kwargs) for env in self._envs(indices)]

    def env_is_wrapped(self, wrapper_class: type, indices=None) -> Sequence[bool]:
        return [False for _ in self._envs(indices)]

"""OffRoadVectorEnv: N OffRoad envs in one process whose learned maps share one network pass a step.

    envs = gymnasium.make_vec("OffRoad-v0", num_envs=8)            # this class (vector_entry_point)
    envs = OffRoadVectorEnv(8, preset="learned-fast", batch_maps=True)

Each env keeps its own world, sensors, EKF, raster and online adaptation (its own adapted head);
what they share is the part of the METAVerse network a head-only adaptation never changes: at each
step the N sweeps are pillarised together and the pillar net, the U-Net and the
non-traversability branch run once on the batch, then each env's head on its own frame
(:func:`traversability.online.predict_shared`). Envs whose map is not learned (or whose
adaptation reaches past the head) step as they would alone.

It is a :class:`gymnasium.vector.VectorEnv` with the semantics of gymnasium's
``SyncVectorEnv`` (``autoreset_mode`` ``NEXT_STEP`` by default, or ``SAME_STEP``, whose
``info["final_obs"]`` SB3 needs: :mod:`offroad_env.sb3_vec`), seeded alike (``reset(seed=s)``
seeds env ``i`` with ``s + i``), and with the registered id's time limit. Step for step it gives
what N single envs give, the maps to float rounding (a convolution over a batch may sum in
another order; tested).

Threads: everything runs in the calling process, so the N envs' simulation is serial; torch's
intra-op threads serve the batched pass (``torch_threads``, default: torch's own). Whether one
process with a batched network beats N env processes depends on how much of a step the network
is: docs/PERFORMANCE.md ("Vector envs") has the figures.
"""
from __future__ import annotations

from typing import Any, Sequence

import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space, concatenate, create_empty_array

from .config import EnvConfig, env_preset
from .env import OffRoadEnv

__all__ = ["OffRoadVectorEnv"]


class OffRoadVectorEnv(VectorEnv):
    """``num_envs`` :class:`~offroad_env.env.OffRoadEnv` of one config, stepped together; see the
    module docstring. ``batch_maps=False`` steps each env's map alone (the baseline of the
    benchmark)."""

    def __init__(self, num_envs: int, config: EnvConfig | None = None, preset: str = "default",
                 max_episode_steps: int | None = None, autoreset_mode: str | AutoresetMode = AutoresetMode.NEXT_STEP,
                 batch_maps: bool = True, torch_threads: int | None = None, render_mode: str | None = None,
                 **overrides: Any) -> None:
        if not (isinstance(num_envs, int) and num_envs >= 1):
            raise ValueError(f"OffRoadVectorEnv: num_envs must be an int >= 1, got {num_envs!r}")
        mode = AutoresetMode(autoreset_mode)
        if mode == AutoresetMode.DISABLED:
            raise ValueError("OffRoadVectorEnv: autoreset_mode must be NEXT_STEP or SAME_STEP")
        if max_episode_steps is not None and not (isinstance(max_episode_steps, int) and max_episode_steps >= 1):
            raise ValueError(f"OffRoadVectorEnv: max_episode_steps must be None or an int >= 1, got {max_episode_steps!r}")
        if torch_threads is not None:
            import torch

            torch.set_num_threads(int(torch_threads))
        cfg = config if config is not None else env_preset(preset)
        self.envs = [OffRoadEnv(config=cfg, render_mode=render_mode, **overrides) for _ in range(num_envs)]
        first = self.envs[0]
        self.num_envs = num_envs
        self.config = first.config
        self.max_episode_steps = max_episode_steps
        self.render_mode = render_mode
        self.metadata = {**first.metadata, "autoreset_mode": mode}
        self.single_observation_space = first.observation_space
        self.single_action_space = first.action_space
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.action_space = batch_space(self.single_action_space, num_envs)
        self._obs = create_empty_array(self.single_observation_space, n=num_envs, fn=np.zeros)
        self._autoreset = np.zeros(num_envs, dtype=np.bool_)
        self._elapsed = np.zeros(num_envs, dtype=np.int64)
        self.batch_maps = bool(batch_maps) and self._maps_share_a_pass()

    def _maps_share_a_pass(self) -> bool:
        """Whether every env's map is the learned one and the adapters share all but the head."""
        from .costmaps.metaverse import MetaverseProvider

        providers = [e.provider for e in self.envs]
        if len(providers) < 2 or not all(isinstance(p, MetaverseProvider) for p in providers):
            return False
        from traversability.online import shares_dense

        return shares_dense([p.adapter for p in providers])

    # --------------------------------------------------------------------------- reset
    def reset(self, *, seed: int | Sequence[int | None] | None = None, options: dict[str, Any] | None = None):
        """Reset every env (``seed``: an int seeds env ``i`` with ``seed + i``; a list one each).
        ``options`` go to every env (with ``"reset_mask"``: only the envs it selects)."""
        seeds = self._seeds(seed)
        options = dict(options or {})
        mask = np.asarray(options.pop("reset_mask", np.ones(self.num_envs, bool)), dtype=np.bool_)
        if mask.shape != (self.num_envs,):
            raise ValueError(f"reset options: reset_mask must have shape ({self.num_envs},), got {mask.shape}")
        infos: dict[str, Any] = {}
        obs_list = []
        for i, env in enumerate(self.envs):
            if mask[i]:
                obs, info = env.reset(seed=seeds[i], options=options or None)
                self._elapsed[i] = 0
                self._autoreset[i] = False
                infos = self._add_info(infos, info, i)
            else:
                obs = self._single_obs(i)
            obs_list.append(obs)
        self._obs = concatenate(self.single_observation_space, obs_list, self._obs)
        return _copy(self._obs), infos

    def _seeds(self, seed) -> list[int | None]:
        if seed is None:
            return [None] * self.num_envs
        if isinstance(seed, (int, np.integer)):
            return [int(seed) + i for i in range(self.num_envs)]
        seeds = list(seed)
        if len(seeds) != self.num_envs:
            raise ValueError(f"reset: {len(seeds)} seeds for {self.num_envs} envs")
        return seeds

    def _single_obs(self, i: int) -> dict[str, np.ndarray]:
        return {k: v[i] for k, v in self._obs.items()}

    # ---------------------------------------------------------------------------- step
    def step(self, actions: Any):
        actions = np.asarray(actions, dtype=np.float32)
        if actions.shape != (self.num_envs,) + self.single_action_space.shape:
            raise ValueError(f"actions must have shape {(self.num_envs,) + self.single_action_space.shape}, "
                             f"got {actions.shape}")
        n = self.num_envs
        rewards = np.zeros(n, np.float64)
        terminated = np.zeros(n, np.bool_)
        truncated = np.zeros(n, np.bool_)
        infos: dict[str, Any] = {}
        results: list[Any] = [None] * n
        # first halves: each env simulates its period and sweeps (NEXT_STEP: a finished env resets)
        phases, pendings = {}, {}
        for i, env in enumerate(self.envs):
            if self._autoreset[i]:
                obs, info = env.reset()
                self._elapsed[i] = 0
                results[i] = (obs, 0.0, False, False, info)
                continue
            gen = env.step_phases(actions[i])
            phases[i], pendings[i] = gen, next(gen)
        # the learned maps' network: one batched pass over the envs that swept this step
        preds = self._predict({i: p for i, p in pendings.items() if p.done is None})
        for i, gen in phases.items():
            cmap = self.envs[i].provider.finish_update(pendings[i], preds.get(i))
            try:
                gen.send(cmap)
            except StopIteration as done:
                results[i] = done.value
        obs_list = []
        for i, (obs, r, term, trunc, info) in enumerate(results):
            if i in phases:
                self._elapsed[i] += 1
                if self.max_episode_steps is not None and self._elapsed[i] >= self.max_episode_steps:
                    trunc = True  # gymnasium's TimeLimit: set whether or not the episode also terminated
            if self.metadata["autoreset_mode"] == AutoresetMode.SAME_STEP and (term or trunc):
                final_obs, final_info = obs, info
                obs, info = self.envs[i].reset()
                self._elapsed[i] = 0
                info = {**info, "final_obs": final_obs, "final_info": final_info}
            rewards[i], terminated[i], truncated[i] = r, term, trunc
            obs_list.append(obs)
            infos = self._add_info(infos, info, i)
        if self.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP:
            self._autoreset = terminated | truncated
        self._obs = concatenate(self.single_observation_space, obs_list, self._obs)
        return _copy(self._obs), rewards, terminated, truncated, infos

    def _predict(self, pendings: dict[int, Any]) -> dict[int, Any]:
        """Network outputs by env index for the pending learned-map requests (empty: none, or
        ``batch_maps`` off: each env's provider predicts in ``finish_update``)."""
        if not self.batch_maps or not pendings:
            return {}
        from .costmaps.metaverse import predict_requests

        idx = list(pendings)
        preds = predict_requests([pendings[i].request for i in idx], checked=True)
        return dict(zip(idx, preds))

    # ------------------------------------------------------------------------- others
    def render(self) -> tuple[Any, ...] | None:
        if self.render_mode is None:
            return None
        return tuple(env.render() for env in self.envs)

    def close_extras(self, **kwargs: Any) -> None:
        for env in self.envs:
            env.close()


def _copy(obs: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    return {k: v.copy() for k, v in obs.items()}


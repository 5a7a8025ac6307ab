"""The two ways an attempt runs its controller, behind one small interface.

``first(obs)`` gives the first action (the planner may take its time: nothing is applied yet);
``request(obs, action)`` starts planning the next action on the observation while ``action`` is
applied (only when ``overlaps``: the plan starts one period ahead, ``SMPPIController.act``'s
``committed_action``); ``next(obs, done)`` gives the action to apply after a step.

* :class:`InlinePlanner` -- the controller in this process: plans on the step's observation, or,
  with ``overlap``, in a thread while the simulator steps (one control period of latency, taken up
  as the real-time loop does), so that with the same seeds it drives the real-time loop's
  trajectory as long as no plan is late.
* :class:`ProcessPlanner` -- the real-time loop: the controller in its own process on the other
  core(s) (:class:`controllers.planner_process.PlannerProcess`), a deadline of one control period,
  a late plan replaced by the previous plan's next action.
"""
from __future__ import annotations

import os
import time
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import replace
from typing import Any, Callable, Mapping

import gymnasium as gym
import numpy as np

from controllers.planner_process import PlannerProcess, PlannerSpec, observation_layout
from controllers.smppi_controller import SMPPIController


class InlinePlanner:
    """The controller in this process; ``act_ms`` holds each ``act()``'s wall time [ms].
    ``on_plan(controller, obs, action)``, when given, is called after each ``act()`` (in the
    planning thread with ``overlap``), while the controller still holds that plan's
    ``optimizer.last_states`` / ``last_weights``, ``last_cost`` and ``last_start``."""

    def __init__(self, controller: SMPPIController, overlap: bool = False,
                 on_plan: Callable[[SMPPIController, Mapping[str, Any], np.ndarray], None] | None = None) -> None:
        self.controller = controller
        self.on_plan = on_plan
        self.overlaps = bool(overlap)
        self.act_ms: list[float] = []
        self._pool = ThreadPoolExecutor(1, thread_name_prefix="planner") if overlap else None
        self._planned: Future | None = None

    def _act(self, obs: Mapping[str, Any], committed: np.ndarray | None = None) -> np.ndarray:
        t0 = time.perf_counter()
        a = self.controller.act(obs, committed_action=committed)
        self.act_ms.append((time.perf_counter() - t0) * 1e3)
        if self.on_plan is not None:
            self.on_plan(self.controller, obs, a)
        return a

    def reset(self) -> None:
        self.controller.reset()

    def first(self, obs: Mapping[str, Any]) -> np.ndarray:
        return self._act(obs)

    def request(self, obs: Mapping[str, Any], committed: np.ndarray) -> None:
        """Plan, in the thread, the action for the period after ``committed`` (being applied)."""
        self._planned = self._pool.submit(self._act, obs, np.array(committed, np.float32))

    def next(self, obs: Mapping[str, Any], done: bool) -> np.ndarray | None:
        if self._planned is not None:
            planned, self._planned = self._planned, None
            return planned.result()
        return None if done else self._act(obs)  # no plan after the attempt's last step

    def recent_act_ms(self) -> list[float]:
        return self.act_ms[-50:]

    def act_ms_median(self) -> float:
        return float(np.median(self.act_ms))

    def fallbacks(self) -> int:
        return self.controller.fallback_count

    def stats(self) -> None:
        return None

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown()


class ProcessPlanner:
    """The controller in a spawned process pinned to ``cpus[1:]`` (this process to ``cpus[0]``
    while it runs, when there are two or more), with a deadline of one control period."""

    overlaps = True
    controller = None  # in the other process

    def __init__(self, spec: PlannerSpec, env: gym.Env, cpus: list[int]) -> None:
        self._cpus = list(cpus)
        if len(cpus) >= 2:
            spec = replace(spec, cpus=tuple(cpus[1:]))
            os.sched_setaffinity(0, cpus[:1])  # restored by close(), or here if the start fails
        try:
            self.remote = PlannerProcess(spec, observation_layout(env.observation_space),
                                         deadline_s=1.0 / env.unwrapped.config.control_rate)
        except BaseException:
            self._restore_affinity()
            raise

    def reset(self) -> None:
        self.remote.reset()

    def first(self, obs: Mapping[str, Any]) -> np.ndarray:
        self.remote.request(obs)  # nothing is being applied yet: the action for now
        return self.remote.collect(wait_s=30.0)  # the first plan may take its time (warm-up)

    def request(self, obs: Mapping[str, Any], committed: np.ndarray) -> None:
        self.remote.request(obs, committed_action=committed)

    def next(self, obs: Mapping[str, Any], done: bool) -> np.ndarray:
        return self.remote.collect()

    def recent_act_ms(self) -> list[float]:
        return [1e3 * c for c in self.remote.stats.compute_s[-50:]]

    def act_ms_median(self) -> float:
        return float(np.median([1e3 * c for c in self.remote.stats.compute_s]))

    def fallbacks(self) -> None:
        return None

    def stats(self) -> dict:
        st = self.remote.stats
        act_ms = [1e3 * c for c in st.compute_s]
        return {"requests": st.requests, "on_time": st.on_time, "late": st.late, "late_share": st.late_share,
                "restarts": st.restarts, "errors": st.errors[:5],
                "act_ms_p99": float(np.percentile(act_ms, 99)) if act_ms else None,
                "samples_median": float(np.median(st.samples)) if st.samples else None,
                "samples_min": int(min(st.samples)) if st.samples else None}

    def _restore_affinity(self) -> None:
        if len(self._cpus) >= 2:
            os.sched_setaffinity(0, self._cpus)

    def close(self) -> None:
        try:
            self.remote.close()
        finally:
            self._restore_affinity()

"""Shared timing helpers of the benchmark scripts: the times of repeated runs, their median."""

from __future__ import annotations

import statistics
import time
from typing import Callable, NamedTuple


def sample_seconds(fn: Callable[[], object], repeats: int = 7, warmup: int = 1) -> list[float]:
    """Wall time [s] of each of ``repeats`` runs of ``fn()`` after ``warmup`` runs."""
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return times


def median_seconds(fn: Callable[[], object], repeats: int = 7, warmup: int = 1) -> float:
    """Median wall time [s] of ``fn()`` over ``repeats`` runs after ``warmup`` runs."""
    return statistics.median(sample_seconds(fn, repeats, warmup))


class DriveTimes(NamedTuple):
    times: list[float]  # s, wall time of each timed env.step
    obs: object  # the last observation (to continue the drive from)
    info: dict  # the last step's info


def drive_step_seconds(env, action: Callable[[object], object], steps: int, warmup: int = 0,
                       obs: object = None, on_end: str = "reset") -> DriveTimes:
    """Wall time [s] of each ``env.step(action(obs))`` of a drive of ``steps`` steps, the first
    ``warmup`` left out. ``obs``: the observation to start from (default: ``env.reset()``'s). At a
    terminated or truncated step the drive resets the env (``on_end="reset"``, the reset untimed) or
    ends (``"stop"``)."""
    if on_end not in ("reset", "stop"):
        raise ValueError(f"on_end must be 'reset' or 'stop', got {on_end!r}")
    if obs is None:
        obs, _ = env.reset()
    times, info = [], {}
    for k in range(steps):
        t0 = time.perf_counter()
        obs, _, term, trunc, info = env.step(action(obs))
        if k >= warmup:
            times.append(time.perf_counter() - t0)
        if term or trunc:
            if on_end == "stop":
                break
            obs, _ = env.reset()
    return DriveTimes(times, obs, info)

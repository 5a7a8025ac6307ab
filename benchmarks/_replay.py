"""Shared helper of the replay benchmarks: one navigation trial driven in process with a recording
wrapper around the env."""

from __future__ import annotations

from typing import Callable, TypeVar

import gymnasium as gym

from experiments.attempt import AttemptSpec, run_attempt

W = TypeVar("W", bound=gym.Wrapper)


def replay_trial(provider: str, seed: int, recorder: Callable[[gym.Env], W], *, steps: int, samples: int = 5000,
                 provider_options: dict | None = None) -> tuple[dict, W]:
    """Drive the Table III trial of ``provider`` on evaluation world ``seed`` (evaluation preset, K =
    ``samples``, the shipped ensemble) with ``--overlap --planner inline``, which applies what the
    real-time loop applies when no plan is late, for at most ``steps`` steps; ``recorder(env)``
    wraps the env. Returns the attempt's summary and the recorder."""
    made: list[W] = []

    def wrap(env: gym.Env) -> gym.Env:
        made.append(recorder(env))
        return made[0]

    spec = AttemptSpec(preset="evaluation", provider=provider, provider_options=provider_options or {}, seed=seed,
                       samples=samples, overlap=True, planner="inline", max_steps=steps, progress_every=0)
    return run_attempt(spec, wrap=wrap), made[0]

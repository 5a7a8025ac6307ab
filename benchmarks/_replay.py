"""Shared helper of the replay benchmarks: one navigation trial driven in process with a recording
wrapper around the env."""

from __future__ import annotations

import argparse
import json
import math
from typing import Callable, TypeVar

import gymnasium as gym

from experiments.attempt import AttemptSpec, run_attempt
from offroad_env.sim.track import wrap_angle  # noqa: F401  the replays' angle wrap, re-exported

W = TypeVar("W", bound=gym.Wrapper)


def replay_trial(provider: str, seed: int, recorder: Callable[[gym.Env], W], *, steps: int, samples: int = 5000,
                 provider_options: dict | None = None, preset: str = "evaluation",
                 controller_seed: int | None = None, cost_options: dict | None = None,
                 on_plan: Callable | None = None, vehicle_options: dict | None = None) -> tuple[dict, W]:
    """Drive the Table III trial of ``provider`` on evaluation world ``seed`` (``preset``: the
    evaluation preset, or another env preset's world ``seed``; K = ``samples``, the shipped ensemble) with ``--overlap --planner inline``, which applies what the
    real-time loop applies when no plan is late, for at most ``steps`` steps, the SMPPI sampler
    seeded by ``controller_seed`` (None: ``seed``, as the navigation benchmark without
    ``--controller-seeds``), ``cost_options`` over its running cost's fields; ``recorder(env)``
    wraps the env; ``on_plan(controller, obs, action)`` is called after each plan;
    ``vehicle_options``: VehicleConfig fields over the preset's. Returns the attempt's summary and the recorder."""
    made: list[W] = []

    def wrap(env: gym.Env) -> gym.Env:
        made.append(recorder(env))
        return made[0]

    spec = AttemptSpec(preset=preset, provider=provider, provider_options=provider_options or {}, seed=seed,
                       controller_seed=controller_seed, cost_options=cost_options or {}, samples=samples,
                       vehicle_options=vehicle_options or {},
                       overlap=True, planner="inline", max_steps=steps, progress_every=0)
    return run_attempt(spec, wrap=wrap, on_plan=on_plan), made[0]


def add_replay_arguments(ap: argparse.ArgumentParser, provider: str | None = None, seed: int | None = None,
                         steps: int = 400) -> None:
    """The replay benchmarks' common options: ``--steps``, ``--samples``, ``--provider-options``,
    ``--preset`` and, where defaults are given, the single ``--provider`` and ``--seed``."""
    if provider is not None:
        ap.add_argument("--provider", default=provider)
    if seed is not None:
        ap.add_argument("--seed", type=int, default=seed)
    ap.add_argument("--controller-seed", type=int, default=None,
                    help="SMPPI sampler seed (default: --seed; the navigation benchmark's --controller-seeds)")
    ap.add_argument("--steps", type=int, default=steps)
    ap.add_argument("--samples", type=int, default=5000)
    ap.add_argument("--provider-options", type=json.loads, default={}, help="the provider's keyword arguments, JSON")
    ap.add_argument("--cost-options", type=json.loads, default={},
                    help="CostConfig fields of the controller's running cost, JSON (e.g. '{\"alpha_speed\": 2.0}')")
    ap.add_argument("--vehicle-options", type=json.loads, default={},
                    help="VehicleConfig fields over the preset's, JSON (e.g. '{\"traction_control\": false}')")
    ap.add_argument("--preset", default="evaluation", help="env preset of the worlds (default: the evaluation scene)")


def replay_options(a: argparse.Namespace) -> dict:
    """The keyword arguments of :func:`replay_trial` that :func:`add_replay_arguments` parsed
    into ``a`` (all of them, so that no script accepts an option and drops it)."""
    return dict(steps=a.steps, samples=a.samples, controller_seed=a.controller_seed, cost_options=a.cost_options,
                provider_options=a.provider_options, preset=a.preset, vehicle_options=a.vehicle_options)


def in_vehicle_frame(pose, x: float, y: float) -> tuple[float, float]:
    """World point (x, y) [m] in the frame of ``pose`` (x, y, yaw): forward, left [m]."""
    c, s = math.cos(pose[2]), math.sin(pose[2])
    dx, dy = x - pose[0], y - pose[1]
    return c * dx + s * dy, -s * dx + c * dy

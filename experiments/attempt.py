"""One lap attempt from Python: the env, the SMPPI controller built from it, the driving loop.

    from experiments import AttemptSpec, run_attempt
    summary = run_attempt(AttemptSpec(preset="tiny", provider="slope", samples=500, max_steps=100))

:func:`make_env` builds the env an attempt drives (the preset's map at 64 m x 64 m, 0.5 m cells,
so that SMPPI's 4 s horizon at 30 km/h stays on the map); :func:`controller_spec` builds the
controller from the env's cost-map contract (resolution, scales, how obstacles are marked, the
per-speed layers), never from hand copies; :func:`run_attempt` drives one attempt (inline, or the
real-time loop with the planner in its own process) until the env ends it (lap, off course,
rollover, collision, the env's stall rule) and returns the summary: a JSON-ready dict
(``success``, ``progress_m``, ``ended_by``, ``motion`` (the six statistics of Table III),
``trace_sha256`` (every applied action and every cost map seen: equal for equal behaviour), timings
and the settings). With ``out`` it also writes the attempt's files (:mod:`experiments.attempt_outputs`).
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
import sys
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Callable

import gymnasium as gym
import numpy as np
import torch

import offroad_env  # noqa: F401  registers the ids
import controllers.dynamics
from controllers import planner_process
from controllers.costs import CostConfig
from controllers.dynamics.bicycle import BicycleConfig
from controllers.planner_process import PlannerSpec
from controllers.sample_budget import SampleBudgetConfig
from controllers.smppi import SMPPIConfig
from controllers.smppi_controller import ControllerConfig
from offroad_env.costmaps import CostMapSpec
from offroad_env.sim.config import SimConfig, VehicleConfig

from .planners import InlinePlanner, ProcessPlanner
from .recording import AttemptRecorder

ENSEMBLE_WEIGHTS = Path(controllers.dynamics.__file__).parent / "weights" / "ensemble.pt"  # the shipped ensemble
PLANNERS = ("inline", "process")
DYNAMICS = ("ensemble", "bicycle")


def sample_budget_config(ms: float | None, planner: str, samples: int,
                         name: str = "AttemptSpec.sample_budget_ms") -> SampleBudgetConfig | None:
    """The planner's :class:`SampleBudgetConfig` for an act() budget of ``ms`` [ms] with K at most
    ``samples`` (None: K fixed); a ValueError naming the field ``name`` where it cannot apply (no
    deadline without the process planner, or a budget the config refuses)."""
    if ms is None:
        return None
    if planner != "process":
        raise ValueError(f"{name} needs planner='process' (the loop with a deadline)")
    try:
        return SampleBudgetConfig(budget_s=ms / 1e3, min_samples=min(500, samples), quantum=min(100, samples))
    except ValueError as e:
        raise ValueError(f"{name}: {e}") from None


# The running cost (eq. 4) of every attempt, over CostConfig's defaults (the paper's): the map's
# edge is not lethal (off_map_is_track), an unseen cell costs nothing (unknown_cost [0, 1]), Track
# ramps over the last 0.5 m inside the course edge (track_edge_ramp [m]), and the Speed term
# weighs 2 instead of eq. 4's alpha3 = 1 (alpha1 > alpha2 > alpha3 still holds): at alpha3 = 1 a
# stopped car pays at most 1 a step against up to alpha2 = 10 for a sample over costly ground, so
# waiting before an obstacle can be the cheapest plan. Chosen on OffRoad-v0's worlds 0-9 (20
# real-time attempts: learned map 16 laps against 14, oracle map 18 against 16; docs/RESULTS.md);
# ``AttemptSpec(cost_options={"alpha_speed": 1.0})`` restores the paper's weights. A rollout step
# over 5 m/s^2 of lateral acceleration (lateral_accel_limit [m/s^2], about half a g: the grip of
# the slipperiest regions is near 4, of the best near 9) costs what a Track step does: at 9-10
# m/s and 0.8-0.9 g the car turned 30-50 % more than the ensemble predicted for the same actions
# and ran into trees on the bend's inside (docs/CONTROLLER.md, "Bends at the grip limit");
# ``{"lateral_accel_limit": float("inf")}`` removes it.
HARNESS_COST: dict = {"off_map_is_track": False, "unknown_cost": 0.0, "track_edge_ramp": 0.5, "alpha_speed": 2.0,
                      "lateral_accel_limit": 5.0}


@dataclass(frozen=True)
class AttemptSpec:
    """Everything one attempt depends on (one spec, one behaviour: see ``trace_sha256``)."""

    env_id: str = "OffRoad-v0"
    preset: str | None = None  # env preset instead of the id's (e.g. "tiny", "evaluation")
    provider: str | None = None  # cost-map provider; None: the preset's
    provider_options: dict = field(default_factory=dict)  # the provider's keyword arguments
    map_speeds: tuple[float, ...] = ()  # m/s; per-speed maps, read by SMPPI's Stable term at each sample's speed
    cost_options: dict = field(default_factory=dict)  # CostConfig fields over the attempt's own (e.g. {"alpha_speed": 5.0})
    vehicle_options: dict = field(default_factory=dict)  # VehicleConfig fields over the preset's (e.g. {"traction_control": False})
    lidar_rate: float | None = None  # Hz, the control rate divided by a whole number; None: the preset's
    max_steps: int = 1200  # control steps (10 Hz: 120 s)
    stall_seconds: float = 30.0  # s with < 1 m of course progress that end the attempt ("stalled", the env's rule)
    seed: int = 0  # world and episode seed (env.reset)
    controller_seed: int | None = None  # SMPPI sampler seed; None: ``seed``
    dynamics: str = "ensemble"  # "ensemble" (the shipped probabilistic ensemble) or "bicycle" (kinematic)
    samples: int = 5000  # SMPPI sampled trajectories K
    planner: str = "inline"  # "inline" or "process" (own process, a deadline of one period; implies overlap)
    overlap: bool = False  # plan a_{k+1} on o_k while the simulator applies a_k (one period of latency)
    threads: int = 1  # torch threads of the controller
    device: str = "cpu"  # torch device of the controller and its dynamics
    # process planner: K fitted to this act() time [ms] (controllers.sample_budget), ``samples`` its
    # ceiling; None: ``samples`` on every call however long it takes
    sample_budget_ms: float | None = None
    video: bool = False  # render frames for lap.mp4 (needs ``out``)
    progress_every: int = 50  # steps between progress lines on stderr; 0: silent

    def __post_init__(self) -> None:
        if self.planner not in PLANNERS:
            raise ValueError(f"AttemptSpec.planner must be one of {PLANNERS}, got {self.planner!r}")
        if self.dynamics not in DYNAMICS:
            raise ValueError(f"AttemptSpec.dynamics must be one of {DYNAMICS}, got {self.dynamics!r}")
        unknown = sorted(set(self.cost_options) - {f.name for f in dataclasses.fields(CostConfig)})
        if unknown:
            raise ValueError(f"AttemptSpec.cost_options: not CostConfig fields: {unknown}")
        unknown = sorted(set(self.vehicle_options) - {f.name for f in dataclasses.fields(VehicleConfig)})
        if unknown:
            raise ValueError(f"AttemptSpec.vehicle_options: not VehicleConfig fields: {unknown}")
        for name in ("max_steps", "samples", "threads"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"AttemptSpec.{name} must be >= 1, got {getattr(self, name)}")
        self.sample_budget  # noqa: B018  a ValueError naming the field if the budget cannot apply
        if not (math.isfinite(self.stall_seconds) and self.stall_seconds >= 0):
            raise ValueError(f"AttemptSpec.stall_seconds must be finite and >= 0, got {self.stall_seconds}")
        object.__setattr__(self, "provider_options", dict(self.provider_options or {}))
        object.__setattr__(self, "vehicle_options", dict(self.vehicle_options or {}))
        object.__setattr__(self, "map_speeds", tuple(float(v) for v in self.map_speeds))

    @property
    def sample_budget(self) -> SampleBudgetConfig | None:
        """The planner's :class:`SampleBudgetConfig` for ``sample_budget_ms`` (None: fixed K)."""
        return sample_budget_config(self.sample_budget_ms, self.planner, self.samples)

    @property
    def sampler_seed(self) -> int:
        return self.seed if self.controller_seed is None else int(self.controller_seed)

    @property
    def provider_name(self) -> str:
        """The provider the env will use (the spec's, else the preset's)."""
        return self.provider or offroad_env.env_preset(self.preset_name).provider

    @property
    def preset_name(self) -> str:
        return self.preset or offroad_env.ENV_IDS.get(self.env_id, "default")


def attempt_sim_config(spec: AttemptSpec) -> SimConfig:
    """The simulator configuration ``spec`` drives: its preset's, with the spec's LiDAR rate and
    vehicle options."""
    sim = offroad_env.env_preset(spec.preset_name).sim
    if spec.lidar_rate is not None:  # Hz, the control rate divided by a whole number
        sim = replace(sim, lidar=replace(sim.lidar, rate=spec.lidar_rate))
    if spec.vehicle_options:
        sim = replace(sim, vehicle=replace(sim.vehicle, **spec.vehicle_options))
    return sim


def sim_config_digest(sim: SimConfig) -> str:
    """sha256 of a simulator configuration's fields (vehicle, physics, sensors, world), so that a
    saved trial is not taken for one of a simulator whose defaults changed since (e.g. a vehicle
    that gained traction control)."""
    text = json.dumps(dataclasses.asdict(sim), sort_keys=True, default=repr)
    return hashlib.sha256(text.encode()).hexdigest()


def make_env(spec: AttemptSpec, provider_options: dict | None = None) -> gym.Env:
    """The env ``spec`` drives: its preset with the 64 m cost map (128 x 128 at 0.5 m), its step
    limit, stall rule, provider (``provider_options`` in place of the spec's, e.g. with a worker
    placement), per-speed maps, LiDAR rate and vehicle options."""
    # the step limit is the config's (the env ends the attempt and says so in info["ended_by"]);
    # Gymnasium's TimeLimit gets the same number
    overrides: dict[str, Any] = {"cost_map": CostMapSpec(size=128, resolution=0.5), "max_episode_steps": spec.max_steps,
                                 "map_speeds": spec.map_speeds, "stall_seconds": spec.stall_seconds}
    if spec.provider:
        overrides["provider"] = spec.provider
    options = spec.provider_options if provider_options is None else provider_options
    if options:
        overrides["provider_options"] = dict(options)
    config = offroad_env.env_preset(spec.preset_name)
    sim = attempt_sim_config(spec)
    if sim != config.sim:
        overrides["sim"] = sim
    config = config.with_overrides(**overrides)
    return gym.make(spec.env_id, config=config, render_mode="rgb_array" if spec.video else None,
                    max_episode_steps=config.max_episode_steps)


def controller_spec(env: gym.Env, spec: AttemptSpec) -> PlannerSpec:
    """The SMPPI controller ``spec`` drives ``env`` with, as a picklable spec (the planner process
    builds it from this; :func:`controllers.planner_process.build_controller` builds it here). The
    cost reads the env's cost-map contract; the bicycle gets the vehicle in force."""
    cfg = env.unwrapped.config
    veh = env.unwrapped.sim_config.vehicle  # the vehicle in force (reset options included)
    bicycle = BicycleConfig(wheelbase=veh.wheelbase, delta_max=veh.max_steer, v_max=veh.max_speed,
                            dt=1.0 / cfg.control_rate)
    dynamics = spec.dynamics
    if dynamics == "ensemble" and not ENSEMBLE_WEIGHTS.exists():
        print(f"no ensemble weights at {ENSEMBLE_WEIGHTS}: using the kinematic bicycle", file=sys.stderr)
        dynamics = "bicycle"
    cost = CostConfig.for_map(env.unwrapped.cost_map_contract, **HARNESS_COST, default_target_speed=cfg.target_speed)
    if spec.cost_options:
        opts = {k: tuple(v) if isinstance(v, list) else v for k, v in spec.cost_options.items()}
        cost = dataclasses.replace(cost, **opts)
    smppi = SMPPIConfig(num_samples=spec.samples) if spec.samples != SMPPIConfig().num_samples else SMPPIConfig()
    return PlannerSpec(ControllerConfig(smppi=smppi, cost=cost),
                       dynamics=str(ENSEMBLE_WEIGHTS) if dynamics == "ensemble" else "bicycle",
                       bicycle=bicycle, seed=spec.sampler_seed, threads=spec.threads, device=spec.device,
                       sample_budget=spec.sample_budget)


def controller_for(env: gym.Env, spec: AttemptSpec):
    """The SMPPI controller of :func:`controller_spec`, built in this process."""
    return planner_process.build_controller(controller_spec(env, spec))


def _cores() -> list[int]:
    return sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else []


def _placed_options(spec: AttemptSpec, cpus: list[int]) -> dict:
    """The provider options of the real-time loop: the adaptation worker beside the planner (niced:
    the planner comes first on that core), so that the env's main thread keeps its core."""
    opts = dict(spec.provider_options)
    if spec.planner == "process" and len(cpus) >= 2 and spec.provider_name == "metaverse":
        opts["online"] = {"worker_cpus": cpus[1:], "worker_nice": 10, **dict(opts.get("online") or {})}
    return opts


def run_attempt(spec: AttemptSpec, out: str | os.PathLike | None = None,
                wrap: Callable[[gym.Env], gym.Env] | None = None, on_plan: Callable | None = None) -> dict:
    """Drive one attempt; return its summary (see the module docstring) and, with ``out``, write
    ``summary.json``, ``trail.npz``, ``trajectory.png`` (and ``lap.mp4`` with ``spec.video``) there.
    ``wrap``: applied to the env before the drive (e.g. a ``gymnasium.Wrapper`` that records what
    the map held at each step); it must not change what the env returns, or the trial is another.
    ``on_plan``: :class:`InlinePlanner`'s hook after each plan (inline planners only)."""
    if on_plan is not None and spec.planner == "process":
        raise ValueError("run_attempt: on_plan needs an inline planner (AttemptSpec.planner='inline')")
    torch.set_num_threads(spec.threads)
    cpus = _cores()
    env = make_env(spec, _placed_options(spec, cpus))
    if wrap is not None:
        env = wrap(env)
    try:
        planner_spec = controller_spec(env, spec)
        if spec.planner == "process":  # the planner on the other core(s), the env on this one
            planner = ProcessPlanner(planner_spec, env, cpus)
        else:
            planner = InlinePlanner(planner_process.build_controller(planner_spec), overlap=spec.overlap,
                                    on_plan=on_plan)
        try:
            summary, recorder = _drive(env, spec, planner)
        finally:
            planner.close()
        if out is not None:
            from .attempt_outputs import write_attempt

            write_attempt(Path(out), env, recorder, summary)
        return summary
    finally:
        env.close()


def _drive(env: gym.Env, spec: AttemptSpec, planner: InlinePlanner | ProcessPlanner) -> tuple[dict, AttemptRecorder]:
    """The loop: a_{k+1} is planned on o_k while the simulator applies a_k when the planner
    overlaps (the plan starting one period ahead, where a_k takes the vehicle)."""
    obs, info = env.reset(seed=spec.seed)
    planner.reset()
    recorder = AttemptRecorder(env, planner, video=spec.video, progress_every=spec.progress_every)
    trace = hashlib.sha256()  # every applied action and every cost map the controller saw
    t_start = time.perf_counter()
    action = planner.first(obs)
    while True:
        if planner.overlaps:
            planner.request(obs, action)
        trace.update(np.asarray(action, np.float32).tobytes())
        obs, reward, terminated, truncated, info = env.step(action)
        trace.update(obs["cost_map"].tobytes())
        if "cost_map_speeds" in obs:
            trace.update(obs["cost_map_speeds"].tobytes())
        done = terminated or truncated
        action = planner.next(obs, done)
        recorder.add(obs, info)
        if done:
            break
    wall = time.perf_counter() - t_start
    return summarise(env, spec, info, recorder, planner, wall, trace.hexdigest()), recorder


def file_digests(paths: list[str] | tuple[str, ...]) -> dict[str, str]:
    """``{path: sha256 of its bytes}`` of the weight files an attempt read."""
    out = {}
    for p in paths:
        h = hashlib.sha256()
        with open(p, "rb") as f:
            for block in iter(lambda: f.read(1 << 20), b""):
                h.update(block)
        out[str(p)] = h.hexdigest()
    return out


def digests_hold(recorded: dict[str, str] | None, known: dict[str, str | None] | None = None) -> bool:
    """Whether every file of a summary's ``weights`` record still has the recorded digest (False
    for a summary without the record, or when a file is gone). ``known``: the digests already
    taken (path -> digest, None for a missing file), filled as files are read, for callers that
    check many summaries over the same few files."""
    if not isinstance(recorded, dict):
        return False
    known = {} if known is None else known
    for path, digest in recorded.items():
        if path not in known:
            try:
                known[path] = file_digests((path,))[path]
            except OSError:
                known[path] = None
        if known[path] != digest:
            return False
    return True


def attempt_weights(env: gym.Env, spec: AttemptSpec) -> dict[str, str]:
    """Digests of the cost map's and the dynamics' weight files this attempt used."""
    files = list(env.unwrapped.provider.weights_files)
    if spec.dynamics == "ensemble" and ENSEMBLE_WEIGHTS.exists():
        files.append(str(ENSEMBLE_WEIGHTS))
    return file_digests(tuple(files))


def summarise(env: gym.Env, spec: AttemptSpec, info: dict, recorder: AttemptRecorder,
              planner: InlinePlanner | ProcessPlanner, wall: float, trace: str) -> dict:
    """The attempt's JSON summary from the last step's ``info``."""
    cfg = env.unwrapped.config
    summary = {
        "success": bool(info.get("success", False)), "progress_m": info["progress"],
        "course_length_m": info["course_length"], "steps": recorder.steps, "wall_s": wall,
        "act_ms_median": planner.act_ms_median(), "fallbacks": planner.fallbacks(),
        "planner": spec.planner, "planner_stats": planner.stats(), "ended_by": info.get("ended_by", "time"),
        "motion": info["motion_episode"], "provider": cfg.provider, "dynamics": spec.dynamics,
        "provider_options": dict(spec.provider_options), "preset": spec.preset, "world_seed": env.unwrapped.world.seed,
        "samples": spec.samples, "seed": spec.seed, "controller_seed": spec.sampler_seed,
        "simulated_s": recorder.steps / cfg.control_rate, "overlap": bool(spec.overlap or spec.planner == "process"),
        "map_speeds": list(spec.map_speeds), "lidar_rate_hz": cfg.sim.lidar.rate, "trace_sha256": trace,
        "spec": {k: (list(v) if isinstance(v, tuple) else v) for k, v in dataclasses.asdict(spec).items()},
        "weights": attempt_weights(env, spec),
        "harness_cost": dict(HARNESS_COST),  # the running cost's fields under spec.cost_options
        "sim_config_sha256": sim_config_digest(cfg.sim),
    }
    map_info = info.get("cost_map_info")
    if map_info:
        a = map_info["adaptation"] or {}
        summary["map"] = {"online_mse": map_info["online_mse"], "scored_labels": map_info["scored_labels"],
                          **{k: a.get(k) for k in ("updates_applied", "updates_rejected", "updates_skipped",
                                                    "worker_errors", "worker_restarts") if a}}
    return summary

"""Drive OffRoad-v0 for a lap with SMPPI, print the paper-style row, save a plot and a video.

    python examples/smppi_offroad.py [--dynamics ensemble|bicycle] [--provider metaverse]
                                     [--samples 5000] [--seed 0] [--controller-seed N]
                                     [--out outputs/smppi]

The controller sees only the observation (cost map, estimated state, course path), the same
thing an RL policy gets. The cost map is the env's 64 m square (128 x 128 at 0.5 m) so that the
4 s horizon at 30 km/h stays on the map. Outputs: ``trajectory.png`` (the path coloured by
vertical acceleration, on the top-down terrain, crosses where adapted weights were swapped in),
``lap.mp4`` (the top-down view beside what the controller sees: the map's mean, its std with the
lethal cells in black, and the chosen plan in cyan), ``trail.npz`` (path, vertical acceleration,
weight swaps) and ``summary.json``.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import sys
import time
from dataclasses import replace
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch

import offroad_env  # noqa: F401  registers the ids
from controllers import planner_process
from controllers.costs import CostConfig
from controllers.dynamics.bicycle import BicycleConfig
from controllers.planner_process import PlannerProcess, PlannerSpec, observation_layout
from controllers.smppi import SMPPIConfig
from controllers.smppi_controller import ControllerConfig, SMPPIController
from offroad_env.costmaps import CostMapSpec, saturated_mean_is_obstacle
from offroad_env.metrics import format_header, format_row
from traversability.atomic import atomic_path, atomic_write_json

ENSEMBLE_WEIGHTS = Path(__file__).resolve().parents[1] / "controllers" / "dynamics" / "weights" / "ensemble.pt"


def controller_spec(env: gym.Env, dynamics: str, samples: int, seed: int, threads: int = 1,
                    device: str = "cpu") -> PlannerSpec:
    """The SMPPI controller this example drives ``env`` with, as a picklable spec (the planner
    process builds it from this; :func:`build_controller` builds it here)."""
    cfg = env.unwrapped.config
    veh = env.unwrapped.sim_config.vehicle  # the vehicle in force (reset options included)
    bicycle = BicycleConfig(wheelbase=veh.wheelbase, delta_max=veh.max_steer, v_max=veh.max_speed,
                            dt=1.0 / cfg.control_rate)
    if dynamics == "ensemble" and not ENSEMBLE_WEIGHTS.exists():
        print(f"no ensemble weights at {ENSEMBLE_WEIGHTS}: using the kinematic bicycle", file=sys.stderr)
        dynamics = "bicycle"
    # A saturated mean is lethal (obstacle_threshold = cost_scale) only where the provider says
    # it marks obstacles (the rule-based maps); the privileged maps mark them by std = std_scale.
    mean_is_lethal = saturated_mean_is_obstacle(env.unwrapped.provider)
    cost = CostConfig(map_resolution=cfg.cost_map.resolution, cost_scale=cfg.cost_map.cost_scale,
                      std_scale=cfg.cost_map.std_scale, off_map_is_track=False, unknown_cost=0.0, track_edge_ramp=0.5,
                      obstacle_threshold=cfg.cost_map.cost_scale * (1.0 if mean_is_lethal else 2.0),
                      default_target_speed=cfg.target_speed, map_speeds=cfg.map_speeds)
    smppi = SMPPIConfig(num_samples=samples) if samples != SMPPIConfig().num_samples else SMPPIConfig()
    return PlannerSpec(ControllerConfig(smppi=smppi, cost=cost),
                       dynamics=str(ENSEMBLE_WEIGHTS) if dynamics == "ensemble" else "bicycle",
                       bicycle=bicycle, seed=seed, threads=threads, device=device)


def build_controller(env: gym.Env, dynamics: str, samples: int, seed: int) -> SMPPIController:
    """The controller of :func:`controller_spec`, in this process."""
    return planner_process.build_controller(controller_spec(env, dynamics, samples, seed))


def make_env(env_id: str = "OffRoad-v0", provider: str | None = None, max_steps: int = 1200,
             preset: str | None = None, video: bool = False, provider_options: dict | None = None,
             map_speeds: tuple[float, ...] = (), lidar_rate: float | None = None) -> gym.Env:
    """The env this example drives: the id's preset (or ``preset``) with the 64 m cost map
    (128 x 128 at 0.5 m), ``max_steps`` and, if given, ``provider`` (default: the preset's) with
    ``provider_options`` (its keyword arguments), the per-speed maps at ``map_speeds`` [m/s] and
    the LiDAR's sweep rate ``lidar_rate`` [Hz]."""
    # fields are overridden on the config itself: gym.make would take max_episode_steps for its
    # own TimeLimit wrapper and never pass it to the env
    overrides: dict = {"cost_map": CostMapSpec(size=128, resolution=0.5), "max_episode_steps": max_steps,
                       "map_speeds": tuple(map_speeds)}
    if provider:
        overrides["provider"] = provider
    if provider_options:
        overrides["provider_options"] = dict(provider_options)
    config = offroad_env.env_preset(preset or offroad_env.ENV_IDS.get(env_id, "default"))
    if lidar_rate is not None:  # Hz, the control rate divided by a whole number
        overrides["sim"] = replace(config.sim, lidar=replace(config.sim.lidar, rate=lidar_rate))
    config = config.with_overrides(**overrides)
    return gym.make(env_id, config=config, render_mode="rgb_array" if video else None)


def chosen_plan(controller: SMPPIController | None) -> np.ndarray | None:
    """(T, 2) vehicle-frame positions [m] of the highest-weight rollout of the last ``act()``
    (None for a controller in another process)."""
    if controller is None:
        return None
    opt = controller.optimizer
    w, states = getattr(opt, "last_weights", None), getattr(opt, "last_states", None)
    if w is None or states is None:
        return None
    return states[:, int(torch.argmax(w)), :2].detach().cpu().numpy()


def video_frame(env: gym.Env, controller: SMPPIController | None) -> np.ndarray:
    """The top-down view beside what the controller sees (mean | std and lethal cells, its plan)."""
    from offroad_env.render import cost_map_panels

    top = env.render()
    p = top.shape[0] // 2
    panels = cost_map_panels(env.unwrapped.last_cost_map, env.unwrapped.config.cost_map, chosen_plan(controller),
                             pixels=p)
    column = np.concatenate([panels[:, :p], panels[:, p + 4:]], axis=0)  # mean above, std / lethal below
    return np.concatenate([top, column], axis=1)


def save_plot(env: gym.Env, trail: np.ndarray, accel: np.ndarray, path: Path,
              updates: np.ndarray | None = None) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from offroad_env.render import TopDownRenderer

    world = env.unwrapped.world
    renderer = TopDownRenderer(world, env.unwrapped.config.cost_map)
    half = world.config.terrain.size / 2
    fig, ax = plt.subplots(figsize=(7, 7))
    ax.imshow(renderer.background, extent=(-half, half, -half, half))
    sc = ax.scatter(trail[:, 0], trail[:, 1], c=np.abs(accel), s=4, cmap="inferno", vmin=0,
                    vmax=max(float(np.percentile(np.abs(accel), 99)), 1.0))
    fig.colorbar(sc, ax=ax, label="|vertical acceleration| [m/s²]", shrink=0.8)
    if updates is not None and len(updates):
        ax.scatter(trail[updates, 0], trail[updates, 1], marker="x", s=18, c="cyan", linewidths=0.8,
                   label=f"adapted weights swapped in ({len(updates)})")
        ax.legend(loc="lower left", fontsize=8)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title("SMPPI lap on OffRoad-v0")
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, bbox_inches="tight")
    plt.close(fig)


def save_trail(path: Path, trail: np.ndarray, accel: np.ndarray, updates: np.ndarray, **extra: np.ndarray) -> None:
    """The attempt's path ``xy`` (N, 2) [m, world frame], each step's max |vertical acceleration|
    ``vertical_acc`` [m/s^2], the steps at which adapted weights were swapped in (``updates``) and
    ``extra`` arrays (the example's: ``rates``, each step's max |roll|, |pitch| rate [rad/s];
    ``scored``, the learned map's scored labels [x, y, predicted, measured] and ``scored_region``,
    the terrain region of each), for the benchmarks' figures."""
    with atomic_path(path) as tmp:
        np.savez(tmp, xy=trail.astype(np.float32), vertical_acc=accel.astype(np.float32), updates=updates, **extra)


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", default="OffRoad-v0")
    parser.add_argument("--dynamics", choices=("ensemble", "bicycle"), default="ensemble")
    parser.add_argument("--provider", default=None, help="cost-map provider (default: the env's)")
    parser.add_argument("--provider-options", type=json.loads, default=None,
                        help='JSON keyword arguments of the provider, e.g. \'{"config": {"max_roughness": 0.25}}\'')
    parser.add_argument("--samples", type=int, default=5000, help="SMPPI sampled trajectories K")
    parser.add_argument("--seed", type=int, default=0, help="world and episode seed (env.reset)")
    parser.add_argument("--controller-seed", type=int, default=None,
                        help="seed of the controller's sampling generator (default: --seed)")
    parser.add_argument("--max-steps", type=int, default=1200)
    parser.add_argument("--preset", default=None, help="env preset instead of the id's (e.g. tiny)")
    parser.add_argument("--out", default="outputs/smppi")
    parser.add_argument("--no-video", action="store_true")
    parser.add_argument("--threads", type=int, default=1, help="torch threads (pybullet ray casts use the rest)")
    parser.add_argument("--overlap", action="store_true",
                        help="plan the next action on the current observation while the simulator steps "
                             "(one control period of latency, as on a vehicle whose planner runs beside its sensing)")
    parser.add_argument("--planner", choices=("inline", "process"), default="inline",
                        help="process: SMPPI in its own process (with --overlap implied) and a deadline of one "
                             "control period; a late plan applies the previous plan's next action")
    parser.add_argument("--map-speeds", type=lambda s: tuple(float(v) for v in s.split(",") if v), default=(),
                        help="comma-separated speeds [m/s]: the map is also predicted at these and SMPPI's Stable "
                             "term reads each sample at its own speed, e.g. 1,3,5,7,9 (default: one map)")
    parser.add_argument("--device", default="cpu", help="torch device of the controller and its dynamics (e.g. cuda)")
    parser.add_argument("--lidar-rate", type=float, default=None,
                        help="LiDAR sweeps per second (the 10 Hz control rate divided by a whole number; default: "
                             "the preset's 10 Hz); the map carries itself between sweeps")
    parser.add_argument("--stall-seconds", type=float, default=30.0,
                        help="end the attempt as failed ('stalled') after this long with < 1 m of progress")
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    user_options = args.provider_options  # recorded as given (the real-time loop adds its worker placement)
    cpus = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else []
    provider_name = args.provider or offroad_env.env_preset(
        args.preset or offroad_env.ENV_IDS.get(args.env, "default")).provider
    if args.planner == "process" and len(cpus) >= 2 and provider_name == "metaverse":
        # the adaptation worker beside the planner: the env's main thread keeps its core to itself
        opts = dict(args.provider_options or {})
        # (niced: the planner comes first on that core, the worker takes what it leaves)
        opts["online"] = {"worker_cpus": cpus[1:], "worker_nice": 10, **dict(opts.get("online") or {})}
        args.provider_options = opts
    env = make_env(args.env, args.provider, args.max_steps, args.preset, video=not args.no_video,
                   provider_options=args.provider_options, map_speeds=args.map_speeds, lidar_rate=args.lidar_rate)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    controller_seed = args.seed if args.controller_seed is None else args.controller_seed
    spec = controller_spec(env, args.dynamics, args.samples, controller_seed, threads=args.threads,
                           device=args.device)
    remote = None
    if args.planner == "process":  # the planner on the other core(s), the env on this one
        if len(cpus) >= 2:
            spec = replace(spec, cpus=tuple(cpus[1:]))
            os.sched_setaffinity(0, cpus[:1])
        remote = PlannerProcess(spec, observation_layout(env.observation_space),
                                deadline_s=1.0 / env.unwrapped.config.control_rate, latency_steps=1)
        args.overlap = True
        controller = None
    else:
        controller = planner_process.build_controller(spec)
    obs, info = env.reset(seed=args.seed)
    if remote is not None:
        remote.reset()
    else:
        controller.reset()
    frames, trail, accel, act_ms, progress_log, updates, rates = [], [], [], [], [], [], []
    version = 0
    stalled = False
    trace = hashlib.sha256()  # every applied action and every cost map the controller saw
    window = int(round(args.stall_seconds * env.unwrapped.config.control_rate))  # steps
    def timed_act(o):
        t0 = time.perf_counter()
        a = controller.act(o)
        act_ms.append((time.perf_counter() - t0) * 1e3)
        return a

    def recent_act_ms() -> list[float]:
        return [1e3 * c for c in remote.stats.compute_s[-50:]] if remote is not None else act_ms[-50:]

    pool = None
    if args.overlap and remote is None:
        from concurrent.futures import ThreadPoolExecutor

        pool = ThreadPoolExecutor(1, thread_name_prefix="planner")
    t_start = time.perf_counter()
    if remote is not None:  # the first plan may take its time (warm-up); afterwards one period
        remote.latency_steps = 0  # nothing is being applied yet: its first action, now
        remote.request(obs)
        action = remote.collect(wait_s=30.0)
        remote.latency_steps = 1
    else:
        action = timed_act(obs)
    while True:
        # a_{k+1} is planned on o_k while the simulator applies a_k (with --overlap)
        planned = None
        if args.overlap:  # the plan starts from the action the vehicle is about to apply
            ahead = dict(obs, state=obs["state"].copy())
            ahead["state"][6:8] = action
            if remote is not None:
                remote.request(ahead)
            else:
                planned = pool.submit(timed_act, ahead)
        trace.update(np.asarray(action, np.float32).tobytes())
        obs, reward, terminated, truncated, info = env.step(action)
        trace.update(obs["cost_map"].tobytes())
        if "cost_map_speeds" in obs:
            trace.update(obs["cost_map_speeds"].tobytes())
        progress_log.append(info["progress"])
        stalled = len(progress_log) > window and progress_log[-1] - progress_log[-1 - window] < 1.0
        done = terminated or truncated or stalled
        if remote is not None:
            action = remote.collect()
        elif planned is not None:
            action = planned.result()
        elif not done:  # no plan after the attempt's last step
            action = timed_act(obs)
        pose = info["true_pose"]
        step_acc = info["motion_step"]["vertical_acc_max"]
        trail.append(pose[:2])
        accel.append(step_acc if np.isfinite(step_acc) else 0.0)
        rr, pr = info["motion_step"]["roll_rate_max"], info["motion_step"]["pitch_rate_max"]
        rates.append([rr, pr] if np.isfinite(rr) and np.isfinite(pr) else [0.0, 0.0])
        adaptation = (info.get("cost_map_info") or {}).get("adaptation")
        if adaptation and adaptation["weights_version_in_use"] != version:
            version = adaptation["weights_version_in_use"]
            updates.append(len(trail) - 1)
        if not args.no_video and len(trail) % 2 == 0:
            frames.append(video_frame(env, controller))
        if len(trail) % 50 == 0:
            print(f"step {len(trail):4d}  progress {info['progress']:6.1f} / {info['course_length']:.0f} m  "
                  f"speed {obs['state'][0]:4.1f} m/s  act {np.median(recent_act_ms()):.0f} ms", file=sys.stderr)
        if done:
            break
    wall = time.perf_counter() - t_start
    if pool is not None:
        pool.shutdown()
    planner_stats = None
    if remote is not None:
        st = remote.stats
        act_ms = [1e3 * c for c in st.compute_s]
        planner_stats = {"requests": st.requests, "on_time": st.on_time, "late": st.late,
                         "late_share": st.late_share, "restarts": st.restarts, "errors": st.errors[:5],
                         "act_ms_p99": float(np.percentile(act_ms, 99)) if act_ms else None}
        remote.close()
        if len(cpus) >= 2:
            os.sched_setaffinity(0, cpus)
    stats = info["motion_episode"]
    print(format_header())
    print(format_row(stats, float(info.get("success", False)), name=f"SMPPI/{args.dynamics}"))
    summary = {
        "success": bool(info.get("success", False)), "progress_m": info["progress"],
        "course_length_m": info["course_length"], "steps": len(trail), "wall_s": wall,
        "act_ms_median": float(np.median(act_ms)),
        "fallbacks": controller.fallback_count if controller is not None else None,
        "planner": args.planner, "planner_stats": planner_stats,
        "ended_by": [k for k in ("lap_complete", "off_course", "rollover", "collision") if info.get(k)]
        or (["stalled"] if stalled else ["time"]),
        "motion": stats, "provider": env.unwrapped.config.provider, "dynamics": args.dynamics,
        "provider_options": user_options or {}, "preset": args.preset, "world_seed": env.unwrapped.world.seed,
        "samples": args.samples, "seed": args.seed, "controller_seed": controller_seed,
        "simulated_s": len(trail) / env.unwrapped.config.control_rate, "overlap": bool(args.overlap),
        "map_speeds": list(args.map_speeds), "lidar_rate_hz": env.unwrapped.config.sim.lidar.rate,
        "trace_sha256": trace.hexdigest(),
    }
    map_info = info.get("cost_map_info")
    if map_info:
        a = map_info["adaptation"] or {}
        summary["map"] = {"online_mse": map_info["online_mse"], "scored_labels": map_info["scored_labels"],
                          **{k: a.get(k) for k in ("updates_applied", "updates_rejected", "updates_skipped",
                                                    "worker_errors", "worker_restarts") if a}}
    save_plot(env, np.asarray(trail), np.asarray(accel), out / "trajectory.png", np.asarray(updates, int))
    scored = getattr(env.unwrapped.provider, "scored_labels_log", None)
    scored = scored() if scored is not None else np.zeros((0, 4), np.float32)
    plan = env.unwrapped.world.plan
    region = plan.region_raster[plan.raster_index(scored[:, 0], scored[:, 1])].astype(int)  # Region.index
    save_trail(out / "trail.npz", np.asarray(trail), np.asarray(accel), np.asarray(updates, int),
               rates=np.asarray(rates, np.float32).reshape(-1, 2), scored=scored, scored_region=region)
    if frames:
        import imageio.v2 as imageio

        imageio.mimsave(out / "lap.mp4", frames, fps=5)
    atomic_write_json(out / "summary.json", summary)
    print(f"success={summary['success']} progress={summary['progress_m']:.0f}/{summary['course_length_m']:.0f} m "
          f"wall={wall:.0f} s act={summary['act_ms_median']:.0f} ms -> {out}/", file=sys.stderr)
    env.close()
    return summary


if __name__ == "__main__":
    main()

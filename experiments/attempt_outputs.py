"""The files of one attempt: ``summary.json``, ``trail.npz``, ``trajectory.png`` and ``lap.mp4``.

``trail.npz`` holds the path ``xy`` (N, 2) [m, world frame], each step's max |vertical
acceleration| ``vertical_acc`` [m/s^2], the steps at which adapted weights were swapped in
(``updates``) with, per swap, ``update_delay_s`` (s from the newest label those weights used to
their publication) and ``update_window_s`` (their window M, s), each step's max |roll|, |pitch|
rate ``rates`` [rad/s], the terrain region under the car at each step ``step_region``, and, for the
learned map, its scored labels ``scored`` [x, y, predicted, measured] and ``scored_region`` (the
terrain region of each), for the benchmarks' figures. Every file is written atomically.
"""
from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import numpy as np

from traversability.atomic import atomic_path, atomic_write_json

from .recording import AttemptRecorder


def save_plot(env: gym.Env, trail: np.ndarray, accel: np.ndarray, path: Path,
              updates: np.ndarray | None = None) -> None:
    """The path coloured by |vertical acceleration| on the top-down terrain, crosses where adapted
    weights were swapped in."""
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
                    vmax=max(float(np.percentile(np.abs(accel), 99)), 1.0) if len(accel) else 1.0)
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


def scored_labels(env: gym.Env) -> tuple[np.ndarray, np.ndarray]:
    """The learned map's scored labels (M, 4) [x, y, predicted, measured] and the terrain region
    index of each (empty for the other maps)."""
    log = getattr(env.unwrapped.provider, "scored_labels_log", None)  # the learned map's only
    scored = log() if log is not None else np.zeros((0, 4), np.float32)
    plan = env.unwrapped.world.plan
    return scored, regions_at(plan, scored[:, :2])


def regions_at(plan, xy: np.ndarray) -> np.ndarray:
    """The terrain region index at world points ``xy`` (N, 2) [m] (the plan's region raster)."""
    xy = np.asarray(xy, dtype=float).reshape(-1, 2)
    return plan.region_raster[plan.raster_index(xy[:, 0], xy[:, 1])].astype(int)


def write_attempt(out: Path, env: gym.Env, recorder: AttemptRecorder, summary: dict) -> None:
    out.mkdir(parents=True, exist_ok=True)
    arrays = recorder.arrays()
    save_plot(env, arrays["xy"], arrays["vertical_acc"], out / "trajectory.png", arrays["updates"])
    scored, region = scored_labels(env)
    step_region = regions_at(env.unwrapped.world.plan, arrays["xy"])
    with atomic_path(out / "trail.npz") as tmp:
        np.savez(tmp, **arrays, scored=scored, scored_region=region, step_region=step_region)
    if recorder.frames:
        import imageio.v2 as imageio

        with atomic_path(out / "lap.mp4") as tmp:
            imageio.mimsave(tmp, recorder.frames, fps=5, format="FFMPEG")
    atomic_write_json(out / "summary.json", summary)

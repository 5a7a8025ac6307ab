"""Multi-environment driving dataset: drive the simulator and write episodes (Sec. III-A, IV-A).

``collect(out_dir, n_episodes, episode_seconds, seed, workers)`` (CLI ``python -m
offroad_env.collect`` / ``offroad-collect``) drives :class:`~offroad_env.collect.driver.CollectionDriver`
over worlds of the four terrain classes with vehicles drawn from a family, and writes one HDF5 episode
per world through :class:`~traversability.dataset.EpisodeWriter` (which computes the eq. 1 cost and
the wheel-patch labels when it closes). This module and ``driver.py`` are the only glue between
``offroad_env.sim`` (pybullet) and ``traversability``. Layout and measured throughput:
docs/DATASET.md, section "Collection".

Episode ``i`` of a collection with seed ``S``: ``SeedSequence([S, i])`` spawns the generators of the
episode plan (world seed, vehicle, class mix: offroad_env/collect/planning.py), the driver and the
sensor noise, so an episode can be regenerated alone. Files are ``ep{i:05d}.h5``; a rerun skips
complete files, so an interrupted collection resumes where it stopped (``collection.json`` pins
the settings a resume must share).
"""
from __future__ import annotations

import argparse
import concurrent.futures as cf
from concurrent.futures.process import BrokenProcessPool
import dataclasses
import fcntl
import json
import multiprocessing as mp
import os
import sys
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Sequence

import h5py
import numpy as np
from tqdm import tqdm

from offroad_env.sim.config import TERRAIN_CLASSES
from offroad_env.sim.terrain import feature_footprints
from offroad_env.sim.world import World

from traversability.dataset import FORMAT_NAME, EpisodeMeta, EpisodeWriter
from .driver import CollectionDriver, DriverConfig, normalised_action
from .planning import DEFAULT_SECONDS, CollectConfig, EpisodePlan, VehicleFamily, episode_classes, plan_episode
from traversability.labels import VehicleGeometry
from traversability.atomic import atomic_write_json

__all__ = ["DEFAULT_EPISODES", "DEFAULT_SECONDS", "LOG", "MANIFEST", "CollectConfig", "CollectReport", "EpisodePlan",
           "EpisodeResult", "VehicleFamily", "collect", "episode_classes", "episode_path", "is_complete", "main",
           "plan_episode", "run_episode"]

MANIFEST = "collection.json"
LOG = "collect_log.jsonl"
DEFAULT_EPISODES = 100  # sized in docs/DATASET.md "Collection": 2.5 h of frames, ~25-45 min on 2 cores


def episode_path(out_dir: str | os.PathLike, index: int) -> Path:
    return Path(out_dir) / f"ep{index:05d}.h5"


def is_complete(path: str | os.PathLike) -> bool:
    """True for an ``.h5`` this format flagged complete (cheap: attributes only)."""
    try:
        with h5py.File(path, "r") as f:
            return f.attrs.get("format") == FORMAT_NAME and bool(f.attrs.get("complete", False))
    except (OSError, KeyError, ValueError):
        return False


@dataclass
class EpisodeResult:
    index: int
    status: str  # "written" or "failed"
    reason: str  # "full" or why it ended early (driver.check), or the error
    sim_seconds: float = 0.0
    frames: int = 0
    wall_seconds: float = 0.0


def run_episode(out_dir: str | os.PathLike, cfg: CollectConfig, index: int, workers: int = 1,
                progress: Callable[[float], None] | None = None) -> EpisodeResult:
    """Drive and write episode ``index`` (``ep{index:05d}.h5``); ``progress(dt_sim)`` is called as
    simulated time passes. An episode the driver ends early (off course, collision, rollover, stuck)
    is written with what was driven; one that ends before its first frame is "failed"."""
    t_wall = time.perf_counter()
    plan = plan_episode(cfg, index, workers)
    drv_rng, sen_rng = np.random.default_rng(plan.driver_seed), np.random.default_rng(plan.sensor_seed)
    vc = plan.sim.vehicle
    every = int(round(1.0 / (cfg.frame_rate * cfg.control_dt)))
    n_lead, n_rec = int(round(cfg.lead_in / cfg.control_dt)), int(round(cfg.episode_seconds / cfg.control_dt))
    n_total = n_lead + n_rec + int(round(cfg.lead_out / cfg.control_dt))
    with World(plan.sim, plan.world_seed) as world:
        course_frac: dict[str, float] = {}
        for r in world.plan.regions:
            course_frac[r.terrain_class] = course_frac.get(r.terrain_class, 0.0) + (r.arc_end - r.arc_start)
        meta = EpisodeMeta(
            terrain_classes=TERRAIN_CLASSES, seed=plan.world_seed,
            scene=f"{cfg.preset}:mixed:collect_seed={cfg.seed}:episode={index}",
            class_mix={k: v / world.course.length for k, v in course_frac.items()},
            vehicle=dataclasses.asdict(vc), geometry=VehicleGeometry(wheelbase=vc.wheelbase, track=vc.track))
        driver = CollectionDriver(world, drv_rng, cfg.driver)
        writer = EpisodeWriter(episode_path(out_dir, index), meta, compression=cfg.compression)
        writer.add_footprints(*feature_footprints(world.plan.features))  # ground truth, evaluation only
        reason, frames, sim_s = "full", 0, 0.0
        try:
            for k in range(n_total):
                cmd, t_cmd = driver.command(cfg.control_dt), world.time  # the command starts now
                rec = world.advance(cmd, cfg.control_dt, sen_rng)
                state = world.vehicle_state()
                end = driver.check(rec, state)
                if end in ("collision", "rollover"):  # drop the period of the impact itself
                    reason = end
                    break
                writer.add_imu(rec.imu)
                writer.add_pose(rec.poses[:, 0], rec.poses[:, 1:7])
                writer.add_control(t_cmd, normalised_action(cmd, vc.max_steer, vc.max_speed)[None])
                sim_s += cfg.control_dt
                if progress is not None:
                    progress(cfg.control_dt)
                if end is not None:
                    reason = end
                    break
                j = k + 1 - n_lead  # control periods since the end of the lead-in
                if 0 <= j < n_rec and j % every == 0:
                    x, y = float(state.position[0]), float(state.position[1])
                    v_body = state.rotation.T @ state.velocity
                    writer.add_frame(world.time, np.concatenate([state.position, state.rpy]), v_body[:2],
                                     world.scan(sen_rng), TERRAIN_CLASSES.index(world.terrain_class_at(x, y)),
                                     region=world.plan.region_at(x, y).index)
                    frames += 1
            if frames == 0:
                writer.abort()
                return EpisodeResult(index, "failed", f"ended ({reason}) before the first frame", sim_s, 0,
                                     time.perf_counter() - t_wall)
            writer.close()
        except BaseException:
            writer.abort()
            raise
    return EpisodeResult(index, "written", reason, sim_s, frames, time.perf_counter() - t_wall)


# ------------------------------------------------------------------------ worker processes
_QUEUE = None


def _init_worker(queue) -> None:
    global _QUEUE
    _QUEUE = queue


def _safe_episode(out_dir: str, cfg: CollectConfig, index: int, workers: int,
                  progress: Callable[[float], None] | None = None) -> EpisodeResult:
    """:func:`run_episode` with any exception turned into a "failed" result."""
    t0 = time.perf_counter()
    if progress is None and _QUEUE is not None:
        acc = [0.0]

        def progress(dt: float) -> None:
            acc[0] += dt
            if acc[0] >= 1.0:
                _QUEUE.put(int(acc[0]))
                acc[0] -= int(acc[0])
    try:
        return run_episode(out_dir, cfg, index, workers, progress)
    except Exception as e:  # reported, the run goes on
        msg = f"{type(e).__name__}: {e} | {traceback.format_exc(limit=-3).strip().splitlines()[-2:]}"
        return EpisodeResult(index, "failed", msg, 0.0, 0, time.perf_counter() - t0)


@dataclass
class CollectReport:
    written: list[int] = field(default_factory=list)
    skipped: list[int] = field(default_factory=list)  # complete files from an earlier run
    failed: dict[int, str] = field(default_factory=dict)  # index -> message
    early: dict[int, str] = field(default_factory=dict)  # written, but ended early: index -> reason
    sim_seconds: float = 0.0  # simulated in this run
    wall_seconds: float = 0.0


def _prepare(out: Path, cfg: CollectConfig) -> None:
    """Check or write the manifest; remove leftover ``*.h5.tmp`` (caller holds the lock)."""
    man = out / MANIFEST
    if man.exists():
        old = json.loads(man.read_text())
        new = cfg.pinned()
        diff = sorted(k for k in set(old) | set(new) if old.get(k) != new.get(k))
        if diff:
            raise ValueError(f"{out}: resuming with settings that differ from {MANIFEST} in {diff}; "
                             f"use the same settings or another --out")
    else:
        atomic_write_json(man, cfg.pinned(), indent=1)
    for p in out.glob("ep*.h5.tmp"):
        if p.is_file():
            p.unlink()


def collect(out_dir: str | os.PathLike, n_episodes: int = DEFAULT_EPISODES,
            episode_seconds: float = DEFAULT_SECONDS, seed: int = 0, workers: int = 1,
            preset: str = "default", progress: bool = True, ray_address: str | None = None,
            **config) -> CollectReport:
    """Collect episodes ``0..n_episodes-1`` into ``out_dir`` (resumable; see module docstring).

    ``workers > 1`` runs episodes in that many processes (spawn context, one World each); a
    failed episode is reported in the result (and ``collect_log.jsonl``) and the run goes on;
    a worker that dies takes its in-flight episodes with it (they are retried once).
    ``ray_address``: run the episodes as tasks on that Ray cluster instead (``"local"`` starts one
    here; :mod:`offroad_env.collect.ray_pool`), ``workers`` then unused.
    ``config``: further :class:`CollectConfig` fields (frame_rate, lead_in, driver, ...)."""
    if not (isinstance(n_episodes, (int, np.integer)) and n_episodes >= 0):
        raise ValueError(f"n_episodes must be an int >= 0, got {n_episodes!r}")
    if not (isinstance(workers, (int, np.integer)) and workers >= 1):
        raise ValueError(f"workers must be an int >= 1, got {workers!r}")
    cfg = CollectConfig(preset=preset, episode_seconds=episode_seconds, seed=seed, **config)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    report, t0 = CollectReport(), time.perf_counter()
    with open(out / ".collect.lock", "w") as lock:
        try:
            fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise RuntimeError(f"{out}: another collection is writing here") from None
        _prepare(out, cfg)
        todo = []
        for i in range(n_episodes):
            p = episode_path(out, i)
            if p.exists() and is_complete(p):
                report.skipped.append(i)
            else:
                todo.append(i)
        bar = tqdm(total=len(todo), desc="episodes", unit="ep", disable=not progress, position=0)
        sim_bar = tqdm(total=round(len(todo) * cfg.total_seconds), desc="simulated", unit="s", mininterval=1.0,
                       disable=not progress, position=1)
        with open(out / LOG, "a") as log:

            def record(res: EpisodeResult) -> None:
                bar.update(1)
                report.sim_seconds += res.sim_seconds
                if res.status == "written":
                    report.written.append(res.index)
                    if res.reason != "full":
                        report.early[res.index] = res.reason
                else:
                    report.failed[res.index] = res.reason
                    tqdm.write(f"episode {res.index} failed: {res.reason}", file=sys.stderr)
                log.write(json.dumps(dataclasses.asdict(res)) + "\n")
                log.flush()

            if ray_address:
                from .ray_pool import collect_on_ray
                collect_on_ray(out, cfg, todo, ray_address, record, sim_bar)
            elif workers == 1:
                acc = [0.0]

                def tick(dt: float) -> None:  # whole seconds, so the bar's count stays an int
                    acc[0] += dt
                    if acc[0] >= 1.0:
                        sim_bar.update(int(acc[0]))
                        acc[0] -= int(acc[0])

                for i in todo:
                    record(_safe_episode(str(out), cfg, i, 1, tick))
            else:
                _run_pool(out, cfg, todo, workers, record, sim_bar)
        bar.close(), sim_bar.close()
    report.wall_seconds = time.perf_counter() - t0
    return report


def _run_pool(out: Path, cfg: CollectConfig, todo: list[int], workers: int,
              record: Callable[[EpisodeResult], None], sim_bar: tqdm) -> None:
    ctx = mp.get_context("spawn")
    queue = ctx.Queue()
    pending = list(todo)
    for attempt in range(2):
        if not pending:
            break
        broken: list[int] = []
        with cf.ProcessPoolExecutor(workers, mp_context=ctx, initializer=_init_worker, initargs=(queue,)) as ex:
            futs = {ex.submit(_safe_episode, str(out), cfg, i, workers): i for i in pending}
            waiting = set(futs)
            while waiting:
                done, waiting = cf.wait(waiting, timeout=0.5, return_when=cf.FIRST_COMPLETED)
                while not queue.empty():
                    sim_bar.update(queue.get_nowait())
                for f in done:
                    try:
                        record(f.result())
                    except BrokenProcessPool:
                        broken.append(futs[f])
        while not queue.empty():
            sim_bar.update(queue.get_nowait())
        if broken and attempt == 1:
            for i in broken:
                record(EpisodeResult(i, "failed", "worker process died (twice)"))
        pending = sorted(broken)
        if pending:
            tqdm.write(f"a worker died; retrying episodes {pending}", file=sys.stderr)


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m offroad_env.collect", description=__doc__.split("\n")[0])
    ap.add_argument("--out", default="data/sim", help="output directory (default data/sim)")
    ap.add_argument("--episodes", type=int, default=DEFAULT_EPISODES)
    ap.add_argument("--seconds", type=float, default=DEFAULT_SECONDS, help="s of frames per episode")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--preset", default="default", choices=("default", "tiny"))
    ap.add_argument("--frame-rate", type=float, default=2.0, help="LiDAR frames stored per s")
    ap.add_argument("--lead-in", type=float, default=3.0)
    ap.add_argument("--lead-out", type=float, default=3.0)
    ap.add_argument("--compression", default=None, choices=(None, "lzf", "gzip"))
    ap.add_argument("--no-progress", action="store_true")
    ap.add_argument("--ray", default=None, metavar="ADDRESS",
                    help="run the episodes on this Ray cluster ('auto', 'ray://host:10001'; 'local' starts one here)")
    ap.add_argument("--excitation", type=float, default=0.0,
                    help="driver excitation in [0, 1]: std (action units) of a random steering perturbation, "
                         "plus speed steps over 1-15 m/s (DriverConfig.excitation; default 0 = off)")
    ap.add_argument("--stops", type=float, default=0.0,
                    help="probability in [0, 1] that a speed segment is a standing stop followed by a step start "
                         "from rest (DriverConfig.stops; default 0 = off)")
    a = ap.parse_args(argv)
    extra = ({"driver": DriverConfig(excitation=a.excitation, stops=a.stops)} if a.excitation or a.stops else {})
    rep = collect(a.out, a.episodes, a.seconds, a.seed, a.workers, a.preset, progress=not a.no_progress,
                  ray_address=a.ray, frame_rate=a.frame_rate, lead_in=a.lead_in, lead_out=a.lead_out, compression=a.compression,
                  **extra)
    rate = rep.sim_seconds / rep.wall_seconds if rep.wall_seconds > 0 else float("nan")
    print(f"{len(rep.written)} written, {len(rep.skipped)} skipped, {len(rep.failed)} failed, "
          f"{len(rep.early)} ended early {rep.early or ''}; {rep.sim_seconds:.0f} sim s in "
          f"{rep.wall_seconds:.0f} wall s ({rate:.2f} sim s / wall s)")
    for i, msg in sorted(rep.failed.items()):
        print(f"failed episode {i}: {msg}", file=sys.stderr)
    return 1 if rep.failed else 0


if __name__ == "__main__":
    raise SystemExit(main())

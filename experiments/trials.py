"""Running an experiment's trials: in this process, in a pool of spawned processes, or on a Ray
cluster; always with a progress bar, always returning ``(task, summary)`` pairs.

A task is a picklable dict: ``kind`` ("smppi" with an :class:`~experiments.attempt.AttemptSpec`
under ``spec``, or "sb3" with ``model``, ``provider``, ``preset``, ``max_steps``), ``row``,
``seed`` and ``dir``, the folder its files go to. On Ray (``ray_address``: ``"auto"``, a cluster's
``host:port`` or ``"local"`` for a cluster on this machine) each trial writes into a temporary
folder on its node and sends the files back, and they are written into ``dir`` here, atomically,
so that the outputs land on the machine that asked for them. Every node needs this package
installed (``pip install offroad-metaverse[ray]``, the same version).
"""
from __future__ import annotations

import tempfile
from pathlib import Path

from traversability.atomic import atomic_write_bytes

from .attempt import run_attempt


def die_with_parent() -> None:
    """Pool initialiser: on Linux a worker gets SIGTERM when the benchmark dies, so a killed
    benchmark leaves no trial running on (and writing into its output folder)."""
    try:
        import ctypes
        import signal

        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


def run_trial(task: dict) -> dict:
    """One trial; its summary (the trial's files are in ``task["dir"]``)."""
    if task["kind"] == "sb3":
        from .policy_attempt import policy_attempt

        s = policy_attempt(task["model"], task["seed"], task["dir"], preset=task["preset"],
                           max_steps=task["max_steps"], provider=task.get("provider", "fast"))
    else:
        s = run_attempt(task["spec"], out=task["dir"])
    s["row"] = task["row"]
    return s


def trial_with_files(task: dict) -> tuple[dict, dict[str, bytes]]:
    """One trial in a temporary folder (on a cluster node); its summary and its files' bytes."""
    with tempfile.TemporaryDirectory() as tmp:
        summary = run_trial({**task, "dir": tmp})
        files = {p.name: p.read_bytes() for p in Path(tmp).iterdir() if p.is_file()}
    return summary, files


def run_trials(tasks: list[dict], workers: int, ray_address: str | None = None) -> list[tuple[dict, dict]]:
    """Run ``tasks`` here (``workers`` <= 1), in ``workers`` spawned processes, or on the Ray
    cluster at ``ray_address``; ``(task, summary)`` pairs in the order they finished."""
    from tqdm import tqdm

    if ray_address:
        return _run_on_ray(tasks, ray_address)
    if workers <= 1 or len(tasks) <= 1:
        return [(t, run_trial(t)) for t in tqdm(tasks, desc="trials")]
    import concurrent.futures as cf
    import multiprocessing as mp

    done = []
    with cf.ProcessPoolExecutor(workers, mp_context=mp.get_context("spawn"), initializer=die_with_parent) as pool:
        futures = {pool.submit(run_trial, t): t for t in tasks}
        for fut in tqdm(cf.as_completed(futures), total=len(futures), desc="trials"):
            done.append((futures[fut], fut.result()))
    return done


def _run_on_ray(tasks: list[dict], address: str) -> list[tuple[dict, dict]]:
    """Each task as a Ray task of one CPU (two for the real-time planner, which takes a core of its
    own); the files come back and are written into the task's ``dir``. "local" starts a cluster on
    this machine; it stops again with the last trial."""
    from offroad_env.collect.ray_pool import ray_session

    with ray_session(address) as ray:
        return _collect_from_ray(ray, tasks)


def _collect_from_ray(ray, tasks: list[dict]) -> list[tuple[dict, dict]]:
    from tqdm import tqdm

    remote = ray.remote(trial_with_files)
    pending = {}
    for t in tasks:
        cpus = 2 if t["kind"] == "smppi" and t["spec"].planner == "process" else 1
        pending[remote.options(num_cpus=cpus).remote(t)] = t
    done = []
    with tqdm(total=len(pending), desc="trials (ray)") as bar:
        while pending:
            ready, _ = ray.wait(list(pending), num_returns=1)
            task = pending.pop(ready[0])
            summary, files = ray.get(ready[0])
            out = Path(task["dir"])
            out.mkdir(parents=True, exist_ok=True)
            for name in sorted(files, key=lambda n: n == "summary.json"):  # the summary last: it marks a trial done
                atomic_write_bytes(out / name, files[name])
            done.append((task, summary))
            bar.update(1)
    return done

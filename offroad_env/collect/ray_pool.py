"""The collection's episodes as Ray tasks, for a cluster (``python -m offroad_env.collect --ray ADDRESS``).

Each task drives one episode on whichever node Ray picks, into that node's temporary folder, and
returns the episode's file as bytes with its :class:`~offroad_env.collect.collector.EpisodeResult`;
the collecting process writes the file into the collection (temporary name, then rename), so a
cluster needs no shared file system and an interrupted run resumes as a local one does. One CPU a
task; the episode is the one a local run writes for the same seed and index (its simulation uses one
ray-cast thread, as in a local pool of workers).

``address``: a running cluster's address (``"auto"``, ``"ray://host:10001"``), or ``"local"`` to
start one on this machine for the run (stopped again at its end). Needs ``pip install
'offroad-metaverse[ray]'``.
"""
from __future__ import annotations

import tempfile
from contextlib import contextmanager
from pathlib import Path
from typing import Callable, Iterator

from tqdm import tqdm

from traversability.atomic import atomic_path

__all__ = ["collect_on_ray", "episode_with_file", "ray_session"]


@contextmanager
def ray_session(address: str, **init_options) -> Iterator[object]:
    """Yield the ``ray`` module connected to ``address`` (``"local"``: a cluster started on this
    machine); a connection this call opened is shut down on leaving. ``init_options`` go to
    ``ray.init``. A clear ImportError where ray is not installed."""
    try:
        import ray
    except ImportError as e:
        raise ImportError("a Ray cluster was given but ray is not installed: pip install 'offroad-metaverse[ray]'") from e
    started_here = not ray.is_initialized()
    if started_here:
        ray.init(address=None if address == "local" else address, ignore_reinit_error=True, **init_options)
    try:
        yield ray
    finally:
        if started_here:
            ray.shutdown()


def episode_with_file(cfg, index: int) -> tuple[object, bytes | None]:
    """Drive episode ``index`` of ``cfg`` (a :class:`CollectConfig`) into a temporary folder; return
    its result and the written file's bytes (None where nothing was written)."""
    from .collector import _safe_episode, episode_path  # the worker imports the collector itself

    with tempfile.TemporaryDirectory(prefix="offroad-collect-") as tmp:
        res = _safe_episode(tmp, cfg, index, workers=2)  # workers > 1: one ray-cast thread, as a pool's
        path = episode_path(tmp, index)
        data = path.read_bytes() if res.status == "written" and path.exists() else None
    return res, data


def collect_on_ray(out: Path, cfg, todo: list[int], address: str, record: Callable[[object], None],
                   sim_bar: tqdm) -> None:
    """Run episodes ``todo`` of ``cfg`` as Ray tasks, writing each returned file into ``out`` and
    passing its result to ``record`` as it arrives."""
    if not todo:  # a resumed collection with nothing left starts no cluster
        return
    from .collector import EpisodeResult, episode_path

    with ray_session(address, log_to_driver=False) as ray:
        remote = ray.remote(num_cpus=1, max_retries=1)(episode_with_file)
        pending = {remote.remote(cfg, i): i for i in todo}
        while pending:
            ready, _ = ray.wait(list(pending), num_returns=1)
            index = pending.pop(ready[0])
            try:
                res, data = ray.get(ready[0])
            except Exception as e:  # noqa: BLE001  a task whose worker died twice: reported, the run goes on
                res, data = EpisodeResult(index, "failed", f"ray task failed: {type(e).__name__}: {e}"), None
            if data is not None:  # under the name a local writer uses, which a resume clears away
                path = episode_path(out, index)
                with atomic_path(path, tmp=path.with_name(path.name + ".tmp")) as tmp:
                    tmp.write_bytes(data)
            sim_bar.update(int(res.sim_seconds))
            record(res)

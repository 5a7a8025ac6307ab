"""Recompute an episode collection's eq. 1 costs and ground labels from its stored IMU and poses.

    python -m traversability.relabel data/sim                       # today's defaults
    python -m traversability.relabel data/sim --cost-at imu        # one cost for the four wheels
    python -m traversability.relabel data/sim --wavelet morl --attribution all --cost-at imu  # the first labels

The labels are a function of what the vehicle felt (``imu``) and where it was (``trajectory``),
both stored in every episode, so a change of the label definition (wavelet, rectification, axle
attribution) needs no new driving. Each file is rewritten through a temporary copy that replaces
it atomically (:func:`~traversability.atomic.atomic_path`: fsync, ``os.replace``): an interrupted
run leaves every episode either old or new, never half written; the ``cost_config`` /
``label_config`` attributes record which labels a file holds, and files that already hold the
requested ones are skipped (so a rerun resumes).
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import os
import shutil
from pathlib import Path
from typing import Sequence

import h5py
import numpy as np
from tqdm import tqdm

from .atomic import atomic_path
from .episode_writer import episode_labels
from .labels import CostConfig
from .projection import ATTRIBUTIONS, COST_POINTS, LabelConfig, VehicleGeometry


def _configs_of(f: h5py.File) -> tuple[dict, dict]:
    return json.loads(f.attrs.get("cost_config", "{}")), json.loads(f.attrs.get("label_config", "{}"))


def relabel_episode(path: str | os.PathLike, cost: CostConfig, labels: LabelConfig) -> bool:
    """Rewrite one episode's ``cost/*``, ``labels/*`` and ``frames/label_range`` (atomically).
    Returns False (and leaves the file alone) when it already holds these labels."""
    path = Path(path)
    want = (dataclasses.asdict(cost), dataclasses.asdict(labels))
    with h5py.File(path, "r") as f:
        if not bool(f.attrs.get("complete", False)):
            raise ValueError(f"{path}: not a complete episode")
        if _configs_of(f) == want:
            return False
    tmp = path.with_name(path.name + ".relabel.tmp")
    shutil.copyfile(path, tmp)
    with atomic_path(path, mode=None, tmp=tmp), h5py.File(tmp, "r+") as f:  # fsync + os.replace on success
        geometry = VehicleGeometry(**json.loads(f.attrs["geometry"]))
        imu, frame_t = f["imu"][:], f["frames/t"][:]
        traj_t = f["trajectory/t"][:] if "trajectory/t" in f else frame_t
        traj_pose = f["trajectory/pose"][:] if "trajectory/pose" in f else f["frames/pose"][:]
        cost_t, c, lab, lr = episode_labels(imu, traj_t, traj_pose, frame_t, cost, labels, geometry)
        for name, value in (("cost/t", cost_t), ("cost/value", c.astype(np.float32)),
                            ("labels/xy", lab.xy), ("labels/cost", lab.cost), ("labels/t", lab.t),
                            ("labels/speed", lab.speed), ("frames/label_range", lr.astype(np.int64))):
            del f[name]
            f[name] = value
        f.attrs["cost_config"] = json.dumps(want[0])
        f.attrs["label_config"] = json.dumps(want[1])
        f.flush()
    return True


def relabel(directory: str | os.PathLike, cost: CostConfig = CostConfig(), labels: LabelConfig = LabelConfig(),
            progress: bool = True) -> tuple[int, int]:
    """Relabel every ``*.h5`` episode of ``directory``; returns ``(rewritten, already current)``."""
    paths = sorted(Path(directory).glob("*.h5"))
    if not paths:
        raise FileNotFoundError(f"{directory}: no *.h5 episodes")
    done = skipped = 0
    for p in tqdm(paths, desc="relabel", unit="ep", disable=not progress):
        if relabel_episode(p, cost, labels):
            done += 1
        else:
            skipped += 1
    return done, skipped


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m traversability.relabel", description=__doc__.split("\n\n")[0])
    ap.add_argument("data", help="folder of episode files")
    d_cost, d_lab = CostConfig(), LabelConfig()
    ap.add_argument("--wavelet", default=d_cost.wavelet)
    ap.add_argument("--rectification", default=d_cost.rectification, choices=["scale", "frequency"])
    ap.add_argument("--attribution", default=d_lab.attribution, choices=list(ATTRIBUTIONS))
    ap.add_argument("--cost-at", default=d_lab.cost_at, choices=list(COST_POINTS))
    ap.add_argument("--no-progress", action="store_true")
    a = ap.parse_args(argv)
    cost = dataclasses.replace(d_cost, wavelet=a.wavelet, rectification=a.rectification)
    labels = dataclasses.replace(d_lab, attribution=a.attribution, cost_at=a.cost_at)
    done, skipped = relabel(a.data, cost, labels, progress=not a.no_progress)
    print(f"{done} relabelled, {skipped} already current ({cost.wavelet}, {cost.rectification}, {labels.attribution}, "
          f"cost at the {labels.cost_at})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""Training of the METAVerse network: the non-meta baseline and METAVerse (MAML, Algorithm 1).

One command each, the same command under ``torchrun --nproc-per-node N`` (data parallel over tasks
or frames; gloo on CPU, NCCL on GPU)::

    python -m traversability.train baseline --data data/sim --out outputs/metaverse/baseline --preset cpu
    python -m traversability.train meta     --data data/sim --out outputs/metaverse/meta     --preset cpu
    torchrun --nproc-per-node 2 -m traversability.train meta --data data/sim --out ... --preset tiny

Episodes are split by episode (80/10/10, ``split_seed``); the split is stored in the checkpoint
and evaluation uses its ``test`` part. The label normalisation (:mod:`traversability.normalise`,
``TrainConfig.label_transform``) is fitted on the training episodes' label costs and stored in the
checkpoint.
``OUT/last.pt`` is written atomically every ``checkpoint_minutes`` and at each epoch end, with the
optimiser and progress; ``--resume`` continues from it (a checkpoint of another preset or mode
raises). ``OUT/final.pt`` is the finished model and ``OUT/best.pt`` the model after the epoch of lowest
validation MSE (no adaptation; its epoch in ``extra["progress"]["best_epoch"]``); TensorBoard logs
go to ``OUT/tb``.

This module is the training loop and its command line; the run's settings are
:class:`~traversability.train_config.TrainConfig`, what it reads (splits, normaliser, task
sources) is in :mod:`traversability.train_data`.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import os
import time
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import torch
import torch.distributed as dist
from tqdm import tqdm

from .adapt import frame_loss, parameters_of
from .augment import AugmentConfig
from .meta import all_reduce_sum, meta_step
from .model.batch import FrameBatch, concat_batches
from .model.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from .model.config import ModelConfig, model_preset
from .model.loss import gaussian_nll, nnpu_loss
from .model.network import MetaVerseNet
from .normalise import CostNormaliser
from .train_config import MODES, TrainConfig
from .train_data import Splits, TaskSource, collate_items, epoch_order, load_splits, make_source, normaliser_of


# ----------------------------------------------------------------------------- distributed
def init_distributed() -> tuple[int, int]:
    """(rank, world size); initialises the process group under torchrun."""
    if "RANK" not in os.environ or int(os.environ.get("WORLD_SIZE", "1")) <= 1:
        return 0, 1
    backend = "nccl" if torch.cuda.is_available() else "gloo"
    dist.init_process_group(backend)
    return dist.get_rank(), dist.get_world_size()


def _allreduce_grads(model: torch.nn.Module, world: int) -> None:
    if world <= 1:
        return
    grads = [p.grad if p.grad is not None else torch.zeros_like(p) for p in model.parameters()]
    for p, g in zip(model.parameters(), all_reduce_sum(grads)):
        p.grad = g / world


# ---------------------------------------------------------------------------------- training
def baseline_step(model: MetaVerseNet, opt: torch.optim.Optimizer, batches: list[FrameBatch], tc: TrainConfig,
                  world: int) -> float:
    batch = concat_batches(batches, model.cfg)
    opt.zero_grad(set_to_none=True)
    loss = frame_loss(model, parameters_of(model), batch, tc.loss, nontrav=True)
    if not torch.isfinite(loss):
        raise FloatingPointError("baseline: non-finite loss")
    loss.backward()
    _allreduce_grads(model, world)
    if tc.grad_clip > 0:
        torch.nn.utils.clip_grad_norm_(model.parameters(), tc.grad_clip)
    opt.step()
    return float(loss.detach())


@torch.no_grad()
def validate(model: MetaVerseNet, items: list, tc: TrainConfig) -> dict[str, float]:
    """Mean loss and label MSE (normalised units) on validation items (no adaptation)."""
    loss, se, n = 0.0, 0.0, 0
    lc = tc.loss
    for it in items:
        b = it[1] if isinstance(it, tuple) else it
        mu, sigma, nt = model(b.pillars, b.speed)
        item = gaussian_nll(mu, sigma, b.cost, b.mask, lc.nll_beta)
        if lc.nontrav_weight > 0:
            item = item + lc.nontrav_weight * nnpu_loss(nt, b.mask, b.pillars.occupied, lc.prior)
        loss += float(item)
        se += float(((mu - b.cost)[b.mask] ** 2).sum())
        n += int(b.mask.sum())
    return {"val_loss": loss / max(len(items), 1), "val_mse": se / max(n, 1)}


@dataclass
class _Run:
    """One training's state shared by its helpers: the model and optimiser, the progress counters
    (saved in every checkpoint), the TensorBoard writer and the wall clocks [s, perf_counter]."""

    tc: TrainConfig
    data: str | os.PathLike
    out: Path
    rank: int
    world: int
    splits: Splits
    model: MetaVerseNet
    opt: torch.optim.Optimizer
    state: dict
    normaliser: CostNormaliser
    writer: Any = None
    t0: float = 0.0  # perf_counter at the start of the (resumed) run's wall time
    t_ckpt: float = 0.0  # perf_counter of the last periodic checkpoint

    def save(self, path: Path) -> None:
        """Checkpoint with the optimiser and the progress (rank 0 only)."""
        if self.rank != 0:
            return
        tc = self.tc
        save_checkpoint(path, self.model, kind=_kind(tc), preset=tc.preset, normaliser=self.normaliser,
                        train_config={"config": dataclasses.asdict(tc), "split": self.splits.names,
                                      "data": str(self.data)},
                        extra={"optimizer": self.opt.state_dict(), "progress": dict(self.state)})


def _init_or_resume(tc: TrainConfig, cfg: ModelConfig, last: Path, normaliser: CostNormaliser, world: int,
                    resume: bool) -> tuple[MetaVerseNet, torch.optim.Optimizer, dict, CostNormaliser]:
    """Model, Adam optimiser, progress and normaliser: from ``last`` when resuming, else fresh
    weights from the run's seed (or ``tc.init``'s), broadcast from rank 0 when distributed."""
    with torch.random.fork_rng():  # initial weights from the run's seed, the caller's RNG untouched
        torch.manual_seed(tc.seed)
        model = MetaVerseNet(cfg)
    opt = torch.optim.Adam(model.parameters(), lr=tc.outer_lr)
    state = {"epoch": 0, "step_in_epoch": 0, "global_step": 0, "wall_s": 0.0}
    if resume and last.exists():
        model, payload = load_checkpoint(last, preset=tc.preset, kind=_kind(tc))
        saved = payload["train_config"].get("config", {})
        if saved.get("mode") != tc.mode:
            raise CheckpointError(f"{last}: checkpoint of mode {saved.get('mode')!r}, expected {tc.mode!r}")
        opt = torch.optim.Adam(model.parameters(), lr=tc.outer_lr)
        opt.load_state_dict(payload["extra"]["optimizer"])
        state = dict(payload["extra"]["progress"])
        normaliser = payload["normaliser"]
    else:
        if tc.init:
            init_model, _ = load_checkpoint(tc.init, preset=tc.preset)
            model.load_state_dict(init_model.state_dict())
        if world > 1:
            for p in model.parameters():
                dist.broadcast(p.data, 0)
    return model, opt, state, normaliser


def _sources(tc: TrainConfig, cfg: ModelConfig, splits: Splits, normaliser: CostNormaliser,
             data: str | os.PathLike, world: int) -> tuple[TaskSource, TaskSource, int, int]:
    """Training and validation sources, items per outer step and steps per epoch."""
    # rays start at the sensor: a rotation or shift about the vehicle would move it (train_nontrav)
    augment = AugmentConfig(max_yaw=0.0, max_shift=0.0) if cfg.nontrav_rays else AugmentConfig()
    src = TaskSource(make_source(splits.train, tc, cfg, augment), cfg, normaliser, tc.seed)
    val_src = TaskSource(make_source(splits.val, tc, cfg, None), cfg, normaliser, tc.seed + 1)
    if len(src) == 0:
        raise ValueError(f"{data}: no training {'windows' if tc.mode == 'meta' else 'frames'} in the train split")
    per_step = tc.tasks_per_step if tc.mode == "meta" else tc.tasks_per_step * tc.n_frames
    if per_step % world:
        raise ValueError(f"TrainConfig.tasks_per_step: {per_step} items a step do not split over {world} processes")
    steps = tc.steps_per_epoch or max(1, len(src) // per_step)
    return src, val_src, per_step, steps


def _epoch_loader(run: _Run, src: TaskSource, steps: int, per_step: int) -> torch.utils.data.DataLoader:
    """This rank's share of the current epoch's items from ``state['step_in_epoch']`` on, in the
    epoch's order (:func:`epoch_order`, cycled or cut to ``steps * per_step``)."""
    tc, state, rank, world = run.tc, run.state, run.rank, run.world
    e = state["epoch"]
    src.epoch = e
    order = epoch_order(len(src), tc.seed, e)
    need = steps * per_step
    order = np.resize(order, need) if need > len(order) else order[:need]
    mine = order[state["step_in_epoch"] * per_step:].reshape(-1, per_step)[:, rank::world].reshape(-1)
    return torch.utils.data.DataLoader(torch.utils.data.Subset(src, mine.tolist()),
                                       batch_size=per_step // world,
                                       num_workers=tc.workers, collate_fn=collate_items,
                                       persistent_workers=False, prefetch_factor=2 if tc.workers else None)


def _train_epoch(run: _Run, src: TaskSource, steps: int, per_step: int, bar: tqdm) -> bool:
    """The current epoch's outer steps (meta or baseline), logged, checkpointed to ``last.pt``
    every ``checkpoint_minutes``; True if ``max_minutes`` stopped it."""
    tc, state = run.tc, run.state
    for items in _epoch_loader(run, src, steps, per_step):
        if tc.mode == "meta":
            st = meta_step(run.model, run.opt, items, tc.meta, tc.loss, tc.grad_clip)
            logs = {"train/query_loss": st.query_loss, "train/support_loss": st.support_loss}
        else:
            logs = {"train/loss": baseline_step(run.model, run.opt, items, tc, run.world)}
        state["step_in_epoch"] += 1
        state["global_step"] += 1
        state["wall_s"] = time.perf_counter() - run.t0
        bar.update(1)
        bar.set_postfix({k.split("/")[1]: f"{v:.3f}" for k, v in logs.items()})
        if run.writer is not None:
            for k, v in logs.items():
                run.writer.add_scalar(k, v, state["global_step"])
        if time.perf_counter() - run.t_ckpt > 60 * tc.checkpoint_minutes:
            run.save(run.out / "last.pt")
            run.t_ckpt = time.perf_counter()
        if tc.max_minutes and state["wall_s"] > 60 * tc.max_minutes:
            return True
    return False


def _end_epoch(run: _Run, val_items: list) -> None:
    """Count the finished epoch, validate (rank 0), log, and keep ``best.pt`` at the lowest
    validation MSE [normalised cost^2]."""
    state = run.state
    state["epoch"] += 1
    state["step_in_epoch"] = 0
    v = validate(run.model, val_items, run.tc) if run.rank == 0 else {}
    if run.writer is not None:
        for k, val in v.items():
            run.writer.add_scalar(f"val/{k}", val, state["global_step"])
        run.writer.flush()
    if run.rank == 0 and v:
        tqdm.write(f"epoch {state['epoch']}: " + ", ".join(f"{k} {x:.4f}" for k, x in v.items()))
        if v["val_mse"] < state.get("best_val_mse", float("inf")):
            state["best_val_mse"], state["best_epoch"] = float(v["val_mse"]), int(state["epoch"])
            run.save(run.out / "best.pt")


def train(tc: TrainConfig, data: str | os.PathLike, out: str | os.PathLike, resume: bool = False,
          progress: bool = True) -> Path:
    """Run (or resume) a training; returns the path of ``final.pt`` (or ``last.pt`` if stopped by
    ``max_minutes``)."""
    rank, world = init_distributed()
    out = Path(out)
    if tc.threads > 0:
        torch.set_num_threads(tc.threads)
    cfg = dataclasses.replace(model_preset(tc.preset), context=tc.context)
    if tc.init:  # the non-traversability branch reads what the initial weights' branch read
        first = load_checkpoint(tc.init, preset=tc.preset)[0].cfg
        cfg = dataclasses.replace(cfg, nontrav_rays=first.nontrav_rays, sensor_origin=first.sensor_origin)
    splits = load_splits(data, tc.split_seed)
    normaliser = normaliser_of(splits.train, tc.label_transform, tc.label_quantile)
    last = out / "last.pt"
    model, opt, state, normaliser = _init_or_resume(tc, cfg, last, normaliser, world, resume)
    src, val_src, per_step, steps = _sources(tc, cfg, splits, normaliser, data, world)
    writer = _summary_writer(out / "tb") if rank == 0 else None
    if rank == 0:
        out.mkdir(parents=True, exist_ok=True)
        (out / "train_config.json").write_text(json.dumps(dataclasses.asdict(tc), indent=1))
    val_idx = np.linspace(0, len(val_src) - 1, min(tc.val_windows, len(val_src))).astype(int) if len(val_src) else []
    val_items = [val_src[int(i)] for i in val_idx]
    run = _Run(tc, data, out, rank, world, splits, model, opt, state, normaliser, writer)
    run.t0, run.t_ckpt = time.perf_counter() - state["wall_s"], time.perf_counter()
    bar = tqdm(total=tc.epochs * steps, initial=state["global_step"], disable=not progress or rank != 0,
               desc=f"{tc.mode} ({tc.preset})", unit="step")
    stopped = False
    while state["epoch"] < tc.epochs and not stopped:
        stopped = _train_epoch(run, src, steps, per_step, bar)
        if not stopped:
            _end_epoch(run, val_items)
        run.save(last)
        run.t_ckpt = time.perf_counter()
    bar.close()
    if writer is not None:
        writer.close()
    final = out / "final.pt"
    if rank == 0:
        run.save(final)
    if world > 1:
        dist.barrier()
        dist.destroy_process_group()
    return final


def _kind(tc: TrainConfig) -> str:
    if tc.context == "pointwise":
        return "pointwise"
    return "metaverse" if tc.mode == "meta" else "baseline"


def _summary_writer(path: Path):
    try:
        from torch.utils.tensorboard import SummaryWriter
    except ImportError:  # tensorboard is a dependency; keep training if a user removed it
        warnings.warn("tensorboard is not installed: no TensorBoard logs", stacklevel=2)
        return None
    return SummaryWriter(str(path))


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m traversability.train", description=__doc__.split("\n\n")[0])
    ap.add_argument("mode", choices=MODES)
    ap.add_argument("--data", required=True, help="episode folder (python -m offroad_env.collect)")
    ap.add_argument("--out", required=True, help="output folder: last.pt, final.pt, tb/")
    ap.add_argument("--preset", default="cpu", choices=["paper", "cpu", "tiny"])
    ap.add_argument("--resume", action="store_true", help="continue from OUT/last.pt")
    ap.add_argument("--no-progress", action="store_true")
    for f in dataclasses.fields(TrainConfig):
        if f.name in ("mode", "preset"):
            continue
        flag = "--" + f.name.replace("_", "-")
        if f.type in ("bool", bool):
            ap.add_argument(flag, type=lambda s: s.lower() in ("1", "true", "yes"), default=None,
                            metavar="BOOL")
        else:
            ap.add_argument(flag, type=type(f.default), default=None)
    a = ap.parse_args(argv)
    overrides = {f.name: getattr(a, f.name) for f in dataclasses.fields(TrainConfig)
                 if f.name not in ("mode", "preset") and getattr(a, f.name) is not None}
    tc = TrainConfig.for_preset(a.mode, a.preset, **overrides)
    path = train(tc, a.data, a.out, resume=a.resume, progress=not a.no_progress)
    if int(os.environ.get("RANK", "0")) == 0:
        print(path)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

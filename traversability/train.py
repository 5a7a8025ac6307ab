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
from typing import Sequence

import numpy as np
import torch
import torch.distributed as dist
from tqdm import tqdm

from .augment import AugmentConfig
from .dataset import Episode, FrameDataset, WindowConfig, WindowDataset, open_dataset, split_episodes
from .meta import MetaConfig, all_reduce_sum, meta_step
from .adapt import frame_loss, parameters_of
from .model.batch import FrameBatch, concat_batches, frames_to_batch
from .model.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from .model.config import CONTEXTS, ModelConfig, model_preset
from .model.loss import LossConfig, gaussian_nll, nnpu_loss
from .model.network import MetaVerseNet
from .normalise import CostNormaliser, fit_normaliser

MODES = ("baseline", "meta")


@dataclass(frozen=True)
class TrainConfig:
    """What one training run does. ``for_preset`` gives the sizes per preset (docs/METAVERSE.md)."""

    mode: str = "meta"  # "baseline" (FrameDataset, no meta-objective) or "meta" (MAML)
    preset: str = "cpu"  # model preset name
    context: str = "unet"  # the network's dense context: "unet" (METAVerse, the baseline) or "pointwise"
    epochs: int = 60  # passes over the (sub-sampled) training windows / frames
    steps_per_epoch: int = 0  # outer steps per epoch; 0 = a full pass over the training windows
    tasks_per_step: int = 16  # N (meta) ; frames per step for the baseline = tasks_per_step * n_frames
    n_frames: int = 8  # LiDAR frames per meta-train and per meta-eval window (paper: 8)
    window_s: float = 8.0  # s, M = K: spans of the meta-train (past) and meta-eval (future) windows (paper: 8)
    outer_lr: float = 3e-4  # beta, Adam
    grad_clip: float = 1.0  # max L2 norm of each (meta-)gradient step; 0 = off (the paper does not say)
    inner_grad_clip: float = 0.0  # max L2 norm of an inner-loop gradient; 0 = off (paper)
    inner_lr: float = 1e-4  # alpha
    inner_steps: int = 3  # N_A
    first_order: bool = False
    scope: str = "all"  # inner-loop parameters: "all" (paper) or "head"
    anchor: float = 0.0  # meta: weight of the unadapted meta-eval loss in each task loss (0 = Algorithm 1)
    init: str = ""  # checkpoint whose weights start the training (e.g. the baseline's); "" = fresh weights
    nontrav_weight: float = 1.0  # PU term weight
    prior: float = 0.9  # PU class prior (traversable share assumed among observed, never-driven cells)
    seed: int = 0
    split_seed: int = 0
    label_transform: str = "log"  # label normalisation fitted on the training labels: "log" or "linear"
    label_quantile: float = 0.995  # "log": the cost that maps to 1 is this quantile of the training labels
    workers: int = 1  # DataLoader worker processes (pillarisation runs there)
    threads: int = 0  # torch intra-op threads in the trainer; 0 = leave torch's default
    checkpoint_minutes: float = 5.0
    max_minutes: float = 0.0  # stop (and checkpoint) after this wall time; 0 = no limit
    val_windows: int = 64  # windows (or frame groups) of the validation split scored after each epoch

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ValueError(f"TrainConfig.mode must be one of {MODES}, got {self.mode!r}")
        model_preset(self.preset)
        if self.context not in CONTEXTS:
            raise ValueError(f"TrainConfig.context must be one of {CONTEXTS}, got {self.context!r}")
        if self.context == "pointwise" and self.mode != "baseline":
            raise ValueError("TrainConfig.context 'pointwise' is the point-wise baseline: mode must be 'baseline'")
        for name in ("epochs", "tasks_per_step", "n_frames"):
            if getattr(self, name) < 1:
                raise ValueError(f"TrainConfig.{name} must be >= 1, got {getattr(self, name)}")
        if not 0 < self.label_quantile <= 1:
            raise ValueError(f"TrainConfig.label_quantile must be in (0, 1], got {self.label_quantile}")
        MetaConfig(self.inner_steps, self.inner_lr, self.first_order, self.scope, self.inner_grad_clip, self.anchor)
        LossConfig(self.nontrav_weight, self.prior)

    @classmethod
    def for_preset(cls, mode: str, preset: str, **overrides) -> "TrainConfig":
        """Defaults per preset: ``paper`` = the paper's values; ``cpu`` = sized for 2 cores, <= 60 min;
        ``tiny`` = seconds, for tests."""
        base = {
            "paper": dict(epochs=60, steps_per_epoch=0, tasks_per_step=16, n_frames=8, inner_lr=1e-4),
            "cpu": dict(epochs=100, steps_per_epoch=25, tasks_per_step=4, n_frames=4, window_s=3.0, inner_lr=1e-2,
                        outer_lr=5e-4, inner_grad_clip=10.0, first_order=False, scope="head", anchor=1.0, max_minutes=40.0,
                        val_windows=32, workers=0),
            "tiny": dict(epochs=1, steps_per_epoch=2, tasks_per_step=2, n_frames=2, inner_lr=1e-2, val_windows=2),
        }[preset]
        if preset == "cpu" and mode == "baseline":
            base["max_minutes"] = 55.0  # the baseline from fresh weights; METAVerse then starts from it
        return cls(mode=mode, preset=preset, **{**base, **overrides})

    @property
    def meta(self) -> MetaConfig:
        return MetaConfig(self.inner_steps, self.inner_lr, self.first_order, self.scope, self.inner_grad_clip,
                          self.anchor)

    @property
    def loss(self) -> LossConfig:
        return LossConfig(self.nontrav_weight, self.prior)


# ----------------------------------------------------------------------------------- data
class TaskSource(torch.utils.data.Dataset):
    """Item ``i`` of epoch ``e`` -> (support, query) :class:`FrameBatch` (meta) or one frame's
    batch (baseline), augmented with ``default_rng([seed, e, i])``, pillarised in the worker."""

    def __init__(self, ds: WindowDataset | FrameDataset, cfg: ModelConfig, normaliser: CostNormaliser, seed: int):
        self.ds, self.cfg, self.normaliser, self.seed, self.epoch = ds, cfg, normaliser, seed, 0

    def __len__(self) -> int:
        return len(self.ds)

    def __getitem__(self, i: int):
        out = self.ds.load(int(i), np.random.default_rng([self.seed, self.epoch, int(i)]))
        if isinstance(out, tuple):
            return tuple(frames_to_batch(o, self.cfg, self.normaliser) for o in out)
        return frames_to_batch(out, self.cfg, self.normaliser)


def _collate(items: list):
    return items


def epoch_order(n: int, seed: int, epoch: int) -> np.ndarray:
    return np.random.default_rng([seed, 7919, epoch]).permutation(n)


def normaliser_of(episodes: Sequence[Episode], kind: str, q: float) -> CostNormaliser:
    """The label normalisation fitted on the training episodes' label costs."""
    c = np.concatenate([ep.labels.cost for ep in episodes]) if episodes else np.empty(0)
    if c.size == 0:
        raise ValueError("no label costs in the training episodes")
    return fit_normaliser(c, kind, q)


@dataclass
class Splits:
    train: list[Episode]
    val: list[Episode]
    test: list[Episode]
    names: dict[str, list[str]]


def load_splits(data: str | os.PathLike, split_seed: int) -> Splits:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        opened = open_dataset(data)
    if not opened.episodes:
        raise ValueError(f"{data}: no complete episodes (bad files: {len(opened.bad)})")
    by_path = {ep.path: ep for ep in opened.episodes}
    parts = split_episodes(list(by_path), {"train": 0.8, "val": 0.1, "test": 0.1}, split_seed)
    if not parts["val"]:  # tiny collections: borrow one training episode for validation
        parts["val"] = parts["train"][-1:]
    eps = {k: [by_path[p] for p in v] for k, v in parts.items()}
    return Splits(eps["train"], eps["val"], eps["test"], {k: [p.name for p in v] for k, v in parts.items()})


def make_source(episodes: Sequence[Episode], tc: TrainConfig, cfg: ModelConfig, augment: AugmentConfig | None):
    if tc.mode == "meta":
        wc = WindowConfig(past_s=tc.window_s, future_s=tc.window_s, n_train=tc.n_frames, n_eval=tc.n_frames)
        return WindowDataset(episodes, wc, cfg.grid, augment)
    return FrameDataset(episodes, cfg.grid, augment)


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
        item = gaussian_nll(mu, sigma, b.cost, b.mask)
        if lc.nontrav_weight > 0:
            item = item + lc.nontrav_weight * nnpu_loss(nt, b.mask, b.pillars.occupied, lc.prior)
        loss += float(item)
        se += float(((mu - b.cost)[b.mask] ** 2).sum())
        n += int(b.mask.sum())
    return {"val_loss": loss / max(len(items), 1), "val_mse": se / max(n, 1)}


def train(tc: TrainConfig, data: str | os.PathLike, out: str | os.PathLike, resume: bool = False,
          progress: bool = True) -> Path:
    """Run (or resume) a training; returns the path of ``final.pt`` (or ``last.pt`` if stopped by
    ``max_minutes``)."""
    rank, world = init_distributed()
    out = Path(out)
    if tc.threads > 0:
        torch.set_num_threads(tc.threads)
    cfg = dataclasses.replace(model_preset(tc.preset), context=tc.context)
    splits = load_splits(data, tc.split_seed)
    normaliser = normaliser_of(splits.train, tc.label_transform, tc.label_quantile)
    with torch.random.fork_rng():  # initial weights from the run's seed, the caller's RNG untouched
        torch.manual_seed(tc.seed)
        model = MetaVerseNet(cfg)
    opt = torch.optim.Adam(model.parameters(), lr=tc.outer_lr)
    state = {"epoch": 0, "step_in_epoch": 0, "global_step": 0, "wall_s": 0.0}
    last = out / "last.pt"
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
    src = TaskSource(make_source(splits.train, tc, cfg, AugmentConfig()), cfg, normaliser, tc.seed)
    val_src = TaskSource(make_source(splits.val, tc, cfg, None), cfg, normaliser, tc.seed + 1)
    if len(src) == 0:
        raise ValueError(f"{data}: no training {'windows' if tc.mode == 'meta' else 'frames'} in the train split")
    per_step = tc.tasks_per_step if tc.mode == "meta" else tc.tasks_per_step * tc.n_frames
    if per_step % world:
        raise ValueError(f"TrainConfig.tasks_per_step: {per_step} items a step do not split over {world} processes")
    steps = tc.steps_per_epoch or max(1, len(src) // per_step)
    writer = _summary_writer(out / "tb") if rank == 0 else None
    if rank == 0:
        out.mkdir(parents=True, exist_ok=True)
        (out / "train_config.json").write_text(json.dumps(dataclasses.asdict(tc), indent=1))
    val_idx = np.linspace(0, len(val_src) - 1, min(tc.val_windows, len(val_src))).astype(int) if len(val_src) else []
    val_items = [val_src[int(i)] for i in val_idx]

    def save(path: Path) -> None:
        if rank != 0:
            return
        save_checkpoint(path, model, kind=_kind(tc), preset=tc.preset, normaliser=normaliser,
                        train_config={"config": dataclasses.asdict(tc), "split": splits.names, "data": str(data)},
                        extra={"optimizer": opt.state_dict(), "progress": dict(state)})

    t0, t_ckpt = time.perf_counter() - state["wall_s"], time.perf_counter()
    bar = tqdm(total=tc.epochs * steps, initial=state["global_step"], disable=not progress or rank != 0,
               desc=f"{tc.mode} ({tc.preset})", unit="step")
    stopped = False
    while state["epoch"] < tc.epochs and not stopped:
        e = state["epoch"]
        src.epoch = e
        order = epoch_order(len(src), tc.seed, e)
        need = steps * per_step
        order = np.resize(order, need) if need > len(order) else order[:need]
        mine = order[state["step_in_epoch"] * per_step:].reshape(-1, per_step)[:, rank::world].reshape(-1)
        loader = torch.utils.data.DataLoader(torch.utils.data.Subset(src, mine.tolist()),
                                             batch_size=per_step // world,
                                             num_workers=tc.workers, collate_fn=_collate,
                                             persistent_workers=False, prefetch_factor=2 if tc.workers else None)
        for items in loader:
            if tc.mode == "meta":
                st = meta_step(model, opt, items, tc.meta, tc.loss, tc.grad_clip)
                logs = {"train/query_loss": st.query_loss, "train/support_loss": st.support_loss}
            else:
                logs = {"train/loss": baseline_step(model, opt, items, tc, world)}
            state["step_in_epoch"] += 1
            state["global_step"] += 1
            state["wall_s"] = time.perf_counter() - t0
            bar.update(1)
            bar.set_postfix({k.split("/")[1]: f"{v:.3f}" for k, v in logs.items()})
            if writer is not None:
                for k, v in logs.items():
                    writer.add_scalar(k, v, state["global_step"])
            if time.perf_counter() - t_ckpt > 60 * tc.checkpoint_minutes:
                save(last)
                t_ckpt = time.perf_counter()
            if tc.max_minutes and state["wall_s"] > 60 * tc.max_minutes:
                stopped = True
                break
        if not stopped:
            state["epoch"] += 1
            state["step_in_epoch"] = 0
            v = validate(model, val_items, tc) if rank == 0 else {}
            if writer is not None:
                for k, val in v.items():
                    writer.add_scalar(f"val/{k}", val, state["global_step"])
                writer.flush()
            if rank == 0 and v:
                tqdm.write(f"epoch {state['epoch']}: " + ", ".join(f"{k} {x:.4f}" for k, x in v.items()))
                if v["val_mse"] < state.get("best_val_mse", float("inf")):
                    state["best_val_mse"], state["best_epoch"] = float(v["val_mse"]), int(state["epoch"])
                    save(out / "best.pt")
        save(last)
        t_ckpt = time.perf_counter()
    bar.close()
    if writer is not None:
        writer.close()
    final = out / "final.pt"
    if rank == 0:
        save(final)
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

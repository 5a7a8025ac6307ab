"""(Re)train the non-traversability branch of a trained checkpoint, alone.

    python -m traversability.train_nontrav --init outputs/metaverse/meta/final.pt --data data/sim \\
        --out outputs/metaverse/meta_nt.pt --minutes 10

The branch (``nontrav_*`` parameters: its own pillar net, 3x3 convolution and linear layer) shares
no parameter with the cost branch, so training it by its own objective -- the stratified PU loss
of :func:`traversability.model.loss.stratified_nnpu_loss` on plain frames of the checkpoint's training split,
every other weight frozen -- leaves the cost maps exactly as they were. Used when the branch's
inputs change, or to train it apart from MAML (docs/METAVERSE.md). The result is written
atomically as a checkpoint of the same kind and preset, with a ``nontrav`` record in its
training config.
"""
from __future__ import annotations

import argparse
import dataclasses
import time
from pathlib import Path
from typing import Sequence

import numpy as np
import torch
from tqdm import tqdm

from .augment import AugmentConfig
from .windows import FrameDataset
from .model.batch import concat_batches
from .model.checkpoint import load_checkpoint, save_checkpoint
from .model.config import ModelConfig
from .model.network import MetaVerseNet
from .model.loss import nnpu_loss, stratified_nnpu_loss
from .model.pillars import cell_step
from .train_data import TaskSource, epoch_order, load_splits


def train_nontrav(init: str | Path, data: str | Path, out: str | Path, minutes: float = 10.0, max_steps: int = 0,
                  frames_per_step: int = 16, lr: float = 1e-3, prior: float = 0.9, seed: int = 0,
                  progress: bool = True, step_height: float | None = None, prior_tall: float = 0.4,
                  prior_flat: float = 0.995, rays: bool | None = None) -> Path:
    """Train the branch for ``minutes`` (or ``max_steps`` steps of ``frames_per_step`` frames).

    ``step_height`` [m] > 0: the stratified PU loss (:func:`stratified_nnpu_loss`), the cells
    standing at least that high above their local ground at class prior ``prior_tall``, the
    others at ``prior_flat`` (docs/METAVERSE.md); None: the model's ``nontrav_min_step``, the
    height below which its predict() calls a cell traversable; 0: one PU risk over every observed
    cell at ``prior`` (the branch shipped before the stratified loss).

    ``rays``: True gives the branch the ray evidence of :mod:`traversability.model.rays` (the
    checkpoint's config gets ``nontrav_rays``; the rest of the network is kept as it is), False
    takes it away, None keeps the checkpoint's choice. With rays the frames are augmented by the
    mirror ``y -> -y`` only: a rotation or shift about the vehicle would move the sensor the rays
    start from.
    """
    model, payload = load_checkpoint(init)
    if rays is not None and rays != model.cfg.nontrav_rays:
        model = with_config(model, dataclasses.replace(model.cfg, nontrav_rays=rays))
    augment = AugmentConfig(max_yaw=0.0, max_shift=0.0) if model.cfg.nontrav_rays else AugmentConfig()
    step_height = model.cfg.nontrav_min_step if step_height is None else step_height
    split = payload["train_config"].get("split", {})
    splits = load_splits(data, int(payload["train_config"].get("config", {}).get("split_seed", 0)))
    if split and split.get("train") != splits.names["train"]:
        raise ValueError(f"{data}: its split differs from the one {init} was trained on")
    with torch.random.fork_rng():
        torch.manual_seed(seed)
        for n, p in model.named_parameters():
            p.requires_grad_(n.startswith("nontrav_"))
            if n.startswith("nontrav_"):  # fresh weights: the branch's inputs may have changed
                if p.ndim > 1:
                    torch.nn.init.kaiming_uniform_(p, a=5 ** 0.5)
                elif n.endswith("bias"):
                    torch.nn.init.zeros_(p)
    params = [p for p in model.parameters() if p.requires_grad]
    opt = torch.optim.Adam(params, lr=lr)
    src = TaskSource(FrameDataset(splits.train, model.cfg.grid, augment), model.cfg,
                     payload["normaliser"], seed)
    order = epoch_order(len(src), seed, 0)
    t0, step, losses = time.perf_counter(), 0, []
    bar = tqdm(desc="non-traversability branch", unit="step", disable=not progress)
    while (not max_steps or step < max_steps) and time.perf_counter() - t0 < 60 * minutes:
        idx = order[(step * frames_per_step) % len(order):][:frames_per_step]
        b = concat_batches([src[int(i)] for i in idx], model.cfg)
        opt.zero_grad(set_to_none=True)
        logit = model.nontrav_logits(b.pillars)
        if step_height > 0:
            loss = stratified_nnpu_loss(logit, b.mask, b.pillars.occupied, cell_step(b.pillars, model.cfg.grid.shape),
                                        step_height, prior_tall, prior_flat)
        else:
            loss = nnpu_loss(logit, b.mask, b.pillars.occupied, prior)
        if not torch.isfinite(loss):
            raise FloatingPointError("train_nontrav: non-finite loss")
        loss.backward()
        opt.step()
        losses.append(float(loss.detach()))
        step += 1
        bar.update(1)
        bar.set_postfix(loss=f"{np.mean(losses[-20:]):.4f}")
    bar.close()
    for p in model.parameters():
        p.requires_grad_(True)
    tc = dict(payload["train_config"])
    tc["nontrav"] = {"init": str(init), "run": str(Path(init).parent), "steps": step, "minutes": (time.perf_counter() - t0) / 60,
                     "frames_per_step": frames_per_step, "lr": lr, "prior": prior, "seed": seed,
                     "step_height": step_height, "prior_tall": prior_tall, "prior_flat": prior_flat,
                     "rays": model.cfg.nontrav_rays,
                     "final_loss": float(np.mean(losses[-20:])) if losses else None}
    return save_checkpoint(out, model, kind=payload["kind"], preset=payload["preset"],
                           normaliser=payload["normaliser"], train_config=tc,
                           extra={"progress": payload["extra"].get("progress", {})})


def with_config(model: MetaVerseNet, cfg: ModelConfig) -> MetaVerseNet:
    """A network of ``cfg`` carrying every weight of ``model`` whose shape it shares (the
    non-traversability branch's convolution is new where the ray evidence comes or goes)."""
    new = MetaVerseNet(cfg)
    mine = new.state_dict()
    kept = {k: v for k, v in model.state_dict().items() if k in mine and mine[k].shape == v.shape}
    new.load_state_dict(kept, strict=False)
    return new


def copy_branch(init: str | Path, source: str | Path, out: str | Path) -> Path:
    """``init`` with the non-traversability branch of ``source`` (same preset). The branch depends
    on no other weight, so a branch trained once serves every checkpoint of its preset."""
    model, payload = load_checkpoint(init)
    src, src_payload = load_checkpoint(source, preset=payload["preset"])
    if (src.cfg.nontrav_rays, src.cfg.sensor_origin) != (model.cfg.nontrav_rays, model.cfg.sensor_origin):
        model = with_config(model, dataclasses.replace(model.cfg, nontrav_rays=src.cfg.nontrav_rays,
                                                       sensor_origin=src.cfg.sensor_origin))
    with torch.no_grad():
        theirs = dict(src.named_parameters())
        for n, p in model.named_parameters():
            if n.startswith("nontrav_"):
                p.copy_(theirs[n])
    tc = dict(payload["train_config"])
    tc["nontrav"] = {**src_payload["train_config"].get("nontrav", {}), "copied_from": str(source),
                     "run": str(Path(init).parent)}
    return save_checkpoint(out, model, kind=payload["kind"], preset=payload["preset"],
                           normaliser=payload["normaliser"], train_config=tc,
                           extra={"progress": payload["extra"].get("progress", {})})


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m traversability.train_nontrav", description=__doc__.split("\n\n")[0])
    ap.add_argument("--init", required=True, help="checkpoint whose branch is retrained")
    ap.add_argument("--data", required=True)
    ap.add_argument("--out", required=True, help="output checkpoint path")
    ap.add_argument("--minutes", type=float, default=10.0)
    ap.add_argument("--max-steps", type=int, default=0)
    ap.add_argument("--frames-per-step", type=int, default=16)
    ap.add_argument("--lr", type=float, default=1e-3)
    ap.add_argument("--step-height", type=float, default=None, metavar="M",
                    help="stratified PU: cells standing this high [m] above their local ground apart "
                         "(default: the model's nontrav_min_step); 0: one PU risk")
    ap.add_argument("--prior-tall", type=float, default=0.4, help="PU class prior of the tall cells")
    ap.add_argument("--prior-flat", type=float, default=0.995, help="PU class prior of the flat cells")
    ap.add_argument("--prior", type=float, default=0.9, help="PU class prior of every cell (--step-height 0)")
    ap.add_argument("--rays", choices=("on", "off"), default=None,
                    help="give the branch the ray evidence (permeability, opacity) or take it away "
                         "(default: as the checkpoint has it)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=0)
    ap.add_argument("--no-progress", action="store_true")
    ap.add_argument("--copy-branch-from", default=None, metavar="CKPT",
                    help="no training: copy the branch of CKPT (e.g. one trained from another checkpoint)")
    a = ap.parse_args(argv)
    if a.copy_branch_from:
        print(copy_branch(a.init, a.copy_branch_from, a.out))
        return 0
    if a.threads:
        torch.set_num_threads(a.threads)
    print(train_nontrav(a.init, a.data, a.out, a.minutes, a.max_steps, a.frames_per_step, a.lr, a.prior, a.seed,
                        not a.no_progress, a.step_height, a.prior_tall, a.prior_flat,
                        None if a.rays is None else a.rays == "on"))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

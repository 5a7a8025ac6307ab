"""MAML for METAVerse (metaverse.tex eq. 4, Algorithm 1).

A task is one local trajectory segment: its meta-train window tau(t-M, t) and meta-eval window
tau(t, t+K). Per task the parameters are adapted by :func:`traversability.adapt.adapt` (``N_A``
steps at ``alpha``) on the meta-train window, and the adapted parameters' loss on the meta-eval
window is the task loss; the meta-gradient is the mean of the task losses' gradients with respect
to the initial parameters, applied by Adam at ``beta`` (:class:`torch.optim.Adam` in the caller).

Which function is which loop: the **outer loop** (meta-update) is :func:`meta_step` (one Adam step
of the initial weights) with :func:`meta_gradient` (its gradient over the tasks); the **inner loop**
(adaptation) is :func:`traversability.adapt.adapt`, which :func:`task_loss` runs per task.

* **Second order** (default): the task loss is differentiated through the inner steps with
  ``torch.func.grad`` nested in ``torch.func.grad``.
* **First order** (``first_order=True``): the gradient of the meta-eval loss at the adapted
  parameters stands in for the meta-gradient (Finn et al. 2017, Sec. 5.2).
* **Anchor** (``MetaConfig.anchor`` > 0, ours; 0 is Algorithm 1): ``anchor`` x the meta-eval loss
  of the *unadapted* parameters is added to each task loss. Eq. 4 alone never asks the initial
  weights to be good on their own; on our data it drifted to weights whose unadapted loss grew
  tenfold while three inner steps still rescued the adapted one (docs/METAVERSE.md), which ruins the
  map before the first adaptation and Table II's unadapted row.

Tasks are processed one after another (``vmap`` over tasks is ruled out: the pillar scatter-max has
no batching rule), so memory grows with one task, not N. Under ``torch.distributed`` every rank
runs its own share of the tasks and the meta-gradients are all-reduced here (DDP's hooks never
see a functional inner loop).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import torch
import torch.distributed as dist
from torch.func import grad

from .adapt import Params, adapt, frame_loss, parameters_of
from .model.batch import FrameBatch
from .model.loss import LossConfig
from .model.network import MetaVerseNet


@dataclass(frozen=True)
class MetaConfig:
    inner_steps: int = 3  # N_A
    inner_lr: float = 1e-4  # alpha
    first_order: bool = False  # first-order MAML instead of second order
    scope: str = "all"  # adapted parameters in the inner loop: "all" (paper) or "head"
    grad_clip: float = 0.0  # max L2 norm of an inner step's gradient; 0 = off (the paper's plain SGD)
    anchor: float = 0.0  # weight of the unadapted meta-eval loss added to each task loss; 0 = off (paper)

    def __post_init__(self) -> None:
        if self.inner_steps < 0:
            raise ValueError(f"MetaConfig.inner_steps must be >= 0, got {self.inner_steps}")
        if not self.inner_lr >= 0:
            raise ValueError(f"MetaConfig.inner_lr must be >= 0, got {self.inner_lr}")


@dataclass
class MetaStepStats:
    query_loss: float  # mean meta-eval loss after adaptation over this rank's tasks
    support_loss: float  # mean meta-train loss before adaptation
    tasks: int


def all_reduce_sum(tensors: Sequence[torch.Tensor]) -> list[torch.Tensor]:
    """Sum each tensor over the ranks in one flat all-reduce (the gradients of a functional inner
    loop, or of the baseline's plain backward); returns new tensors of the same shapes."""
    flat = torch.cat([t.reshape(-1) for t in tensors])
    dist.all_reduce(flat)
    out, off = [], 0
    for t in tensors:
        out.append(flat[off:off + t.numel()].view_as(t).clone())
        off += t.numel()
    return out


def task_loss(model: MetaVerseNet, params: Params, support: FrameBatch, query: FrameBatch, cfg: MetaConfig,
              loss_cfg: LossConfig, create_graph: bool) -> torch.Tensor:
    """Eq. 4's inner objective for one task: loss on ``query`` after adapting on ``support``."""
    fast = adapt(model, params, support, cfg.inner_steps, cfg.inner_lr, cfg.scope, loss_cfg, create_graph,
                 grad_clip=cfg.grad_clip)
    return frame_loss(model, fast, query, loss_cfg, nontrav=True)


def meta_gradient(model: MetaVerseNet, tasks: Sequence[tuple[FrameBatch, FrameBatch]], cfg: MetaConfig,
                  loss_cfg: LossConfig = LossConfig()) -> tuple[Params, MetaStepStats]:
    """Mean meta-gradient over ``tasks`` (this rank's), all-reduced over ranks when distributed."""
    params = {n: p.detach() for n, p in parameters_of(model).items()}
    total = {n: torch.zeros_like(p) for n, p in params.items()}
    q_sum, s_sum = 0.0, 0.0
    for support, query in tasks:
        first: list[float] = []  # the support loss before adaptation, for the logs
        if cfg.first_order:
            fast = adapt(model, params, support, cfg.inner_steps, cfg.inner_lr, cfg.scope, loss_cfg, False,
                         on_step=lambda k, loss: first.append(loss) if k == 0 else None, grad_clip=cfg.grad_clip)

            def f(p: Params) -> tuple[torch.Tensor, torch.Tensor]:
                loss = frame_loss(model, p, query, loss_cfg, nontrav=True)
                return loss, loss.detach()
            g, q = grad(f, has_aux=True)(fast)
            if cfg.anchor > 0:
                g0 = grad(lambda p: frame_loss(model, p, query, loss_cfg, nontrav=False))(params)
                g = {n: g[n] + cfg.anchor * g0[n] for n in g}
        else:
            def f(p: Params) -> tuple[torch.Tensor, torch.Tensor]:
                loss = task_loss(model, p, support, query, cfg, loss_cfg, create_graph=True)
                if cfg.anchor > 0:
                    loss = loss + cfg.anchor * frame_loss(model, p, query, loss_cfg, nontrav=False)
                return loss, loss.detach()
            g, q = grad(f, has_aux=True)(params)
        if not first:
            with torch.no_grad():
                first.append(float(frame_loss(model, params, support, loss_cfg, loss_cfg.inner_nontrav)))
        s_sum += first[0]
        if not torch.isfinite(q):
            raise FloatingPointError("meta_gradient: non-finite meta-eval loss")
        q_sum += float(q)
        for n in total:
            total[n] += g[n]
    stats = torch.tensor([q_sum, s_sum, float(len(tasks))])
    if dist.is_available() and dist.is_initialized():
        total = dict(zip(total, all_reduce_sum(list(total.values()))))
        dist.all_reduce(stats)
    count = max(float(stats[2]), 1.0)
    mean = {n: t / count for n, t in total.items()}
    return mean, MetaStepStats(float(stats[0]) / count, float(stats[1]) / count, int(stats[2]))


def meta_step(model: MetaVerseNet, optimizer: torch.optim.Optimizer, tasks: Sequence[tuple[FrameBatch, FrameBatch]],
              cfg: MetaConfig, loss_cfg: LossConfig = LossConfig(), grad_clip: float = 0.0) -> MetaStepStats:
    """One outer update (Algorithm 1's last line) with ``optimizer`` (Adam at beta in the paper);
    ``grad_clip`` > 0 bounds the meta-gradient's L2 norm first (ours: the label tails make eq. 3
    spiky)."""
    g, stats = meta_gradient(model, tasks, cfg, loss_cfg)
    optimizer.zero_grad(set_to_none=True)
    for n, p in model.named_parameters():
        p.grad = g[n].clone()
    if grad_clip > 0:
        torch.nn.utils.clip_grad_norm_(model.parameters(), grad_clip)
    optimizer.step()
    return stats

"""The inner loop of METAVerse (metaverse.tex eq. 4, Algorithm 1's inner loop, Sec. III-B):
from given weights, ``N_A`` plain gradient steps at rate ``alpha`` on eq. 3 over labelled frames of
the last M seconds, returning adapted weights. Pure: the weights passed in are not modified.

Meta-training differentiates through it (``create_graph=True``: second order, through
``torch.func.grad``); Table II's third column, Fig. 4a and the online worker call it without.

Scopes: ``"all"`` (the paper: every parameter is adapted) or ``"head"`` (only the per-cell MLP
head: cheaper on the vehicle, and the U-Net's features stay those meta-learned).
"""
from __future__ import annotations

from typing import Callable

import torch
from torch.func import functional_call, grad

from .model.batch import FrameBatch
from .model.loss import LossConfig, gaussian_nll, nnpu_loss
from .model.network import MetaVerseNet

SCOPES = ("all", "head")
Params = dict[str, torch.Tensor]


def adapted_names(model: MetaVerseNet, scope: str) -> list[str]:
    """Names of the parameters a scope adapts."""
    if scope not in SCOPES:
        raise ValueError(f"adaptation scope must be one of {SCOPES}, got {scope!r}")
    names = [n for n, _ in model.named_parameters()]
    return names if scope == "all" else [n for n in names if n.startswith("head_")]


def _fixed_dense(model: MetaVerseNet, params: Params, batch: FrameBatch, scope: str, loss_cfg: LossConfig,
                 create_graph: bool) -> torch.Tensor | None:
    """The U-Net features, computed once, when the inner loop adapts the head alone (they do not
    change across its steps); None otherwise."""
    if scope != "head" or create_graph or loss_cfg.inner_nontrav:
        return None
    def sub(name: str) -> Params:
        return {k[len(name) + 1:]: v for k, v in params.items() if k.startswith(name + ".")}

    context = "unet" if model.cfg.context == "unet" else "pointwise"  # the point-wise baseline's per-cell MLP
    with torch.no_grad():
        pillars = functional_call(model.pillar_net, sub("pillar_net"), (batch.pillars,))
        return functional_call(getattr(model, context), sub(context), (pillars,))


def parameters_of(model: MetaVerseNet) -> Params:
    """The model's parameters as a name -> tensor dict (shared storage, no copy)."""
    return dict(model.named_parameters())


def frame_loss(model: MetaVerseNet, params: Params, batch: FrameBatch, loss_cfg: LossConfig,
               nontrav: bool, dense: torch.Tensor | None = None) -> torch.Tensor:
    """Eq. 3 on the batch's labelled cells (+ the weighted PU term if ``nontrav``) under ``params``;
    ``dense``: precomputed U-Net features (head-only adaptation)."""
    buffers = dict(model.named_buffers())
    use_nt = nontrav and loss_cfg.nontrav_weight > 0
    mu, sigma, nt = functional_call(model, {**params, **buffers}, (batch.pillars, batch.speed),
                                    {"dense": dense, "with_nontrav": use_nt})
    loss = gaussian_nll(mu, sigma, batch.cost, batch.mask, loss_cfg.nll_beta)
    if use_nt:
        loss = loss + loss_cfg.nontrav_weight * nnpu_loss(nt, batch.mask, batch.pillars.occupied, loss_cfg.prior)
    return loss


def adapt(model: MetaVerseNet, params: Params, batch: FrameBatch, steps: int, lr: float, scope: str = "all",
          loss_cfg: LossConfig = LossConfig(), create_graph: bool = False,
          on_step: Callable[[int, float], None] | None = None, grad_clip: float = 0.0) -> Params:
    """``steps`` SGD steps of rate ``lr`` on ``batch`` from ``params``; returns new params (all names).

    ``grad_clip`` > 0 scales each step's gradient down to at most that L2 norm (over the adapted
    parameters; differentiable, so MAML sees it). Without it, first-order MAML on our data drifted
    to initial weights with a loss of ~50 whose 500-900-norm gradients made three inner steps a
    jump to usable weights (docs/METAVERSE.md).

    ``create_graph=False`` detaches the result from ``params`` (first-order use and inference);
    ``True`` keeps the graph for second-order MAML. ``on_step(k, loss)`` sees each step's loss.
    A non-finite inner loss raises ``FloatingPointError`` (the caller keeps its last good weights).
    """
    if steps < 0 or not lr >= 0:
        raise ValueError(f"adapt: steps must be >= 0 and lr >= 0, got {steps}, {lr}")
    names = adapted_names(model, scope)
    fixed = {n: (p if create_graph else p.detach()) for n, p in params.items() if n not in names}
    fast = {n: (params[n] if create_graph else params[n].detach()) for n in names}

    dense = _fixed_dense(model, params, batch, scope, loss_cfg, create_graph)

    def inner(fast_p: Params) -> torch.Tensor:
        return frame_loss(model, {**fixed, **fast_p}, batch, loss_cfg, loss_cfg.inner_nontrav, dense)

    for k in range(steps):
        if create_graph:
            g, loss = grad(inner, has_aux=False)(fast), None
        else:
            with torch.enable_grad():
                leaf = {n: p.detach().requires_grad_(True) for n, p in fast.items()}
                loss = inner(leaf)
                gs = torch.autograd.grad(loss, list(leaf.values()), allow_unused=True)
            g = {n: (gi if gi is not None else torch.zeros_like(leaf[n])) for n, gi in zip(leaf, gs)}
        if loss is not None:
            if not torch.isfinite(loss):
                raise FloatingPointError(f"adapt: non-finite inner loss at step {k}")
            if on_step is not None:
                on_step(k, float(loss.detach()))
        if grad_clip > 0:
            norm = torch.sqrt(sum((g[n] ** 2).sum() for n in names))
            factor = torch.clamp(grad_clip / (norm + 1e-12), max=1.0)
            g = {n: g[n] * factor for n in names}
        fast = {n: fast[n] - lr * g[n] for n in names}
        if not create_graph:
            fast = {n: p.detach() for n, p in fast.items()}
    return {**fixed, **fast}


def adapt_model(model: MetaVerseNet, batch: FrameBatch, steps: int, lr: float, scope: str = "all",
                loss_cfg: LossConfig = LossConfig()) -> MetaVerseNet:
    """A copy of ``model`` with adapted weights (convenience for evaluation and examples)."""
    import copy

    new = adapt(model, parameters_of(model), batch, steps, lr, scope, loss_cfg)
    out = copy.deepcopy(model)
    with torch.no_grad():
        for n, p in out.named_parameters():
            p.copy_(new[n])
    return out

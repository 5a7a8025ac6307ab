"""Training losses: eq. 3 on labelled cells, and positive-unlabelled learning of non-traversability.

``gaussian_nll`` is eq. 3, ``1/2 (log sigma_i + (mu_i - c_i)^2 / sigma_i)``, restricted to labelled
cells (the vehicle drove there) and averaged over them (the paper sums; a mean keeps one learning
rate right for windows with few or many driven cells).

With ``LossConfig.nll_beta`` = beta > 0 each cell's term is weighted by ``sigma_i^beta`` (held
constant for the gradient), the beta-NLL of Seitzer et al. (2022, "On the Pitfalls of
Heteroscedastic Uncertainty Estimation with Probabilistic Neural Networks", arXiv 2203.09168).
Eq. 3 alone divides each cell's pull on mu by its own sigma: cells the network finds hard (the
bumps, whose costs are large and scattered) get a large sigma and then move mu less. At beta = 1
the pull on mu is the squared error's,
``(mu_i - c_i)``, while sigma keeps eq. 3's optimum ``(mu_i - c_i)^2``. The weights are divided by
their mean over the labelled cells, so the loss keeps eq. 3's scale (the learning rates, the
gradient clips and the PU term's weight mean what they meant). beta = 0 is eq. 3 exactly and the
default: on our labels beta = 1 trained no better map than eq. 3 (docs/METAVERSE.md).

``nnpu_loss`` is the non-negative PU risk of Kiryo et al. (2017) with the logistic loss (the
sigmoid loss saturates: a net that starts by calling everything traversable never recovers), the recipe
behind ScaTE (Seo et al., 2023): cells the vehicle drove are *positive* (traversable), cells the
LiDAR observed but the vehicle never drove are *unlabelled*, a mix of traversable ground (prior
``prior``) and non-traversable bodies. The network's ``nontrav`` output is the logit of the
negative class.

``stratified_nnpu_loss`` splits the observed cells by a geometric prior before the PU risk
(after LeSTA's use of step height, Seo et al. 2024): a cell whose highest point stands less than
``step_height`` above the local ground (:func:`traversability.model.pillars.cell_step`) can hardly
hold a rock or a trunk, one above it may be either an obstacle or vegetation the vehicle drives
through. Each stratum gets its own nnPU risk with its own class prior, and the two are added, so
the few tall cells (about 1 % of the observed ones) weigh as much as the many flat ones and the
decision between stems and rocks is learned from the tall cells the vehicle drove (vegetation)
against the tall ones it never drove.
"""
from __future__ import annotations

from dataclasses import dataclass

import torch


@dataclass(frozen=True)
class LossConfig:
    nontrav_weight: float = 1.0  # weight of the PU term beside eq. 3 (outer loss / baseline loss)
    prior: float = 0.9  # share of traversable cells assumed among observed, never-driven cells
    inner_nontrav: bool = False  # include the PU term in MAML's inner loop / online adaptation
    nll_beta: float = 0.0  # beta-NLL exponent on eq. 3's sigma, in [0, 1]; 0 = eq. 3 (the paper)

    def __post_init__(self) -> None:
        if not 0.0 < self.prior < 1.0:
            raise ValueError(f"LossConfig.prior must be in (0, 1), got {self.prior}")
        if not self.nontrav_weight >= 0:
            raise ValueError(f"LossConfig.nontrav_weight must be >= 0, got {self.nontrav_weight}")
        if not 0.0 <= self.nll_beta <= 1.0:
            raise ValueError(f"LossConfig.nll_beta must be in [0, 1], got {self.nll_beta}")

    @classmethod
    def of_checkpoint(cls, train_config: dict | None) -> "LossConfig":
        """The eq. 3 variant a checkpoint was trained with (``train_config['config']['nll_beta']``,
        0 where not recorded), for adapting it with the loss it was meta-trained to adapt by."""
        tc = (train_config or {}).get("config", {})
        return cls(nll_beta=float(tc.get("nll_beta", 0.0)))


def gaussian_nll(mu: torch.Tensor, sigma: torch.Tensor, cost: torch.Tensor, mask: torch.Tensor,
                 beta: float = 0.0) -> torch.Tensor:
    """Eq. 3 averaged over labelled cells ``mask``; unlabelled cells contribute nothing (not even
    their gradient). An all-unlabelled batch gives 0 (connected to the graph). ``beta`` > 0: the
    beta-NLL weighting of the module docstring (mean-normalised ``sigma^beta``, no gradient)."""
    m = mask.to(torch.bool)
    n = m.sum()
    if int(n) == 0:
        return (mu * 0.0).sum() + (sigma * 0.0).sum()
    mu_m, s_m, c_m = mu[m], sigma[m], cost[m]
    term = 0.5 * (torch.log(s_m) + (mu_m - c_m) ** 2 / s_m)
    if beta > 0:
        w = s_m.detach() ** beta
        term = term * (w / w.mean())
    return term.sum() / n


def nnpu_loss(nontrav_logit: torch.Tensor, positive: torch.Tensor, observed: torch.Tensor,
              prior: float) -> torch.Tensor:
    """Non-negative PU risk ``prior R_p^+ + max(0, R_u^- - prior R_p^-)`` with the logistic loss,
    and Kiryo et al.'s (2017, Alg. 1, gamma = 1, beta = 0) reversed step where the second term is
    negative (the returned value is then ``-(R_u^- - prior R_p^-)``).

    ``positive``: driven cells; unlabelled cells are ``observed & ~positive``. The traversability
    score is ``g = -nontrav_logit``; the loss of class y at score g is ``softplus(-y g)``.
    """
    g = -nontrav_logit
    p = positive.to(torch.bool)
    u = observed.to(torch.bool) & ~p
    zero = (g * 0.0).sum()
    if int(p.sum()) == 0 or int(u.sum()) == 0:
        return zero
    sp = torch.nn.functional.softplus
    r_p_pos = sp(-g[p]).mean()  # positives called negative
    r_p_neg = sp(g[p]).mean()  # positives taken as negatives
    r_u_neg = sp(g[u]).mean()  # unlabelled taken as negatives
    r_neg = r_u_neg - prior * r_p_neg  # estimated risk of the negatives, >= 0 in expectation
    # Kiryo et al.'s step: when the estimate turns negative (the net is over-fitting the positives,
    # e.g. scoring unlabelled ground just below driven ground), descend on -r_neg instead, which
    # pushes the unlabelled scores back down; a plain clamp would leave that solution flat.
    return torch.where(r_neg >= 0, prior * r_p_pos + r_neg, -r_neg)


def stratified_nnpu_loss(nontrav_logit: torch.Tensor, positive: torch.Tensor, observed: torch.Tensor,
                         step: torch.Tensor, step_height: float, prior_tall: float,
                         prior_flat: float) -> torch.Tensor:
    """:func:`nnpu_loss` per geometric stratum, summed: cells with ``step >= step_height`` [m]
    (``step``: ``(B, H, W)`` highest point above the local ground, :func:`cell_step`) at class
    prior ``prior_tall``, the other observed cells at ``prior_flat``. A stratum without positive
    or unlabelled cells adds zero."""
    for name, v in (("prior_tall", prior_tall), ("prior_flat", prior_flat)):
        if not 0.0 < v < 1.0:
            raise ValueError(f"stratified_nnpu_loss: {name} must be in (0, 1), got {v}")
    tall = step >= step_height
    obs = observed.to(torch.bool)
    return (nnpu_loss(nontrav_logit, positive & tall, obs & tall, prior_tall)
            + nnpu_loss(nontrav_logit, positive & ~tall, obs & ~tall, prior_flat))

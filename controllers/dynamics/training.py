"""Training of the probabilistic ensemble from 10 Hz planar sequences.

``train_ensemble(sequences, config, generator)`` takes a list of ``(states (T, 4), actions
(T, 2))`` arrays (``states = [x m, y m, yaw rad, v m/s]`` in any fixed world frame,
``actions[t]`` applied at ``states[t]``), splits *by sequence* into train / held-out, fits the
ensemble by Gaussian NLL (each member on its own bootstrap of the training transitions, PETS)
and reports held-out NLL plus one-step and open-loop (``eval_horizon`` steps, member-mean
trajectory) position errors against the kinematic bicycle (controllers/dynamics/evaluation.py).
Weights on disk: controllers/dynamics/checkpoint.py; the CLI: controllers/dynamics/train.py.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Optional

import torch
from tqdm import tqdm

from controllers.dynamics.bicycle import BicycleConfig, KinematicBicycle
from controllers.dynamics.ensemble import EnsembleConfig, ProbabilisticEnsemble
from controllers.dynamics.evaluation import open_loop_errors
from controllers.dynamics.transitions import check_sequences, make_transitions

LOG2PI = math.log(2.0 * math.pi)


@dataclass(frozen=True)
class TrainConfig:
    """Settings of :func:`train_ensemble` (epochs, batches, Adam, held-out split, evaluation)."""

    ensemble: EnsembleConfig = field(default_factory=EnsembleConfig)
    bicycle: BicycleConfig = field(default_factory=BicycleConfig)  # baseline for the report
    epochs: int = 40  # passes over the training transitions
    batch_size: int = 256  # transitions per member per gradient step
    lr: float = 1e-3  # Adam learning rate
    weight_decay: float = 1e-5  # L2 on weights (Adam weight_decay)
    logvar_bound_weight: float = 0.01  # weight of (sum max_lv - sum min_lv) in the loss
    val_fraction: float = 0.2  # fraction of *sequences* held out
    bootstrap: bool = True  # each member trains on its own resample with replacement
    eval_horizon: int = 40  # steps of the open-loop evaluation (4 s at 10 Hz)
    eval_stride: int = 10  # steps between open-loop start points
    progress: bool = True  # tqdm bar

    def __post_init__(self) -> None:
        for name in ("epochs", "batch_size", "eval_horizon", "eval_stride"):
            if not (isinstance(getattr(self, name), int) and getattr(self, name) >= 1):
                raise ValueError(f"TrainConfig.{name} must be an int >= 1, got {getattr(self, name)!r}")
        if not (math.isfinite(self.lr) and self.lr > 0):
            raise ValueError(f"TrainConfig.lr must be > 0, got {self.lr!r}")
        if not (0.0 < self.val_fraction < 1.0):
            raise ValueError(f"TrainConfig.val_fraction must be in (0, 1), got {self.val_fraction!r}")
        if abs(self.bicycle.dt - self.ensemble.dt) > 1e-9:
            raise ValueError("TrainConfig.bicycle.dt must equal TrainConfig.ensemble.dt")


@dataclass
class TrainReport:
    """What :func:`train_ensemble` measured on the held-out sequences."""

    n_train_sequences: int
    n_val_sequences: int
    n_train_transitions: int
    n_val_transitions: int
    val_nll_init: float  # held-out Gaussian NLL per dim (normalised outputs), before training
    val_nll: float  # same, after training
    one_step_pos_err_ensemble: float  # m, mean over held-out transitions (member-mean prediction)
    one_step_pos_err_bicycle: float  # m
    open_loop_final_pos_err_ensemble: float  # m, at step eval_horizon, mean over starts
    open_loop_final_pos_err_bicycle: float  # m
    open_loop_mean_pos_err_ensemble: float  # m, mean over the horizon and starts
    open_loop_mean_pos_err_bicycle: float  # m
    train_seconds: float  # s of wall time in the epochs


def gaussian_nll(mu: torch.Tensor, lv: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """Mean Gaussian NLL per dim: 0.5 (lv + (y - mu)^2 exp(-lv) + log 2 pi)."""
    return 0.5 * (lv + (y - mu) ** 2 * torch.exp(-lv) + LOG2PI).mean()


@torch.no_grad()
def _val_nll(model: ProbabilisticEnsemble, x: torch.Tensor, y: torch.Tensor) -> float:
    """Held-out NLL per dim of inputs ``x`` (N, 4H) and body-frame targets ``y`` (N, 4), every member."""
    E = model.config.n_members
    xn = model.normalise_inputs(x).unsqueeze(0).expand(E, -1, -1)
    mu, lv = model(xn)
    return float(gaussian_nll(mu, lv, ((y - model.out_mean) / model.out_std).unsqueeze(0)))


def _split(sequences, val_sequences, config: TrainConfig, g: torch.Generator) -> tuple[list, list]:
    """(train, held-out) sequences: ``val_sequences`` when given, else ``config.val_fraction`` of
    ``sequences`` held out at random (one ``randperm`` from ``g``)."""
    H = config.ensemble.history
    if val_sequences is None:
        check_sequences(sequences, H)
        n = len(sequences)
        order = torch.randperm(n, generator=g).tolist()
        n_val = min(max(1, round(config.val_fraction * n)), n - 1)
        return [sequences[i] for i in order[n_val:]], [sequences[i] for i in order[:n_val]]
    tr_seq, val_seq = list(sequences), list(val_sequences)
    if not tr_seq or not val_seq:
        raise ValueError("sequences and val_sequences must both be non-empty")
    check_sequences(tr_seq + val_seq, H)
    return tr_seq, val_seq


def _fit(model: ProbabilisticEnsemble, xn: torch.Tensor, yn: torch.Tensor, config: TrainConfig,
         g: torch.Generator) -> float:
    """Adam on the Gaussian NLL of normalised inputs ``xn`` (N, 4H) / targets ``yn`` (N, 4), each
    member on its own bootstrap (one ``randint`` from ``g``, then one ``rand`` per epoch for the
    shuffle); returns the wall seconds of the epochs."""
    E, N = config.ensemble.n_members, xn.shape[0]
    opt = torch.optim.Adam(model.parameters(), lr=config.lr, weight_decay=config.weight_decay)
    boot = (torch.randint(0, N, (E, N), generator=g) if config.bootstrap
            else torch.arange(N).expand(E, N).clone())
    steps = max(1, N // config.batch_size)
    t_start = time.perf_counter()
    bar = tqdm(range(config.epochs), desc="ensemble", disable=not config.progress, leave=False)
    for _ in bar:
        perm = boot.gather(1, torch.argsort(torch.rand(E, N, generator=g), dim=1))
        for k in range(steps):
            idx = perm[:, k * config.batch_size: (k + 1) * config.batch_size]
            mu, lv = model(xn[idx])
            loss = gaussian_nll(mu, lv, yn[idx]) + config.logvar_bound_weight * (
                model.max_logvar.sum() - model.min_logvar.sum()) / E
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
        bar.set_postfix(loss=float(loss.detach()))
    return time.perf_counter() - t_start


def train_ensemble(sequences, config: TrainConfig = TrainConfig(),
                   generator: Optional[torch.Generator] = None,
                   val_sequences=None) -> tuple[ProbabilisticEnsemble, TrainReport]:
    """Fit a ``ProbabilisticEnsemble`` to ``sequences``; all randomness from ``generator``.
    ``val_sequences`` given (e.g. held-out episodes): train on all of ``sequences`` and report on
    those; otherwise ``config.val_fraction`` of ``sequences`` is held out at random."""
    g = generator if generator is not None else torch.Generator().manual_seed(0)
    ec = config.ensemble
    tr_seq, val_seq = _split(sequences, val_sequences, config, g)
    x_tr, y_tr = make_transitions(tr_seq, ec.history, ec.dt)
    x_va, y_va = make_transitions(val_seq, ec.history, ec.dt)
    model = ProbabilisticEnsemble(ec, generator=g)
    model.set_normalisers(x_tr.mean(0), x_tr.std(0), y_tr.mean(0), y_tr.std(0))
    nll0 = _val_nll(model, x_va, y_va)
    xn = model.normalise_inputs(x_tr)
    yn = (y_tr - model.out_mean) / model.out_std
    secs = _fit(model, xn, yn, config, g)
    model.eval()
    errs = open_loop_errors(model, KinematicBicycle(config.bicycle), val_seq, config.eval_horizon,
                            config.eval_stride)
    report = TrainReport(len(tr_seq), len(val_seq), x_tr.shape[0], x_va.shape[0], nll0, _val_nll(model, x_va, y_va),
                         errs["one_e"], errs["one_b"], errs["final_e"], errs["final_b"], errs["mean_e"],
                         errs["mean_b"], secs)
    return model, report

"""Training and evaluation of the probabilistic ensemble from 10 Hz planar sequences.

``train_ensemble(sequences, config, generator)`` takes a list of ``(states (T, 4), actions
(T, 2))`` arrays (``states = [x m, y m, yaw rad, v m/s]`` in any fixed world frame,
``actions[t]`` applied at ``states[t]``), splits *by sequence* into train / held-out, fits the
ensemble by Gaussian NLL (each member on its own bootstrap of the training transitions, PETS)
and reports held-out NLL plus one-step and open-loop (``eval_horizon`` steps, member-mean
trajectory) position errors against the kinematic bicycle.  ``save_ensemble`` /
``load_ensemble`` persist a ``state_dict`` (``.pt``) and a JSON of the config (``.json``).
A CLI reading the project dataset can wrap ``train_ensemble``; the dataset reader lives in
``traversability/dataset.py`` (not yet available), so ``main`` accepts ``.npz`` files with
``states`` and ``actions`` arrays.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import tempfile
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Optional, Sequence

import numpy as np
import torch
from tqdm import tqdm

from controllers.dynamics.base import wrap_angle
from controllers.dynamics.bicycle import BicycleConfig, KinematicBicycle
from controllers.dynamics.ensemble import FEAT_DIM, EnsembleConfig, EnsembleHistory, ProbabilisticEnsemble

LOG2PI = math.log(2.0 * math.pi)


@dataclass(frozen=True)
class TrainConfig:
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
    train_seconds: float


def _check_sequences(sequences: Sequence[tuple[np.ndarray, np.ndarray]], H: int) -> None:
    if len(sequences) < 2:
        raise ValueError("sequences: need at least 2 sequences (train / held-out split is by sequence)")
    for i, (s, a) in enumerate(sequences):
        s, a = np.asarray(s), np.asarray(a)
        if s.ndim != 2 or s.shape[1] != 4 or a.shape != (s.shape[0], 2):
            raise ValueError(f"sequences[{i}]: expected states (T, 4) and actions (T, 2), got {s.shape}, {a.shape}")
        if not (np.isfinite(s).all() and np.isfinite(a).all()):
            raise ValueError(f"sequences[{i}] contains non-finite values")
        if s.shape[0] < H + 2:
            raise ValueError(f"sequences[{i}] is shorter than history + 2 = {H + 2} steps")


def _features(s: torch.Tensor, a: torch.Tensor, dt: float) -> torch.Tensor:
    """(T, 4) feature rows [v_j, omega_j, a_j0, a_j1]; omega_0 = omega_1 (no earlier yaw)."""
    om = wrap_angle(s[1:, 2] - s[:-1, 2]) / dt
    om = torch.cat((om[:1], om))
    return torch.stack((s[:, 3], om, a[:, 0], a[:, 1]), dim=1)


def _body_increment(s0: torch.Tensor, s1: torch.Tensor) -> torch.Tensor:
    dx, dy = s1[..., 0] - s0[..., 0], s1[..., 1] - s0[..., 1]
    c, sn = torch.cos(s0[..., 2]), torch.sin(s0[..., 2])
    return torch.stack((c * dx + sn * dy, -sn * dx + c * dy, wrap_angle(s1[..., 2] - s0[..., 2]),
                        s1[..., 3] - s0[..., 3]), dim=-1)


def make_transitions(sequences, H: int, dt: float) -> tuple[torch.Tensor, torch.Tensor]:
    """Inputs (N, 4H) and body-frame targets (N, 4) for every t in [H, T-2] of every sequence."""
    xs, ys = [], []
    for s, a in sequences:
        s = torch.as_tensor(np.asarray(s), dtype=torch.float64)
        a = torch.as_tensor(np.asarray(a), dtype=torch.float64)
        f = _features(s, a, dt)
        T = s.shape[0]
        idx = torch.arange(H, T - 1)
        win = torch.stack([f[idx - H + 1 + k] for k in range(H)], dim=1)  # (N, H, 4)
        xs.append(win.reshape(len(idx), -1))
        ys.append(_body_increment(s[idx], s[idx + 1]))
    return torch.cat(xs).float(), torch.cat(ys).float()


def gaussian_nll(mu: torch.Tensor, lv: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """Mean Gaussian NLL per dim: 0.5 (lv + (y - mu)^2 exp(-lv) + log 2 pi)."""
    return 0.5 * (lv + (y - mu) ** 2 * torch.exp(-lv) + LOG2PI).mean()


@torch.no_grad()
def _val_nll(model: ProbabilisticEnsemble, x: torch.Tensor, y: torch.Tensor) -> float:
    E = model.config.n_members
    xn = model.normalise_inputs(x).unsqueeze(0).expand(E, -1, -1)
    mu, lv = model(xn)
    return float(gaussian_nll(mu, lv, ((y - model.out_mean) / model.out_std).unsqueeze(0)))


@torch.no_grad()
def open_loop_errors(model: ProbabilisticEnsemble, bicycle: KinematicBicycle, sequences,
                     horizon: int, stride: int) -> dict[str, float]:
    """One-step and ``horizon``-step position errors (m), ensemble member-mean vs bicycle."""
    H, E, dt = model.config.history, model.config.n_members, model.config.dt
    starts, pasts, acts, truth = [], [], [], []
    one_e, one_b = [], []
    for s, a in sequences:
        s = torch.as_tensor(np.asarray(s), dtype=torch.float32)
        a = torch.as_tensor(np.asarray(a), dtype=torch.float32)
        f = _features(s, a, dt)
        for t0 in range(H, s.shape[0] - horizon - 1 + 1, stride):
            starts.append(torch.stack((f[t0, 0], f[t0, 1])))
            pasts.append(f[t0 - H + 1: t0])
            acts.append(a[t0: t0 + horizon])
            rel = s[t0: t0 + horizon + 1]
            c, sn = torch.cos(rel[0, 2]), torch.sin(rel[0, 2])
            d = rel[:, :2] - rel[0, :2]
            truth.append(torch.stack((c * d[:, 0] + sn * d[:, 1], -sn * d[:, 0] + c * d[:, 1]), dim=1)[1:])
    if not starts:
        raise ValueError(f"held-out sequences are shorter than history + eval_horizon = {H + horizon} steps")
    st, pa, ac, tr = torch.stack(starts), torch.stack(pasts), torch.stack(acts), torch.stack(truth)
    N = st.shape[0]
    # ensemble: every member on every start, deterministic means (member k // N)
    state = torch.zeros(E * N, 4)
    state[:, 3] = st[:, 0].repeat(E)
    hist = EnsembleHistory(pa.repeat(E, 1, 1), st[:, 1].repeat(E), None)
    b_state = torch.zeros(N, 4)
    b_state[:, 3] = st[:, 0]
    pe, pb = [], []
    for t in range(horizon):
        state, hist = model.step_with(state, ac[:, t].repeat(E, 1), hist, ts1=False, sample=False)
        b_state, _ = bicycle.step(b_state, ac[:, t])
        pe.append(state[:, :2].view(E, N, 2).mean(0))
        pb.append(b_state[:, :2])
    pe, pb = torch.stack(pe, 1), torch.stack(pb, 1)
    err_e = (pe - tr).norm(dim=-1)
    err_b = (pb - tr).norm(dim=-1)
    return {"one_e": float(err_e[:, 0].mean()), "one_b": float(err_b[:, 0].mean()),
            "final_e": float(err_e[:, -1].mean()), "final_b": float(err_b[:, -1].mean()),
            "mean_e": float(err_e.mean()), "mean_b": float(err_b.mean())}


def train_ensemble(sequences, config: TrainConfig = TrainConfig(),
                   generator: Optional[torch.Generator] = None) -> tuple[ProbabilisticEnsemble, TrainReport]:
    """Fit a ``ProbabilisticEnsemble`` to ``sequences``; all randomness from ``generator``."""
    g = generator if generator is not None else torch.Generator().manual_seed(0)
    ec = config.ensemble
    _check_sequences(sequences, ec.history)
    n = len(sequences)
    order = torch.randperm(n, generator=g).tolist()
    n_val = min(max(1, round(config.val_fraction * n)), n - 1)
    val_seq = [sequences[i] for i in order[:n_val]]
    tr_seq = [sequences[i] for i in order[n_val:]]
    x_tr, y_tr = make_transitions(tr_seq, ec.history, ec.dt)
    x_va, y_va = make_transitions(val_seq, ec.history, ec.dt)
    model = ProbabilisticEnsemble(ec, generator=g)
    model.set_normalisers(x_tr.mean(0), x_tr.std(0), y_tr.mean(0), y_tr.std(0))
    nll0 = _val_nll(model, x_va, y_va)
    xn = model.normalise_inputs(x_tr)
    yn = (y_tr - model.out_mean) / model.out_std
    E, N = ec.n_members, x_tr.shape[0]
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
    secs = time.perf_counter() - t_start
    model.eval()
    errs = open_loop_errors(model, KinematicBicycle(config.bicycle), val_seq, config.eval_horizon,
                            config.eval_stride)
    report = TrainReport(len(tr_seq), len(val_seq), N, x_va.shape[0], nll0, _val_nll(model, x_va, y_va),
                         errs["one_e"], errs["one_b"], errs["final_e"], errs["final_b"], errs["mean_e"],
                         errs["mean_b"], secs)
    return model, report


def _atomic_write(path: Path, write) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name + ".", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as fh:
            write(fh)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def save_ensemble(model: ProbabilisticEnsemble, path: str | os.PathLike) -> tuple[Path, Path]:
    """Write ``<path>.pt`` (state_dict incl. normalisers) and ``<path>.json`` (config), atomically."""
    base = Path(path).with_suffix("")
    pt, js = base.with_suffix(".pt"), base.with_suffix(".json")
    sd = {k: v.detach().cpu() for k, v in model.state_dict().items()}
    _atomic_write(pt, lambda fh: torch.save(sd, fh))
    meta = {"format": "offroad-metaverse/ensemble/v1", "config": model.config_dict()}
    _atomic_write(js, lambda fh: fh.write(json.dumps(meta, indent=2).encode()))
    return pt, js


def load_ensemble(path: str | os.PathLike, map_location: str | torch.device = "cpu") -> ProbabilisticEnsemble:
    """Inverse of ``save_ensemble`` (``torch.load(weights_only=True)``)."""
    base = Path(path).with_suffix("")
    meta = json.loads(base.with_suffix(".json").read_text())
    if meta.get("format") != "offroad-metaverse/ensemble/v1":
        raise ValueError(f"{base}.json: unknown format {meta.get('format')!r}")
    model = ProbabilisticEnsemble(EnsembleConfig(**meta["config"]))
    sd = torch.load(base.with_suffix(".pt"), map_location=map_location, weights_only=True)
    model.load_state_dict(sd)
    for k, v in model.state_dict().items():
        if not torch.isfinite(v).all():
            raise ValueError(f"{base}.pt: parameter {k} is not finite")
    return model.eval()


def main(argv: Optional[list[str]] = None) -> None:
    ap = argparse.ArgumentParser(description="Train the ensemble dynamics on .npz sequences "
                                 "(arrays 'states' (T,4) and 'actions' (T,2)) in --data.")
    ap.add_argument("--data", required=True, type=Path)
    ap.add_argument("--out", type=Path, default=Path("controllers/dynamics/weights/ensemble"))
    ap.add_argument("--epochs", type=int, default=TrainConfig.epochs)
    ap.add_argument("--hidden", type=int, default=EnsembleConfig.hidden)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    seqs = []
    for f in sorted(args.data.glob("*.npz")):
        with np.load(f) as z:
            seqs.append((z["states"], z["actions"]))
    cfg = TrainConfig(ensemble=EnsembleConfig(hidden=args.hidden), epochs=args.epochs)
    model, report = train_ensemble(seqs, cfg, torch.Generator().manual_seed(args.seed))
    save_ensemble(model, args.out)
    print(json.dumps(asdict(report), indent=2))


if __name__ == "__main__":
    main()

"""Training and evaluation of the probabilistic ensemble from 10 Hz planar sequences.

``train_ensemble(sequences, config, generator)`` takes a list of ``(states (T, 4), actions
(T, 2))`` arrays (``states = [x m, y m, yaw rad, v m/s]`` in any fixed world frame,
``actions[t]`` applied at ``states[t]``), splits *by sequence* into train / held-out, fits the
ensemble by Gaussian NLL (each member on its own bootstrap of the training transitions, PETS)
and reports held-out NLL plus one-step and open-loop (``eval_horizon`` steps, member-mean
trajectory) position errors against the kinematic bicycle.  ``save_ensemble`` /
``load_ensemble`` persist a ``state_dict`` (``.pt``) and a JSON of the config (``.json``).
CLI ``python -m controllers.dynamics.train --data DIR``: the driving episodes of DIR (HDF5 with a
control stream, read by ``controllers/dynamics/data.py``), the last 20 % of the episodes held out,
a per-terrain-class table of held-out one-step and 40-step errors vs the bicycle
(:func:`heldout_table`), weights to ``controllers/dynamics/weights/ensemble.{pt,json}``.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Optional, Sequence

import numpy as np
import torch
from tqdm import tqdm

from controllers.dynamics.base import wrap_angle
from traversability.atomic import atomic_path, atomic_write_text
from controllers.dynamics.bicycle import BicycleConfig, KinematicBicycle
from controllers.dynamics.ensemble import EnsembleConfig, EnsembleHistory, ProbabilisticEnsemble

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
def _rollout_pair(model: ProbabilisticEnsemble, bicycle: KinematicBicycle, st: torch.Tensor, pa: torch.Tensor,
                  ac: torch.Tensor, horizon: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Open-loop trajectories (N, horizon, 4) from N true starts (speed, yaw rate ``st``, pasts
    ``pa``, actions ``ac``): the ensemble's member-mean (every member on every start, TS-inf
    means) and the bicycle's, in the start's body frame."""
    E, N = model.config.n_members, st.shape[0]
    state = torch.zeros(E * N, 4)
    state[:, 3] = st[:, 0].repeat(E)
    hist = EnsembleHistory(pa.repeat(E, 1, 1), st[:, 1].repeat(E), None)
    b_state = torch.zeros(N, 4)
    b_state[:, 3] = st[:, 0]
    pe, pb = [], []
    for t in range(horizon):
        state, hist = model.step_with(state, ac[:, t].repeat(E, 1), hist, ts1=False, sample=False)
        b_state, _ = bicycle.step(b_state, ac[:, t])
        pe.append(state.view(E, N, 4).mean(0))
        pb.append(b_state)
    return torch.stack(pe, 1), torch.stack(pb, 1)


@torch.no_grad()
def open_loop_errors(model: ProbabilisticEnsemble, bicycle: KinematicBicycle, sequences,
                     horizon: int, stride: int) -> dict[str, float]:
    """One-step and ``horizon``-step position errors (m), ensemble member-mean vs bicycle."""
    H, dt = model.config.history, model.config.dt
    starts, pasts, acts, truth = [], [], [], []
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
    pe, pb = _rollout_pair(model, bicycle, st, pa, ac, horizon)
    pe, pb = pe[..., :2], pb[..., :2]
    err_e = (pe - tr).norm(dim=-1)
    err_b = (pb - tr).norm(dim=-1)
    return {"one_e": float(err_e[:, 0].mean()), "one_b": float(err_b[:, 0].mean()),
            "final_e": float(err_e[:, -1].mean()), "final_b": float(err_b[:, -1].mean()),
            "mean_e": float(err_e.mean()), "mean_b": float(err_b.mean())}


def train_ensemble(sequences, config: TrainConfig = TrainConfig(),
                   generator: Optional[torch.Generator] = None,
                   val_sequences=None) -> tuple[ProbabilisticEnsemble, TrainReport]:
    """Fit a ``ProbabilisticEnsemble`` to ``sequences``; all randomness from ``generator``.
    ``val_sequences`` given (e.g. held-out episodes): train on all of ``sequences`` and report on
    those; otherwise ``config.val_fraction`` of ``sequences`` is held out at random."""
    g = generator if generator is not None else torch.Generator().manual_seed(0)
    ec = config.ensemble
    if val_sequences is None:
        _check_sequences(sequences, ec.history)
        n = len(sequences)
        order = torch.randperm(n, generator=g).tolist()
        n_val = min(max(1, round(config.val_fraction * n)), n - 1)
        val_seq = [sequences[i] for i in order[:n_val]]
        tr_seq = [sequences[i] for i in order[n_val:]]
    else:
        tr_seq, val_seq = list(sequences), list(val_sequences)
        if not tr_seq or not val_seq:
            raise ValueError("sequences and val_sequences must both be non-empty")
        _check_sequences(tr_seq + val_seq, ec.history)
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


def save_ensemble(model: ProbabilisticEnsemble, path: str | os.PathLike,
                  extra: Optional[dict] = None) -> tuple[Path, Path]:
    """Write ``<path>.pt`` (state_dict incl. normalisers) and ``<path>.json`` (config, plus
    ``extra`` under ``"training"`` when given: JSON-able provenance), atomically; subnormal
    weights are set to zero first (``ProbabilisticEnsemble.flush_subnormals_``)."""
    base = Path(path).with_suffix("")
    pt, js = base.with_suffix(".pt"), base.with_suffix(".json")
    model.flush_subnormals_()
    sd = {k: v.detach().cpu() for k, v in model.state_dict().items()}
    with atomic_path(pt) as tmp:
        torch.save(sd, tmp)
    meta = {"format": "offroad-metaverse/ensemble/v1", "config": model.config_dict()}
    if extra is not None:
        meta["training"] = extra
    atomic_write_text(js, json.dumps(meta, indent=2))
    return pt, js


def load_ensemble(path: str | os.PathLike, map_location: str | torch.device = "cpu") -> ProbabilisticEnsemble:
    """Inverse of ``save_ensemble`` (``torch.load(weights_only=True)``); subnormal weights
    are set to zero (``ProbabilisticEnsemble.flush_subnormals_``)."""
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
    model.flush_subnormals_()  # weights saved before the flush was part of saving
    return model.eval()


def _windows(sequences, H: int, horizon: int, stride: int, dt: float):
    """Open-loop windows: start speeds/yaw rates (N, 2), pasts (N, H-1, 4), actions (N, horizon, 2),
    true body-frame positions (N, horizon, 2) and yaws (N, horizon) relative to the start, and
    ``(sequence index, t0)`` of each window."""
    st, pa, ac, tp, ty, where = [], [], [], [], [], []
    for i, seq in enumerate(sequences):
        s = torch.as_tensor(np.asarray(seq[0]), dtype=torch.float64)
        a = torch.as_tensor(np.asarray(seq[1]), dtype=torch.float32)
        f = _features(s, a, dt).float()
        yaw = torch.cat((s[:1, 2], s[0, 2] + torch.cumsum(wrap_angle(s[1:, 2] - s[:-1, 2]), 0)))  # unwrapped
        for t0 in range(H - 1, s.shape[0] - horizon, stride):
            st.append(f[t0, :2])
            pa.append(f[t0 - H + 1: t0])
            ac.append(a[t0: t0 + horizon])
            c, sn = torch.cos(s[t0, 2]), torch.sin(s[t0, 2])
            d = s[t0 + 1: t0 + horizon + 1, :2] - s[t0, :2]
            tp.append(torch.stack((c * d[:, 0] + sn * d[:, 1], -sn * d[:, 0] + c * d[:, 1]), dim=1).float())
            ty.append((yaw[t0 + 1: t0 + horizon + 1] - yaw[t0]).float())
            where.append((i, t0))
    if not st:
        return None
    return torch.stack(st), torch.stack(pa), torch.stack(ac), torch.stack(tp), torch.stack(ty), where


@torch.no_grad()
def rollout_errors(model: ProbabilisticEnsemble, bicycle: KinematicBicycle, sequences, horizon: int,
                   stride: int) -> Optional[dict]:
    """Position (m) and |yaw| (rad) errors at step ``horizon`` of open-loop rollouts from true
    starts, ensemble (member-mean trajectory, TS-inf means) vs bicycle: dict of (N,) arrays
    ``pos_e, pos_b, yaw_e, yaw_b`` plus ``where`` [(sequence index, t0)]; None if no window fits."""
    H, dt = model.config.history, model.config.dt
    w = _windows(sequences, H, horizon, stride, dt)
    if w is None:
        return None
    st, pa, ac, tp, ty, where = w
    pe, pb = _rollout_pair(model, bicycle, st, pa, ac, horizon)
    e, b_state = pe[:, -1], pb[:, -1]
    return {"pos_e": (e[:, :2] - tp[:, -1]).norm(dim=-1).numpy(), "pos_b": (b_state[:, :2] - tp[:, -1]).norm(dim=-1).numpy(),
            "yaw_e": wrap_angle(e[:, 2] - ty[:, -1]).abs().numpy(), "yaw_b": wrap_angle(b_state[:, 2] - ty[:, -1]).abs().numpy(),
            "where": where}


def _window_class(meta, t0: int, horizon: int, purity: float = 0.75) -> str:
    """Class at the start step, or "mixed" when under ``purity`` of the window's steps share it."""
    c = meta.terrain_class[t0: t0 + horizon + 1]
    name = meta.class_of(t0)
    return name if float(np.mean(c == c[0])) >= purity else "mixed"


def heldout_table(model: ProbabilisticEnsemble, bicycle: KinematicBicycle, sequences3, horizon: int = 40,
                  stride: int = 10) -> dict[str, dict[str, float]]:
    """Per terrain class (and "all"): mean one-step (every step) and ``horizon``-step (starts every
    ``stride`` steps) position [m] and yaw [rad] errors, ensemble vs bicycle, on
    ``[(states, actions, SequenceMeta)]`` (controllers/dynamics/data.py)."""
    out: dict[str, dict[str, float]] = {}
    for key, hz, sd in (("1", 1, 1), (str(horizon), horizon, stride)):
        r = rollout_errors(model, bicycle, sequences3, hz, sd)
        if r is None:
            continue
        names = np.array([_window_class(sequences3[i][2], t0, hz) for i, t0 in r["where"]])
        for cls in ["all"] + sorted(set(names)):
            m = np.ones(len(names), bool) if cls == "all" else names == cls
            row = out.setdefault(cls, {})
            row[f"n_{key}"] = int(m.sum())
            for q in ("pos_e", "pos_b", "yaw_e", "yaw_b"):
                row[f"{q}_{key}"] = float(r[q][m].mean())
    return out


def format_table(table: dict[str, dict[str, float]], horizon: int = 40) -> str:
    """Markdown table of :func:`heldout_table`."""
    h = str(horizon)
    lines = [f"| class | n 1-step | 1-step pos m ens / bic | 1-step yaw rad ens / bic | n {h}-step "
             f"| {h}-step pos m ens / bic | {h}-step yaw rad ens / bic |", "|---|---|---|---|---|---|---|"]
    g = lambda r, k: r.get(k, float("nan"))  # noqa: E731
    for cls, r in table.items():
        lines.append(f"| {cls} | {r.get('n_1', 0)} | {g(r, 'pos_e_1'):.4f} / {g(r, 'pos_b_1'):.4f} | "
                     f"{g(r, 'yaw_e_1'):.4f} / {g(r, 'yaw_b_1'):.4f} | {r.get('n_' + h, 0)} | "
                     f"{g(r, 'pos_e_' + h):.2f} / {g(r, 'pos_b_' + h):.2f} | "
                     f"{g(r, 'yaw_e_' + h):.3f} / {g(r, 'yaw_b_' + h):.3f} |")
    return "\n".join(lines)


REPORT_BICYCLE = BicycleConfig(wheelbase=2.9, delta_max=0.6, v_max=15.0, dt=0.1)  # the env vehicle's nominal values


def main(argv: Optional[list[str]] = None) -> None:
    ap = argparse.ArgumentParser(prog="python -m controllers.dynamics.train",
                                 description="Train the ensemble dynamics on the driving episodes (HDF5, with a "
                                 "control stream) in the --data directories; hold out the last --holdout of each "
                                 "directory's episodes; report held-out errors vs the kinematic bicycle; write the "
                                 "weights. The shipped weights: --data data/dyn data/dyn2 --epochs 300.")
    ap.add_argument("--data", required=True, type=Path, nargs="+", help="one or more episode directories")
    ap.add_argument("--out", type=Path, default=Path(__file__).resolve().parent / "weights" / "ensemble")
    ap.add_argument("--epochs", type=int, default=150)
    ap.add_argument("--hidden", type=int, default=EnsembleConfig.hidden)
    ap.add_argument("--activation", default=EnsembleConfig.activation, choices=("silu", "hardswish", "relu"))
    ap.add_argument("--batch-size", type=int, default=TrainConfig.batch_size)
    ap.add_argument("--holdout", type=float, default=0.2, help="fraction of episodes held out (the last by name)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=1, help="torch threads (the machine is shared)")
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    from controllers.dynamics.data import load_episode_sequences

    tr3, va3 = [], []
    for directory in args.data:
        t, v = load_episode_sequences(directory, args.holdout)
        tr3, va3 = tr3 + t, va3 + v
    if not tr3 or not va3:
        raise SystemExit(f"{' '.join(map(str, args.data))}: no usable sequences in the train or held-out episodes")
    cfg = TrainConfig(ensemble=EnsembleConfig(hidden=args.hidden, activation=args.activation), bicycle=REPORT_BICYCLE, epochs=args.epochs,
                      batch_size=args.batch_size)
    model, report = train_ensemble([(s, a) for s, a, _ in tr3], cfg, torch.Generator().manual_seed(args.seed),
                                   val_sequences=[(s, a) for s, a, _ in va3])
    table = heldout_table(model, KinematicBicycle(REPORT_BICYCLE), va3, cfg.eval_horizon, cfg.eval_stride)
    extra = {"data": " + ".join(map(str, args.data)), "holdout_rule": f"last {args.holdout:.0%} of each directory",
             "episodes_train": sorted({m.episode for *_, m in tr3}),
             "episodes_heldout": sorted({m.episode for *_, m in va3}), "epochs": args.epochs, "seed": args.seed,
             "report": asdict(report), "heldout_table": table}
    pt, js = save_ensemble(model, args.out, extra)
    print(json.dumps(asdict(report), indent=2))
    print(format_table(table, cfg.eval_horizon))
    print(f"wrote {pt} ({pt.stat().st_size / 1024:.0f} KiB) and {js}")


if __name__ == "__main__":
    main()

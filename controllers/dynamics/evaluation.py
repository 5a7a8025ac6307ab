"""Held-out accuracy of the ensemble against the kinematic bicycle, from 10 Hz planar sequences.

Open-loop rollouts from true starts (speed, yaw rate and the past ``H - 1`` feature rows of
controllers/dynamics/transitions.py), the ensemble's member-mean trajectory (TS-inf means) beside
the bicycle's, compared in the start's body frame: :func:`open_loop_errors` (the trainer's
report), :func:`rollout_errors` and the per-terrain-class :func:`heldout_table` /
:func:`format_table` (the CLI's and bench_dynamics_accuracy's table), and :func:`speed_table` /
:func:`format_speed_table` (the errors by start speed), :func:`standstill_spread` (the members
from a standstill). Positions in m, yaws in rad, speeds in m/s.
"""
from __future__ import annotations

import math
from typing import Optional

import numpy as np
import torch

from controllers.dynamics.base import wrap_angle
from controllers.dynamics.bicycle import BicycleConfig, KinematicBicycle
from controllers.dynamics.ensemble import EnsembleHistory, ProbabilisticEnsemble
from controllers.dynamics.transitions import step_features

REPORT_BICYCLE = BicycleConfig(wheelbase=2.9, delta_max=0.6, v_max=15.0, dt=0.1)  # the env vehicle's nominal values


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
        f = step_features(s, a, dt)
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


def _windows(sequences, H: int, horizon: int, stride: int, dt: float):
    """Open-loop windows: start speeds/yaw rates (N, 2), pasts (N, H-1, 4), actions (N, horizon, 2),
    true body-frame positions (N, horizon, 2), yaws (N, horizon) relative to the start and speeds
    (N, horizon), and ``(sequence index, t0)`` of each window."""
    st, pa, ac, tp, ty, tv, where = [], [], [], [], [], [], []
    for i, seq in enumerate(sequences):
        s = torch.as_tensor(np.asarray(seq[0]), dtype=torch.float64)
        a = torch.as_tensor(np.asarray(seq[1]), dtype=torch.float32)
        f = step_features(s, a, dt).float()
        yaw = torch.cat((s[:1, 2], s[0, 2] + torch.cumsum(wrap_angle(s[1:, 2] - s[:-1, 2]), 0)))  # unwrapped
        for t0 in range(H - 1, s.shape[0] - horizon, stride):
            st.append(f[t0, :2])
            pa.append(f[t0 - H + 1: t0])
            ac.append(a[t0: t0 + horizon])
            c, sn = torch.cos(s[t0, 2]), torch.sin(s[t0, 2])
            d = s[t0 + 1: t0 + horizon + 1, :2] - s[t0, :2]
            tp.append(torch.stack((c * d[:, 0] + sn * d[:, 1], -sn * d[:, 0] + c * d[:, 1]), dim=1).float())
            ty.append((yaw[t0 + 1: t0 + horizon + 1] - yaw[t0]).float())
            tv.append(s[t0 + 1: t0 + horizon + 1, 3].float())
            where.append((i, t0))
    if not st:
        return None
    return (torch.stack(st), torch.stack(pa), torch.stack(ac), torch.stack(tp), torch.stack(ty), torch.stack(tv),
            where)


@torch.no_grad()
def rollout_errors(model: ProbabilisticEnsemble, bicycle: KinematicBicycle, sequences, horizon: int,
                   stride: int) -> Optional[dict]:
    """Position (m) and |yaw| (rad) errors at step ``horizon`` of open-loop rollouts from true
    starts, ensemble (member-mean trajectory, TS-inf means) vs bicycle: dict of (N,) arrays
    ``pos_e, pos_b, yaw_e, yaw_b``, the ensemble's speed error ``dv_e`` (predicted - true, m/s) and
    the true start speed ``v0`` (m/s), plus ``where`` [(sequence index, t0)]; None if no window fits."""
    H, dt = model.config.history, model.config.dt
    w = _windows(sequences, H, horizon, stride, dt)
    if w is None:
        return None
    st, pa, ac, tp, ty, tv, where = w
    pe, pb = _rollout_pair(model, bicycle, st, pa, ac, horizon)
    e, b_state = pe[:, -1], pb[:, -1]
    return {"pos_e": (e[:, :2] - tp[:, -1]).norm(dim=-1).numpy(), "pos_b": (b_state[:, :2] - tp[:, -1]).norm(dim=-1).numpy(),
            "yaw_e": wrap_angle(e[:, 2] - ty[:, -1]).abs().numpy(), "yaw_b": wrap_angle(b_state[:, 2] - ty[:, -1]).abs().numpy(),
            "dv_e": (e[:, 3] - tv[:, -1]).numpy(), "v0": st[:, 0].numpy(), "where": where}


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


SPEED_BINS = (0.0, 0.5, 2.0, 5.0, 8.0, float("inf"))  # m/s, start-speed edges of speed_table


def speed_table(model: ProbabilisticEnsemble, bicycle: KinematicBicycle, sequences, horizon: int = 5,
                bins: tuple[float, ...] = SPEED_BINS) -> list[dict[str, float]]:
    """:func:`rollout_errors` ``horizon`` steps ahead (a window from every step), binned by the true
    start speed [m/s]: per bin ``[lo, hi)`` the number of windows, the ensemble's and the
    bicycle's mean position error [m], and the ensemble's mean and mean absolute speed error [m/s]
    (predicted - true). A bin without windows is reported with ``n = 0``: where the data hold no
    start at that speed, the model's behaviour there was never trained."""
    r = rollout_errors(model, bicycle, sequences, horizon, 1)
    v0 = r["v0"] if r is not None else np.zeros(0)
    rows = []
    for lo, hi in zip(bins[:-1], bins[1:]):
        m = (v0 >= lo) & (v0 < hi)
        row = {"lo": lo, "hi": hi, "n": int(m.sum())}
        if row["n"]:
            row.update(pos_e=float(r["pos_e"][m].mean()), pos_b=float(r["pos_b"][m].mean()),
                       dv_mean=float(r["dv_e"][m].mean()), dv_abs=float(np.abs(r["dv_e"][m]).mean()))
        rows.append(row)
    return rows


def format_speed_table(rows: list[dict[str, float]], horizon: int, dt: float = 0.1) -> str:
    """Markdown table of :func:`speed_table`."""
    lines = [f"| start speed [m/s] | windows | pos err {horizon * dt:.1f} s ens / bic [m] | "
             "speed err ens mean / mean abs [m/s] |", "|---|---|---|---|"]
    for r in rows:
        span = f"{r['lo']:g}-{r['hi']:g}" if math.isfinite(r["hi"]) else f">= {r['lo']:g}"
        if r["n"]:
            lines.append(f"| {span} | {r['n']} | {r['pos_e']:.3f} / {r['pos_b']:.3f} | "
                         f"{r['dv_mean']:+.3f} / {r['dv_abs']:.3f} |")
        else:
            lines.append(f"| {span} | 0 | - | - |")
    return "\n".join(lines)


@torch.no_grad()
def standstill_spread(model: ProbabilisticEnsemble, commands: tuple[float, ...] = (-1.0, 0.0, 1.0),
                      steps: int = 5) -> dict[float, list[float]]:
    """Each member's predicted speed [m/s] ``steps`` periods after a standstill (the model's own
    standstill history: speed, yaw rate and past actions zero, as the controller's first call sees
    them) under a constant straight action with speed command ``a1`` in ``commands``:
    ``{a1: [v of member 0, 1, ...]}``. Members that disagree here are extrapolating; a sampling
    planner's weights favour the most optimistic."""
    E = model.config.n_members
    out = {}
    for a1 in commands:
        hist = model.init_history(E, None, torch.device("cpu"))
        x = torch.zeros(E, 4)
        for _ in range(steps):
            x, hist = model.step_with(x, torch.tensor([[0.0, float(a1)]] * E), hist, False, False)
        out[float(a1)] = [float(v) for v in x[:, 3]]
    return out

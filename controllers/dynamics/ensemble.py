"""Probabilistic ensemble dynamics (PETS, Chua et al. 2018; Kim et al., RSS 2023).

``E`` members, each an MLP of ``n_layers`` linear layers (``n_layers - 1`` hidden layers of
``hidden`` units; SiLU as in PETS, its cheap approximation hardswish, or ReLU, the default),
stored as batched weight tensors ``W_l (E, d_in, d_out)`` so that all
members run in one ``torch.baddbmm`` per layer.  Each member outputs a Gaussian over the
normalised one-step increment: mean ``mu`` and a log-variance bounded softly (PETS eq. A.1):

    lv = max_lv - softplus(max_lv - raw);  lv = min_lv + softplus(lv - min_lv)

with learned ``max_lv``/``min_lv`` per member and output dim.

Input (rotation / translation invariant): the ``H`` most recent pairs ``j = t-H+1 .. t`` of
``[v_j m/s, omega_j rad/s, a_j0, a_j1]`` (``omega_j`` = yaw rate over the step into ``j``,
``a_t`` the action being evaluated), i.e. ``4 H`` numbers.  Output: the increment of step
``t -> t+1`` in the body frame at ``t``: ``[dx_b m, dy_b m, dyaw rad, dv m/s]``.  Input and
output normalisers are buffers, so they live in the ``state_dict`` with the weights.

Propagation of particles (PETS sec. 4):
  * ``ts_inf``: the member is fixed per particle for the whole rollout (particle ``k`` uses
    member ``k // ceil(B / E)``; particles are i.i.d., so a contiguous split is a random one),
  * ``ts1``: the member is re-drawn for every particle at every step (a random balanced
    permutation of the particles over the members, drawn from the passed generator).
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Optional

import torch
from torch import nn
from torch.nn import functional as F

from controllers.dynamics.base import PastContext, rollout_by_steps

ACTIVATIONS = {"silu": F.silu, "hardswish": F.hardswish, "relu": F.relu}
FEAT_DIM = 4  # [v, omega, a0, a1] per history entry
OUT_DIM = 4  # [dx_b, dy_b, dyaw, dv]


@dataclass(frozen=True)
class EnsembleConfig:
    n_members: int = 5  # E, ensemble size
    hidden: int = 32  # units per hidden layer (32: act() <= 100 ms on 1 CPU thread, docs/CONTROLLER.md)
    n_layers: int = 4  # linear layers per member (n_layers - 1 hidden layers)
    # hidden activation: "silu" (PETS' swish), "hardswish" (its piecewise-quadratic
    # approximation, ~10x cheaper on CPU) or "relu"
    activation: str = "relu"
    history: int = 4  # H, (state, action) pairs fed to the network, current one included
    dt: float = 0.1  # s, step of the data and of the rollouts (10 Hz)
    propagation: str = "ts_inf"  # "ts_inf" (member fixed per particle) or "ts1" (re-drawn per step)
    sample_outputs: bool = False  # rollouts draw from N(mu, var) instead of using mu
    init_max_logvar: float = 0.5  # initial upper log-variance bound (normalised units)
    init_min_logvar: float = -10.0  # initial lower log-variance bound (normalised units)

    def __post_init__(self) -> None:
        for name in ("n_members", "hidden", "history"):
            if not (isinstance(getattr(self, name), int) and getattr(self, name) >= 1):
                raise ValueError(f"EnsembleConfig.{name} must be an int >= 1, got {getattr(self, name)!r}")
        if not (isinstance(self.n_layers, int) and self.n_layers >= 2):
            raise ValueError(f"EnsembleConfig.n_layers must be an int >= 2, got {self.n_layers!r}")
        if not (math.isfinite(self.dt) and self.dt > 0):
            raise ValueError(f"EnsembleConfig.dt must be > 0 s, got {self.dt!r}")
        if self.activation not in ACTIVATIONS:
            raise ValueError(f"EnsembleConfig.activation must be one of {sorted(ACTIVATIONS)}, got {self.activation!r}")
        if self.propagation not in ("ts_inf", "ts1"):
            raise ValueError(f"EnsembleConfig.propagation must be 'ts_inf' or 'ts1', got {self.propagation!r}")
        if not self.init_min_logvar < self.init_max_logvar:
            raise ValueError("EnsembleConfig.init_min_logvar must be < init_max_logvar")

    @property
    def in_dim(self) -> int:
        return FEAT_DIM * self.history


@dataclass
class EnsembleHistory:
    """Per-particle rollout context: ``past (B, H-1, 4)`` older pairs, ``omega (B,)`` current yaw rate."""

    past: torch.Tensor
    omega: torch.Tensor
    generator: Optional[torch.Generator]


class ProbabilisticEnsemble(nn.Module):
    """``E`` Gaussian MLPs run as one batched network; implements ``RolloutDynamics``."""

    def __init__(self, config: EnsembleConfig = EnsembleConfig(),
                 generator: Optional[torch.Generator] = None) -> None:
        """Weights ~ N(0, (1 / (2 sqrt(d_in)))^2) truncated at 2 sigma, drawn from ``generator``."""
        super().__init__()
        self.config = config
        self.dt = config.dt
        self._act = ACTIVATIONS[config.activation]
        E, h = config.n_members, config.hidden
        dims = [config.in_dim] + [h] * (config.n_layers - 1) + [2 * OUT_DIM]
        self.weights = nn.ParameterList()
        self.biases = nn.ParameterList()
        for d_in, d_out in zip(dims[:-1], dims[1:]):
            w = torch.randn(E, d_in, d_out, generator=generator).clamp_(-2.0, 2.0) / (2.0 * math.sqrt(d_in))
            self.weights.append(nn.Parameter(w))
            self.biases.append(nn.Parameter(torch.zeros(E, 1, d_out)))
        self.max_logvar = nn.Parameter(torch.full((E, 1, OUT_DIM), config.init_max_logvar))
        self.min_logvar = nn.Parameter(torch.full((E, 1, OUT_DIM), config.init_min_logvar))
        self.register_buffer("in_mean", torch.zeros(config.in_dim))
        self.register_buffer("in_std", torch.ones(config.in_dim))
        self.register_buffer("out_mean", torch.zeros(OUT_DIM))
        self.register_buffer("out_std", torch.ones(OUT_DIM))

    # ----------------------------------------------------------------------------- network
    def hidden_features(self, x_norm: torch.Tensor) -> torch.Tensor:
        """Output of the last hidden layer (E, N, hidden)."""
        h = x_norm
        for w, b in zip(self.weights[:-1], self.biases[:-1]):
            h = torch.baddbmm(b, h, w)
            h = self._act(h, inplace=not torch.is_grad_enabled())
        return h

    def mean(self, x_norm: torch.Tensor) -> torch.Tensor:
        """Mean only (E, N, 4): skips the log-variance head (used by deterministic rollouts)."""
        return torch.baddbmm(self.biases[-1][..., :OUT_DIM], self.hidden_features(x_norm),
                             self.weights[-1][..., :OUT_DIM])

    def forward(self, x_norm: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """x_norm (E, N, in_dim) normalised inputs -> (mu, logvar), each (E, N, 4), normalised."""
        h = torch.baddbmm(self.biases[-1], self.hidden_features(x_norm), self.weights[-1])
        mu, raw = h.split(OUT_DIM, dim=-1)
        lv = self.max_logvar - F.softplus(self.max_logvar - raw)
        lv = self.min_logvar + F.softplus(lv - self.min_logvar)
        return mu, lv

    def set_normalisers(self, in_mean, in_std, out_mean, out_std) -> None:
        for name, val in (("in_mean", in_mean), ("in_std", in_std), ("out_mean", out_mean), ("out_std", out_std)):
            t = torch.as_tensor(val, dtype=torch.float32)
            if not torch.isfinite(t).all():
                raise ValueError(f"normaliser {name} is not finite")
            if name.endswith("std"):
                t = t.clamp_min(1e-6)
            getattr(self, name).copy_(t)

    @torch.no_grad()
    def flush_subnormals_(self) -> int:
        """Set every parameter and buffer entry of magnitude below ``finfo(float32).tiny``
        (a subnormal, ~1e-38) to zero; returns how many were.  Training with weight decay
        leaves some weights subnormal, and x86 CPUs run a matmul that meets one many times
        slower (the shipped ensemble's act() at K = 5000: 141.9 -> 49.0 ms, docs/PERFORMANCE.md); the
        products such weights contribute are below float32's resolution, so the rollouts
        are unchanged."""
        n = 0
        for t in list(self.parameters()) + list(self.buffers()):
            tiny = torch.finfo(t.dtype).tiny
            sub = (t != 0) & (t.abs() < tiny)
            n += int(sub.sum())
            t.masked_fill_(sub, 0.0)
        return n

    def normalise_inputs(self, x: torch.Tensor) -> torch.Tensor:
        return (x - self.in_mean) / self.in_std

    # ----------------------------------------------------------------------------- rollouts
    def init_history(self, batch: int, past: Optional[PastContext], device: torch.device,
                     generator: Optional[torch.Generator] = None) -> EnsembleHistory:
        """Context for ``batch`` particles sharing one past (``None``: standstill, zero actions)."""
        H = self.config.history
        if past is None:
            feats = torch.zeros(H, FEAT_DIM, device=device)
        else:
            feats = torch.cat((past.speeds.reshape(-1, 1), past.yaw_rates.reshape(-1, 1),
                               past.actions.reshape(-1, 2)), dim=1).to(device=device, dtype=torch.float32)
            if not torch.isfinite(feats).all():
                raise ValueError("PastContext contains non-finite values")
            if feats.shape[0] < H:  # pad by repeating the oldest entry
                feats = torch.cat((feats[:1].expand(H - feats.shape[0], -1), feats), dim=0)
            feats = feats[-H:]
        # entry -1 is the current time step; its action is replaced by the evaluated action
        past_t = feats[:-1].unsqueeze(0).expand(batch, -1, -1).contiguous()
        omega = feats[-1, 1].expand(batch).contiguous()
        return EnsembleHistory(past_t, omega, generator)

    def step(self, state: torch.Tensor, action: torch.Tensor,
             history: EnsembleHistory) -> tuple[torch.Tensor, EnsembleHistory]:
        """state (B, 4), action (B, 2) -> next state (B, 4) (same frame), updated history."""
        return self.step_with(state, action, history, self.config.propagation == "ts1", self.config.sample_outputs)

    def step_with(self, state: torch.Tensor, action: torch.Tensor, history: EnsembleHistory,
                  ts1: bool, sample: bool) -> tuple[torch.Tensor, EnsembleHistory]:
        """``step`` with the propagation scheme given explicitly (``ts1`` / ``sample``)."""
        cfg = self.config
        B = state.shape[0]
        E = cfg.n_members
        x, y, yaw, v = state.unbind(-1)
        now = torch.stack((v, history.omega, action[:, 0], action[:, 1]), dim=-1)
        inp = torch.cat((history.past.reshape(B, -1), now), dim=1)
        xn = self.normalise_inputs(inp)
        per = -(-B // E)
        Bp = per * E
        if Bp != B:  # pad to a multiple of E by repeating rows (cyclically: B may be < E - 1)
            pad = torch.arange(Bp - B, device=xn.device) % B
            xn = torch.cat((xn, xn[pad]), dim=0)
        perm = None
        if ts1:
            perm = torch.randperm(Bp, generator=history.generator, device=xn.device)
            xn = xn[perm]
        if sample:
            mu, lv = self(xn.view(E, per, -1))
            noise = torch.randn(mu.shape, generator=history.generator, device=mu.device)
            mu = mu + torch.exp(0.5 * lv) * noise
        else:
            mu = self.mean(xn.view(E, per, -1))
        d = mu.reshape(Bp, OUT_DIM)
        if perm is not None:
            d = torch.empty_like(d).index_copy_(0, perm, d)
        d = (d[:B] * self.out_std + self.out_mean)
        dxb, dyb, dyaw, dv = d.unbind(-1)
        c, s = torch.cos(yaw), torch.sin(yaw)
        nxt = torch.stack((x + c * dxb - s * dyb, y + s * dxb + c * dyb, yaw + dyaw, (v + dv).clamp_min(0.0)), -1)
        new_past = torch.cat((history.past[:, 1:], now.unsqueeze(1)), dim=1) if cfg.history > 1 else history.past
        return nxt, EnsembleHistory(new_past, dyaw / cfg.dt, history.generator)

    def rollout(self, state0: torch.Tensor, actions: torch.Tensor, past: Optional[PastContext] = None,
                generator: Optional[torch.Generator] = None) -> torch.Tensor:
        """Mean-propagated ``ts_inf`` rollout, equal to repeated :meth:`step` (to float rounding)
        but built for speed: state0 (4,) or (B, 4), actions (T, B, 2) -> states (T, B, 4), a
        view of a (T, 4, B) tensor.  Other propagation settings fall back to stepping.

        * particles are laid out as (E, B/E) from the start (member ``k // ceil(B/E)``, as in
          ``step``), so no per-step reshuffle;
        * feature-major: every activation is stored (E, features, B/E), so each layer is
          ``W^T (E, d_out, d_in) @ h (E, d_in, B/E)``.  The particles are the long side of every
          product; the mean head's 4 outputs make a short side that x86 BLAS handles several
          times faster than as a 4-column result (docs/PERFORMANCE.md, "Faster planning and map
          inference");
        * the input normaliser is folded into the first layer and the output normaliser into
          the mean head (``W' = W / std_in``, ``b' = b - (mean_in / std_in) W``, ...);
        * the features of all steps live in one buffer (E, H + T, 4, B/E): the network input of
          step t is the window ``[t, t + H)`` of it, a contiguous view, and each step writes only
          its new speed and yaw increment; the yaw-rate feature is stored as ``omega dt`` (its
          first-layer columns are scaled by ``1 / dt`` to match);
        * positions are integrated after the loop from the body-frame increments (cumsum).
        """
        cfg = self.config
        if cfg.propagation != "ts_inf" or cfg.sample_outputs:
            return rollout_by_steps(self, state0, actions, past, generator)
        T, B = actions.shape[:2]
        E, H, dev, dt = cfg.n_members, cfg.history, actions.device, cfg.dt
        per = -(-B // E)
        Bp = per * E
        s0 = state0.reshape(-1, 4).to(device=dev, dtype=torch.float32).expand(B, 4)
        rows = torch.arange(Bp, device=dev) % B  # padding repeats rows cyclically, as ``step``
        hist = self.init_history(1, past, dev)
        buf = torch.empty(E, H + T, FEAT_DIM, per, device=dev)  # slot H - 1 + t: step t's features
        if H > 1:
            old = hist.past[0].clone()  # (H - 1, 4)
            old[:, 1] *= dt
            buf[:, :H - 1] = old.view(1, H - 1, FEAT_DIM, 1)
        act = actions.permute(0, 2, 1)  # (T, 2, B)
        if Bp != B:
            act = act[:, :, rows]
        buf[:, H - 1:-1, 2:] = act.reshape(T, 2, E, per).permute(2, 0, 1, 3)
        buf[:, H - 1, 0] = s0[rows, 3].reshape(E, per)
        buf[:, H - 1, 1] = float(hist.omega[0]) * dt
        # folded first layer and mean head, transposed: (E, d_out, d_in), biases (E, d_out, 1)
        scale = torch.ones(FEAT_DIM, device=dev)
        scale[1] = 1.0 / dt
        w_in = (self.weights[0] * (scale.repeat(H) / self.in_std).view(1, -1, 1)).transpose(1, 2).contiguous()
        b_in = (self.biases[0] - torch.einsum("d,edh->eh", self.in_mean / self.in_std,
                                              self.weights[0]).unsqueeze(1)).transpose(1, 2)
        hidden = [(w.transpose(1, 2).contiguous(), b.transpose(1, 2)) for w, b in
                  zip(self.weights[1:-1], self.biases[1:-1])]
        w_out = (self.weights[-1][..., :OUT_DIM] * self.out_std).transpose(1, 2).contiguous()
        b_out = (self.biases[-1][..., :OUT_DIM] * self.out_std + self.out_mean).transpose(1, 2)
        inc = torch.empty(T, E, OUT_DIM, per, device=dev)  # [dx_b, dy_b, dyaw, dv] per step
        hid = [torch.empty(E, cfg.hidden, per, device=dev) for _ in range(2)]
        act_fn = self._act
        for t in range(T):
            x = buf[:, t:t + H].reshape(E, H * FEAT_DIM, per)  # a view: the window is contiguous
            h = act_fn(torch.baddbmm(b_in, w_in, x, out=hid[0]), inplace=True)
            for i, (w, b) in enumerate(hidden):
                h = act_fn(torch.baddbmm(b, w, h, out=hid[(i + 1) % 2]), inplace=True)
            d = torch.baddbmm(b_out, w_out, h, out=inc[t])
            nxt = buf[:, H + t]  # the last step's slot only holds v_T
            torch.add(buf[:, H - 1 + t, 0], d[:, 3], out=nxt[:, 0]).clamp_min_(0.0)
            nxt[:, 1] = d[:, 2]
        inc = inc.permute(0, 2, 1, 3).reshape(T, OUT_DIM, Bp)[..., :B]
        out = torch.empty(T, 4, B, device=dev)
        out[:, 3] = buf[:, H:, 0].permute(1, 0, 2).reshape(T, Bp)[:, :B]  # v_1 .. v_T
        dyaw = inc[:, 2]
        yaw = torch.cumsum(dyaw, 0).add_(s0[:, 2])
        out[:, 2] = yaw
        start_yaw = yaw - dyaw
        c, s = torch.cos(start_yaw), torch.sin(start_yaw)
        dxb, dyb = inc[:, 0], inc[:, 1]
        out[:, 0] = torch.cumsum((c * dxb).addcmul_(s, dyb, value=-1.0), 0).add_(s0[:, 0])
        out[:, 1] = torch.cumsum((s * dxb).addcmul_(c, dyb), 0).add_(s0[:, 1])
        return out.transpose(1, 2)

    def config_dict(self) -> dict:
        return asdict(self.config)

"""Smooth MPPI (Kim et al., "Smooth Model Predictive Path Integral Control Without Smoothing",
RA-L 2022) and plain MPPI (Williams et al. 2017) on one code path; batched torch, CPU or CUDA.

Lifted control (SMPPI).  The optimised variable is the *derivative* of the action,
``U = (u_0 .. u_{T-1})`` (units: action units per second).  With ``a_{-1}`` the previously
applied action, noise ``eps^k_t ~ N(0, Sigma)`` (``Sigma = diag(noise_sigma)``, variances of
the action derivative, (1/s)^2) and ``dt`` the control period:

    v^k_t = clip(u_t + eps^k_t, du_min, du_max)                        (derivative bounds)
    a^k_t = clip(a^k_{t-1} + dt * v^k_t, a_min, a_max),  a^k_{-1} = a_{-1}   (A = integral of U)
    e^k_t = (a^k_t - a^k_{t-1}) / dt - u_t                             (noise after clipping)
    x^k_{t+1} = f(x^k_t, a^k_t)
    S^k = sum_t q(x^k_{t+1})                                           (state running cost)
        + lambda * sum_t u_t^T Sigma^-1 e^k_t                          (MPPI control cost)
        + omega  * sum_t ||a^k_t - a^k_{t-1}||^2                       (action-sequence smoothness)
    w^k = softmax_k(-(S^k - min_j S^j) / lambda)
    U  <- U + sum_k w^k e^k,   A <- integral of U from a_{-1} (same clipping as above)

The command is ``A_0``; then ``U`` and ``A`` shift by one step (``u_{T-1} <- 0``, i.e. hold
the last action; ``a_{T-1} <- a_{T-2}``).  Plain MPPI (``lifted=False``) perturbs ``A``
directly: ``a^k_t = clip(a_t + eps^k_t)``, ``e^k = a^k - A``, control cost
``lambda sum a_t^T Sigma^-1 e^k_t``, ``A <- A + sum_k w^k e^k`` (here ``noise_sigma`` is the
variance of the action itself).  Non-finite sample costs count as ``+inf`` (weight 0); if no
sample is finite the nominal is kept (or brakes, ``fallback="brake"``), the call is counted
in ``fallback_count`` and no NaN is ever returned.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any, Callable, Optional

import torch

from controllers.dynamics.base import PastContext, RolloutDynamics, rollout_by_steps
from controllers.scratch import ScratchBuffers


def _pair(name: str, v) -> tuple[float, float]:
    if not (isinstance(v, (tuple, list)) and len(v) == 2 and all(math.isfinite(float(x)) for x in v)):
        raise ValueError(f"SMPPIConfig.{name} must be a pair of finite numbers, got {v!r}")
    return (float(v[0]), float(v[1]))


@dataclass(frozen=True)
class SMPPIConfig:
    """Defaults = METAVerse Table I preset: 10 Hz, K = 5000, 4 s horizon, Diag(1.6, 0.4)."""

    num_samples: int = 5000  # K, sampled sequences per call
    horizon: int = 40  # T, steps (4 s at 10 Hz)
    dt: float = 0.1  # s, control period and rollout step
    noise_sigma: tuple[float, float] = (1.6, 0.4)  # variances of the sampled perturbation
    # (SMPPI: of the action derivative, (1/s)^2 in normalised action units; MPPI: of the action)
    lambda_: float = 1.0  # temperature of the softmax and weight of the control cost (cost units)
    smoothness_weight: float = 10.0  # omega, weight of sum ||a_t - a_{t-1}||^2
    derivative_min: tuple[float, float] = (-3.0, -2.0)  # 1/s, lower bound of the action derivative
    derivative_max: tuple[float, float] = (3.0, 2.0)  # 1/s, upper bound of the action derivative
    action_min: tuple[float, float] = (-1.0, -1.0)  # bounds of the action (docs/INTERFACES.md)
    action_max: tuple[float, float] = (1.0, 1.0)
    lifted: bool = True  # True: SMPPI (noise on the derivative); False: plain MPPI
    fallback: str = "nominal"  # all-non-finite costs: "nominal" keeps the shifted plan, "brake" stops
    # Candidates' (noise-free plans past the K samples) control cost floored at 0, the nominal's:
    # without the floor it is unbounded below and a far-off candidate earns a bonus (toy course:
    # mean q 0.094 vs 0.0075 with it). Off by default: with it the demo world's laps were lost
    # (docs/CONTROLLER.md, "Candidates' control cost").
    bound_candidate_bonus: bool = False

    def __post_init__(self) -> None:
        for name in ("num_samples", "horizon"):
            v = getattr(self, name)
            if not (isinstance(v, int) and v >= (2 if name == "horizon" else 1)):
                raise ValueError(f"SMPPIConfig.{name} must be an int >= {2 if name == 'horizon' else 1}, got {v!r}")
        for name in ("dt", "lambda_"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"SMPPIConfig.{name} must be a finite number > 0, got {v!r}")
        if not (math.isfinite(self.smoothness_weight) and self.smoothness_weight >= 0):
            raise ValueError(f"SMPPIConfig.smoothness_weight must be >= 0, got {self.smoothness_weight!r}")
        sig = _pair("noise_sigma", self.noise_sigma)
        if min(sig) <= 0:
            raise ValueError(f"SMPPIConfig.noise_sigma must be > 0, got {self.noise_sigma!r}")
        dmin, dmax = _pair("derivative_min", self.derivative_min), _pair("derivative_max", self.derivative_max)
        if any(lo >= hi for lo, hi in zip(dmin, dmax)):
            raise ValueError("SMPPIConfig.derivative_min must be < derivative_max")
        amin, amax = _pair("action_min", self.action_min), _pair("action_max", self.action_max)
        if any(lo >= hi for lo, hi in zip(amin, amax)) or min(amin) < -1 or max(amax) > 1:
            raise ValueError("SMPPIConfig.action_min/action_max must satisfy -1 <= min < max <= 1")
        if self.fallback not in ("nominal", "brake"):
            raise ValueError(f"SMPPIConfig.fallback must be 'nominal' or 'brake', got {self.fallback!r}")

    @staticmethod
    def fast(**kw) -> "SMPPIConfig":
        """Small preset for tests: K = 256, T = 25."""
        return replace(SMPPIConfig(num_samples=256, horizon=25), **kw)


CostFn = Callable[[torch.Tensor], torch.Tensor]  # states (T, K, 4) -> summed running cost (K,)


class SMPPI:
    """Sampling optimiser over action sequences (SMPPI, or MPPI with ``config.lifted=False``)."""

    def __init__(self, config: SMPPIConfig, dynamics: RolloutDynamics, device: str | torch.device = "cpu",
                 generator: Optional[torch.Generator] = None, dtype: torch.dtype = torch.float32) -> None:
        if abs(getattr(dynamics, "dt", config.dt) - config.dt) > 1e-9:
            raise ValueError(f"SMPPIConfig.dt ({config.dt}) differs from the dynamics dt ({dynamics.dt})")
        self.config = config
        self.dynamics = dynamics
        self.device = torch.device(device)
        self.dtype = dtype
        self.generator = generator if generator is not None else torch.Generator(device=self.device).manual_seed(0)
        t = lambda v: torch.tensor(v, device=self.device, dtype=dtype)  # noqa: E731
        self.sigma_sqrt = t(config.noise_sigma).sqrt()
        self.sigma_inv = 1.0 / t(config.noise_sigma)
        self.dmin, self.dmax = t(config.derivative_min), t(config.derivative_max)
        self.amin, self.amax = t(config.action_min), t(config.action_max)
        # scalar clamps are ~4x faster than tensor clamps on CPU: use them where the bounds allow
        self._a_same = config.action_min[0] == config.action_min[1] and config.action_max[0] == config.action_max[1]
        self.fallback_count = 0
        self.scratch = ScratchBuffers()  # the samples (~1.6 MB each at K = 5000, T = 40)
        self.last_costs: Optional[torch.Tensor] = None
        self.last_weights: Optional[torch.Tensor] = None
        self.last_states: Optional[torch.Tensor] = None
        self.reset()

    def reset(self, a_prev: Optional[torch.Tensor] = None) -> None:
        """Zero derivative plan; action plan holds ``a_prev`` (default 0)."""
        T = self.config.horizon
        self.U = torch.zeros(T, 2, device=self.device, dtype=self.dtype)
        a0 = torch.zeros(2, device=self.device, dtype=self.dtype) if a_prev is None else \
            torch.as_tensor(a_prev, device=self.device, dtype=self.dtype).reshape(2)
        self.a_prev = a0.clamp(self.amin, self.amax)
        self.A = self.a_prev.expand(T, 2).clone()

    def set_num_samples(self, num_samples: int) -> None:
        """Use ``num_samples`` (K) sampled sequences from the next call on (a real-time planner
        fitting K to its deadline: :mod:`controllers.sample_budget`); the plans are kept."""
        if not (isinstance(num_samples, int) and num_samples >= 1):
            raise ValueError(f"num_samples must be an int >= 1, got {num_samples!r}")
        if num_samples != self.config.num_samples:
            self.config = replace(self.config, num_samples=num_samples)

    # ------------------------------------------------------------------ pieces of one call
    def _action_step(self, a: list[float], v: list[float]) -> list[float]:
        """One saturated-integration step on host floats: ``clip(a + dt v, a_min, a_max)``."""
        c = self.config
        return [min(max(a[i] + c.dt * v[i], c.action_min[i]), c.action_max[i]) for i in range(2)]

    def _integrate_nominal(self, a0: torch.Tensor, V: torch.Tensor) -> torch.Tensor:
        """a_t = clip(a_{t-1} + dt v_t) for the nominal V (T, 2) -> A (T, 2) (host-side loop)."""
        a = a0.tolist()
        out = []
        for v in V.tolist():
            a = self._action_step(a, v)
            out.append(a)
        return torch.tensor(out, device=self.device, dtype=self.dtype)

    def _sample(self, a0: torch.Tensor, candidates: Optional[torch.Tensor] = None) -> tuple[torch.Tensor, torch.Tensor]:
        """Perturbed actions A and the perturbed nominal variable P, both planar (T, 2, K + M).

        Lifted: ``P = (a_t - a_{t-1}) / dt``, the derivative actually applied after both clips,
        so the effective noise is ``P - U``.  MPPI: ``P = A``, noise ``A - A_nominal``.
        ``candidates`` (T, M, 2), noise-free action sequences, fill the last M columns: lifted,
        the derivative that tracks them from a0 within the derivative bounds
        (:meth:`_track_candidates`), which then goes through the same clips and integration.
        Planar layout: every per-channel operation works on contiguous (T, K) rows, and the
        dynamics get ``A.transpose(1, 2)``, a (T, K + M, 2) view.
        """
        c = self.config
        T, K = c.horizon, c.num_samples
        M = 0 if candidates is None else candidates.shape[1]
        eps = self._buffer("eps", (T, 2, K)).normal_(generator=self.generator)
        sig = self.sigma_sqrt.view(1, 2, 1)
        nominal = self.U if c.lifted else self.A
        V = self._buffer("V", (T, 2, K + M))
        torch.addcmul(nominal.unsqueeze(2), eps, sig, out=V[..., :K])
        if M:
            if c.lifted:
                V[..., K:] = self._track_candidates(a0, candidates).transpose(1, 2)
            else:
                V[..., K:] = candidates.to(self.device, self.dtype).transpose(1, 2)
        if not c.lifted:
            for i in range(2):
                V[:, i].clamp_(c.action_min[i], c.action_max[i])
            return V, V
        for i in range(2):
            V[:, i].clamp_(c.derivative_min[i], c.derivative_max[i])
        A = self._buffer("A", (T, 2, K + M))
        # saturated integration A_t = clip(A_{t-1} + dt v_t)
        a0c = a0.view(2, 1)
        amin, amax = self.amin.view(2, 1), self.amax.view(2, 1)
        torch.add(a0c, V[0], alpha=c.dt, out=A[0])
        torch.maximum(torch.minimum(A[0], amax, out=A[0]), amin, out=A[0])
        lo, hi = c.action_min[0], c.action_max[0]
        for t in range(1, T):
            At = torch.add(A[t - 1], V[t], alpha=c.dt, out=A[t])
            if self._a_same:
                At.clamp_(lo, hi)
            else:
                torch.maximum(torch.minimum(At, amax, out=At), amin, out=At)
        torch.sub(A[0], a0c, out=V[0])
        torch.sub(A[1:], A[:-1], out=V[1:])
        return A, V.mul_(1.0 / c.dt)

    def _buffer(self, name: str, shape: tuple[int, ...]) -> torch.Tensor:
        """Scratch tensor of this optimiser (:mod:`controllers.scratch`), overwritten each call."""
        return self.scratch.get(name, shape, self.device, self.dtype)

    def _track_candidates(self, a0: torch.Tensor, candidates: torch.Tensor) -> torch.Tensor:
        """Derivative sequences (T, M, 2) that follow the candidate action sequences (T, M, 2)
        from a0 as closely as the bounds allow: ``v_t = clip((c_t - a_{t-1}) / dt, du_min, du_max)``,
        ``a_t = clip(a_{t-1} + dt v_t)``.  (Differencing the candidates instead would keep any
        initial offset that the derivative bound cut, for the whole horizon.)  A few short
        sequences: a host-side loop on Python floats."""
        c = self.config
        dt = c.dt
        out = []
        for seq in candidates.detach().transpose(0, 1).tolist():  # M sequences of T (a0, a1)
            a = a0.tolist()
            vs = []
            for target in seq:
                v = [min(max((target[i] - a[i]) / dt, c.derivative_min[i]), c.derivative_max[i]) for i in range(2)]
                a = self._action_step(a, v)
                vs.append(v)
            out.append(vs)
        return torch.tensor(out, device=self.device, dtype=self.dtype).transpose(0, 1)

    def rollout(self, state0: torch.Tensor, actions: torch.Tensor, past: Optional[PastContext]) -> torch.Tensor:
        """states (T, K, 4) of x_1..x_T under actions (T, K, 2) from state0 (4,).

        Uses ``dynamics.rollout(state0, actions, past=, generator=)`` when the model offers a
        vectorised one (both models here do), else steps ``dynamics.step``.
        """
        state0 = state0.to(self.device, self.dtype)
        fast = getattr(self.dynamics, "rollout", None)
        if fast is not None:
            return fast(state0, actions, past=past, generator=self.generator)
        return rollout_by_steps(self.dynamics, state0, actions, past, self.generator)

    def sample_costs(self, A: torch.Tensor, P: torch.Tensor, a0: torch.Tensor, state_cost: torch.Tensor) -> torch.Tensor:
        """S^k of the module docstring from the planar samples (T, 2, K + M) of :meth:`_sample`;
        non-finite -> +inf.

        With ``e = P - nominal`` the control cost ``lambda sum_t nominal_t Sigma^-1 e_t`` is
        ``lambda (sum_t g_t . P_t - sum_t g_t . nominal_t)``, ``g = Sigma^-1 nominal``.  Lifted,
        ``a_t - a_{t-1} = dt P_t``, so the smoothness term is ``omega dt^2 sum ||P_t||^2``.

        The M columns past ``num_samples`` are noise-free candidates (:meth:`command`): their
        ``e`` is not Gaussian noise and their control cost is unbounded below (a plan far from
        the nominal, against its direction, earns an arbitrarily large bonus). With
        ``bound_candidate_bonus`` it is floored at 0, the control cost of the nominal itself, so
        a candidate wins by its state cost and smoothness alone.
        """
        c = self.config
        nominal = self.U if c.lifted else self.A
        g = (nominal * self.sigma_inv).unsqueeze(2)  # (T, 2, 1)
        const = c.lambda_ * (g.squeeze(2) * nominal).sum()
        S = torch.mul(P, g, out=self._buffer("prod", P.shape)).sum((0, 1)).mul_(c.lambda_).sub_(const)
        K = c.num_samples
        if c.bound_candidate_bonus and S.numel() > K:
            S[K:].clamp_(min=0.0)
        if c.lifted:
            S.add_(P.square().sum((0, 1)), alpha=c.smoothness_weight * c.dt * c.dt)
        elif c.smoothness_weight > 0:
            dA = torch.cat(((A[0] - a0.view(2, 1)).unsqueeze(0), A[1:] - A[:-1]), dim=0)
            S.add_((dA * dA).sum((0, 1)), alpha=c.smoothness_weight)
        S = S.add_(state_cost)
        return torch.where(torch.isfinite(S), S, torch.full_like(S, math.inf))

    @torch.no_grad()
    def command(self, state0: torch.Tensor, cost_fn: CostFn, past: Optional[PastContext] = None,
                a_prev: Optional[torch.Tensor] = None, candidates: Optional[torch.Tensor] = None) -> torch.Tensor:
        """One control step: optimise, return the action (2,) in bounds, shift the plans.

        ``candidates`` (T, M, 2): extra action sequences evaluated beside the K noisy samples
        (e.g. an ancillary path-following controller's plan); they enter the weighted update
        like any sample, through the noise that reproduces them.
        """
        c = self.config
        if a_prev is not None:
            a_prev = torch.as_tensor(a_prev, device=self.device, dtype=self.dtype).reshape(2)
            if not torch.isfinite(a_prev).all():
                raise ValueError("a_prev is not finite")
            self.a_prev = a_prev.clamp(self.amin, self.amax)
        a0 = self.a_prev
        if c.lifted:  # the nominal action plan is the integral of U from the applied action
            self.U = torch.clamp(self.U, self.dmin, self.dmax)
            self.A = self._integrate_nominal(a0, self.U)
        if candidates is not None and (candidates.ndim != 3 or candidates.shape[0] != c.horizon
                                       or candidates.shape[2] != 2):
            raise ValueError(f"candidates must be (T={c.horizon}, M, 2), got {tuple(candidates.shape)}")
        A, P = self._sample(a0, candidates if candidates is not None and candidates.numel() else None)
        states = self.rollout(state0, A.transpose(1, 2), past)
        S = self.sample_costs(A, P, a0, cost_fn(states))
        self.last_costs, self.last_states = S, states
        s_min = S.min()
        if torch.isfinite(s_min):
            w = torch.softmax(-(S - s_min) / c.lambda_, dim=0)
            self.last_weights = w
            # nominal + sum_k w_k (P_k - nominal) = sum_k w_k P_k, as the weights sum to 1
            new = torch.matmul(P, w)  # (T, 2)
            if c.lifted:
                self.U = torch.maximum(torch.minimum(new, self.dmax), self.dmin)
                self.A = self._integrate_nominal(a0, self.U)
            else:
                self.A = torch.maximum(torch.minimum(new, self.amax), self.amin)
            action = self.A[0].clone()
        else:
            self.fallback_count += 1
            self.last_weights = None
            action = self.A[0].clone()
            if c.fallback == "brake":
                action[1] = self.amin[1]
        action = torch.nan_to_num(action, nan=0.0).clamp(self.amin, self.amax)
        self._shift(action)
        return action

    def _shift(self, applied: torch.Tensor) -> None:
        self.U = torch.cat((self.U[1:], torch.zeros_like(self.U[:1])), dim=0)
        self.A = torch.cat((self.A[1:], self.A[-1:]), dim=0)
        self.a_prev = applied


class MPPI(SMPPI):
    """Plain MPPI on the same code path (``lifted=False``)."""

    def __init__(self, config: SMPPIConfig, dynamics: RolloutDynamics, **kw: Any) -> None:
        super().__init__(replace(config, lifted=False), dynamics, **kw)

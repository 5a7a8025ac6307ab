"""The METAVerse traversability network (metaverse.tex Sec. III-A, Fig. 2).

cloud -> pillars (:mod:`.pillars`) -> U-Net (:mod:`.unet`) -> concat Fourier features of the speed
(eq. 2) on every cell -> per-cell MLP head (1x1 convolutions) -> three maps:

* ``mu`` -- predicted traversability cost in **normalised cost units**: the eq. 1 label divided by
  the checkpoint's ``label_scale`` (see :mod:`traversability.train`), so that 1.0 is a
  high-but-common cost and the map feeds the controller's Stable term (which reads costs in
  [0, 1]) unchanged;
* ``sigma`` -- eq. 3's positive sigma (``softplus + ModelConfig.sigma_floor``). Eq. 3 divides the
  squared error by sigma, not sigma^2, so sigma is a *variance* (its optimum is (mu - c)^2); the
  standard deviation of the cost is ``sqrt(sigma)``, in normalised cost units;
* ``nontrav`` -- the logit of non-traversability (obstacles the vehicle cannot drive through),
  learned from driven (positive) and observed-but-never-driven (unlabelled) cells by
  positive-unlabelled learning (:func:`traversability.model.loss.nnpu_loss`, after ScaTE). It has
  its own small branch: a pillar net over position- and density-free point features (heights
  against the pillar's lowest and highest point and above the local ground), then a 3x3
  convolution and a per-cell linear layer (``ModelConfig.nontrav_channels`` wide). Fed
  from the U-Net, or from the distance feature d, PU learning learns *where* the vehicle drives
  (the road ahead) instead of *what* cannot be driven, and marks off-road ground; the local branch
  must judge each pillar by its points (a rock's or trunk's surface against grass stems), which
  is what the world's ground truth asks.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import nn

from .config import ModelConfig
from .pillars import PillarFeatureNet, PillarInput, cell_step, pillarize
from .rays import RAY_CHANNELS
from .unet import PointwiseContext, UNet

FLAT_LOGIT = -30.0  # non-traversability logit predict() gives a cell too low to hold an obstacle


def fourier_frequencies(cfg: ModelConfig) -> torch.Tensor:
    """The b_i of eq. 2: ``(P,)`` float32 drawn from N(0, fourier_std^2) with ``fourier_seed``."""
    gen = torch.Generator().manual_seed(int(cfg.fourier_seed))
    return torch.randn(cfg.fourier_features, generator=gen, dtype=torch.float64).float() * cfg.fourier_std


def normalised_speed(speed: torch.Tensor, speed_scale: float) -> torch.Tensor:
    """``clip(v / speed_scale, 0, 1)`` (``speed_scale`` in m/s; 0 returns the raw m/s)."""
    return speed if speed_scale == 0 else (speed / speed_scale).clamp(0.0, 1.0)


def fourier_features(speed: torch.Tensor, b: torch.Tensor, speed_scale: float = 0.0) -> torch.Tensor:
    """Eq. 2: ``(B,)`` speeds [m/s] -> ``(B, 2P)`` [cos(2 pi b_1 v'), sin(2 pi b_1 v'), ...] with
    ``v' = clip(v / speed_scale, 0, 1)`` (``speed_scale`` m/s; 0 = raw m/s, the paper's literal form).
    Measured (a least-squares fit on the features, 3 draws of b): on v' with b ~ N(0, 2^2) smooth
    speed-cost curves over 0-15 m/s are fitted with held-out R^2 = 1.00; on raw m/s with
    b ~ N(0, 5^2), R^2 = -0.07 (the features repeat every ~0.2 m/s); on v' with std 10, 0.04-0.72."""
    arg = 2.0 * math.pi * normalised_speed(speed, speed_scale).reshape(-1, 1) * b.reshape(1, -1)
    return torch.stack([torch.cos(arg), torch.sin(arg)], dim=2).reshape(speed.numel(), -1)


@dataclass
class Prediction:
    mu: torch.Tensor  # (B, H, W) normalised cost
    sigma: torch.Tensor  # (B, H, W) eq. 3 sigma (variance, normalised cost^2)
    nontrav: torch.Tensor  # (B, H, W) logit of non-traversability (FLAT_LOGIT on cells below ModelConfig.nontrav_min_step)
    occupied: torch.Tensor  # (B, H, W) bool, cells observed by the LiDAR this frame
    mu_at: torch.Tensor | None = None  # (B, S, H, W) normalised cost at each of ``predict``'s ``speeds``

    @property
    def std(self) -> torch.Tensor:
        return self.sigma.sqrt()

    @property
    def nontrav_prob(self) -> torch.Tensor:
        return torch.sigmoid(self.nontrav)

    def cpu(self) -> "Prediction":
        """The same maps on the CPU (itself where they are there already)."""
        if self.mu.device.type == "cpu":
            return self
        return Prediction(self.mu.cpu(), self.sigma.cpu(), self.nontrav.cpu(), self.occupied.cpu(),
                          None if self.mu_at is None else self.mu_at.cpu())


class MetaVerseNet(nn.Module):
    """``forward(pillars, speed) -> (mu, sigma, nontrav_logit)``, each ``(B, H, W)``."""

    def __init__(self, cfg: ModelConfig):
        super().__init__()
        self.cfg = cfg
        self.pillar_net = PillarFeatureNet(cfg)
        if cfg.context == "unet":
            self.unet = UNet(cfg)
        else:  # the point-wise baseline: the same pillars and head, no dense context
            self.pointwise = PointwiseContext(cfg)
        self.register_buffer("fourier_b", fourier_frequencies(cfg))
        f, hid, nt = 2 * cfg.fourier_features, cfg.head_hidden, cfg.nontrav_channels
        # per-cell MLP head over [dense features, gamma(v)]: applied as matrix products on the
        # cells (channels last); gamma(v) is the same on every cell of a frame, so its part of the
        # first layer is one bias per frame (the same function as concatenating it to every cell)
        self.head_in = nn.Linear(cfg.dense_channels + f, hid)
        self.head_mid = nn.Linear(hid, hid)
        self.head_out = nn.Linear(hid, 2)
        self.nontrav_pillars = PillarFeatureNet(cfg, nt, local=True)
        self.nontrav_conv = nn.Conv2d(nt + (RAY_CHANNELS if cfg.nontrav_rays else 0), nt, 3, padding=1)
        self.nontrav_out = nn.Linear(nt, 1)

    def dense_features(self, pillars: PillarInput, frame_stats: bool = False) -> torch.Tensor:
        """``(B, D, H, W)``: pillar net and U-Net, or the per-cell MLP of the point-wise baseline
        (what a head-only adaptation keeps fixed)."""
        context = self.unet if self.cfg.context == "unet" else self.pointwise
        canvas = self.pillar_net(pillars, frame_stats)
        if not torch.is_grad_enabled():
            # inference: channels-last (NHWC) convolutions, ~10 % less time a frame on a 2-core CPU
            # (docs/PERFORMANCE.md); the same function to float rounding (~1e-5); training keeps NCHW
            canvas = canvas.contiguous(memory_format=torch.channels_last)
        return context(canvas)

    def forward(self, pillars: PillarInput, speed: torch.Tensor, dense: torch.Tensor | None = None,
                with_nontrav: bool = True, frame_stats: bool = False) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
        """``dense``: precomputed :meth:`dense_features` (skips the U-Net); ``with_nontrav=False``
        skips the non-traversability branch and returns None in its place; ``frame_stats``: the
        pillar nets' statistics per frame, not over the batch (:meth:`PillarFeatureNet.forward`)."""
        dense = self.dense_features(pillars, frame_stats) if dense is None else dense
        B, D, H, W = dense.shape
        ff = fourier_features(speed.to(dense.dtype), self.fourier_b, self.cfg.speed_scale)  # (B, 2P), eq. 2
        w = self.head_in.weight
        frame_bias = nn.functional.linear(ff, w[:, D:], self.head_in.bias)  # (B, hidden)
        if torch.is_grad_enabled():
            cells = dense.permute(0, 2, 3, 1)  # (B, H, W, D)
            h = torch.relu(nn.functional.linear(cells, w[:, :D]) + frame_bias[:, None, None, :])
            out = self.head_out(torch.relu(self.head_mid(h)))  # (B, H, W, 2)
            mu, raw = out[..., 0], out[..., 1]
        else:
            mu, raw = self._head_inference(dense, w[:, :D], frame_bias)
        sigma = nn.functional.softplus(raw) + self.cfg.sigma_floor
        if not with_nontrav:
            return mu, sigma, None
        return mu, sigma, self.nontrav_logits(pillars, frame_stats)

    def _head_inference(self, dense: torch.Tensor, w_cells: torch.Tensor,
                        frame_bias: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The head of :meth:`forward` without autograd, as batched products on the cells: the
        same function to float rounding (~1e-7) in about half the head's time on a 2-core CPU
        (docs/PERFORMANCE.md). The activations are made and rectified in place; the 2-output
        layer runs transposed, ``(2, hidden) @ h^T``: on x86 BLAS a 2-column product over 16k
        cells is slower than the 32 x 32 layer before it. Returns ``(mu, raw sigma)``, each (B, H, W)."""
        B, D, H, W = dense.shape
        cells = dense.permute(0, 2, 3, 1).reshape(B, H * W, D)  # a view of a channels-last map
        h = torch.baddbmm(frame_bias[:, None, :], cells, w_cells.t().expand(B, -1, -1)).relu_()
        h = torch.baddbmm(self.head_mid.bias.expand(B, 1, -1), h, self.head_mid.weight.t().expand(B, -1, -1)).relu_()
        out = torch.baddbmm(self.head_out.bias.view(1, -1, 1).expand(B, -1, -1),
                            self.head_out.weight.expand(B, -1, -1), h.transpose(1, 2))  # (B, 2, H W)
        return out[:, 0].view(B, H, W), out[:, 1].view(B, H, W)

    def _sigma_with(self, params: dict[str, torch.Tensor], p: PillarInput, sp: torch.Tensor,
                    dense: torch.Tensor) -> torch.Tensor:
        """Eq. 3's sigma under ``params`` (the module's own for the names it lacks)."""
        from torch.func import functional_call

        unknown = sorted(set(params) - {n for n, _ in self.named_parameters()})
        if unknown:
            raise KeyError(f"sigma_params: not parameters of this network: {unknown[:3]}")
        head_only = all(n.startswith("head_") for n in params)
        _, sigma, _ = functional_call(self, params, (p, sp), {"dense": dense if head_only else None,
                                                              "with_nontrav": False}, strict=False)
        return sigma

    def nontrav_logits(self, pillars: PillarInput, frame_stats: bool = False) -> torch.Tensor:
        """``(B, H, W)`` logit of non-traversability: the branch alone (``frame_stats``: as
        :meth:`PillarFeatureNet.forward`)."""
        canvas = self.nontrav_pillars(pillars, frame_stats)
        if self.cfg.nontrav_rays:
            if pillars.rays is None:
                raise ValueError("nontrav_logits: this network reads ray evidence; pillarise with its own ModelConfig")
            canvas = torch.cat([canvas, pillars.rays.to(canvas.dtype)], dim=1)
        nt = torch.relu(self.nontrav_conv(canvas))
        return self.nontrav_out(nt.permute(0, 2, 3, 1))[..., 0]

    @torch.no_grad()
    def predict(self, clouds, speed, speeds=(), sigma_params: dict[str, torch.Tensor] | None = None) -> Prediction:
        """Clouds ``B x (N, 3)`` [m, vehicle frame] and speeds ``(B,)`` [m/s] -> :class:`Prediction`.

        ``speeds`` (S,) [m/s], optional: the cost is also predicted at each of these speeds
        (``Prediction.mu_at``): the pillar net and the U-Net run once, the head once per speed
        (eq. 2's features of that speed), for a controller that reads each sample at its own speed.

        ``sigma_params`` (name -> tensor, a subset of the parameters), optional: sigma is computed with
        these parameters in place of the module's own (mu and the rest are not): the online
        adapter's meta-learned sigma beside an adapted mu. Head-only sets reuse the U-Net's features.

        Non-traversability: a cell whose highest point stands less than ``cfg.nontrav_min_step``
        above its local ground (:func:`cell_step`) gets :data:`FLAT_LOGIT` (traversable) whatever
        the branch says; the branch judges the cells where something stands (docs/METAVERSE.md)."""
        was = self.training
        if was:  # eval() and train() walk every submodule: ~1 ms a call on a 2-core CPU, skipped when in eval
            self.eval()
        try:
            p = self.pillarize(clouds)
            dense, nt = self.shared_maps(p)
            mu, sigma, mu_at = self.head_maps(p, speed, dense, speeds, sigma_params)
        finally:
            if was:
                self.train(True)
        return Prediction(mu, sigma, nt, p.occupied, mu_at).cpu()

    @property
    def device(self) -> torch.device:
        """The device of the parameters (``model.to("cuda")`` moves the network there)."""
        return self.pillar_net.linear.weight.device

    def pillarize(self, clouds) -> PillarInput:
        """:func:`pillarize` on the CPU, the result on this network's :attr:`device`."""
        return pillarize(clouds, self.cfg).to(self.device)  # on the same device .to() copies nothing

    @torch.no_grad()
    def shared_maps(self, p: PillarInput) -> tuple[torch.Tensor, torch.Tensor]:
        """What :meth:`predict` computes without the speed and the head: the dense features
        ``(B, D, H, W)`` and the non-traversability logit ``(B, H, W)`` (flat cells gated). The
        parameters behind them are never adapted by a head-only adaptation, so envs that share a
        checkpoint can compute them for all their frames in one batch (each frame with its own
        point statistics: the maps it gets alone)."""
        return self.dense_features(p, frame_stats=True), self.gate_flat_cells(p, self.nontrav_logits(p, frame_stats=True))

    def gate_flat_cells(self, p: PillarInput, nt: torch.Tensor) -> torch.Tensor:
        """``nt`` with :data:`FLAT_LOGIT` where a cell's highest point stands less than
        ``cfg.nontrav_min_step`` above its local ground: nothing lower than a wheel's radius is an
        obstacle (no gate where that step is 0)."""
        if self.cfg.nontrav_min_step <= 0:
            return nt
        return nt.masked_fill(cell_step(p, self.cfg.grid.shape) < self.cfg.nontrav_min_step, FLAT_LOGIT)

    @torch.no_grad()
    def head_maps(self, p: PillarInput, speed, dense: torch.Tensor, speeds=(),
                  sigma_params: dict[str, torch.Tensor] | None = None):
        """The head's part of :meth:`predict` on precomputed ``dense`` features: (mu, sigma,
        mu_at or None), with this module's head parameters (``sigma_params`` as in predict)."""
        sp = torch.as_tensor(speed, dtype=torch.float32).reshape(-1)
        if sp.numel() != dense.shape[0]:
            raise ValueError(f"speed: {sp.numel()} speeds for {dense.shape[0]} clouds")
        levels = torch.as_tensor(speeds, dtype=torch.float32).reshape(-1)
        if not (torch.all(torch.isfinite(sp)) and torch.all(torch.isfinite(levels))):
            raise ValueError("speed and speeds must be finite")
        sp, levels = sp.to(dense.device), levels.to(dense.device)
        mu, sigma, _ = self(p, sp, dense=dense, with_nontrav=False)
        if sigma_params:
            sigma = self._sigma_with(sigma_params, p, sp, dense)
        mu_at = None
        if levels.numel():
            S, (B, _, H, W) = levels.numel(), dense.shape
            m, _, _ = self(p, levels.repeat(B), dense=dense.repeat_interleave(S, 0), with_nontrav=False)
            mu_at = m.view(B, S, H, W)
        return mu, sigma, mu_at

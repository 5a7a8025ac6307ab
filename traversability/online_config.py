"""Settings of the on-vehicle adaptation (metaverse.tex Sec. III-B): :class:`OnlineConfig`, shared
by the self-labelling queues (:mod:`.online_labels`) and the adaptation worker (:mod:`.online_worker`).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

from .adapt import SCOPES
from .labels import LabelConfig, VehicleGeometry
from .train_config import TrainConfig

MODES = ("thread", "sync")
SIGMA_SOURCES = ("adapted", "meta")


@dataclass(frozen=True)
class InnerLoop:
    """The inner loop of Algorithm 1 as a METAVerse checkpoint records it: N_A ``steps``, the
    SGD step ``lr`` (alpha), ``grad_clip`` (L2 norm of an inner gradient; 0 = off), the window
    ``window_s`` [s] (M = K) and the adapted parameters' ``scope``."""

    steps: int
    lr: float
    grad_clip: float
    window_s: float
    scope: str


def inner_loop_of(train_config: dict | None) -> InnerLoop:
    """The one reader of a checkpoint's meta-training settings (its ``train_config``), shared by
    the evaluation and the on-vehicle adaptation. ``lr`` is the step the checkpoint is adapted
    with after training: its ``adapt_lr`` (chosen on the validation split and recorded by
    :mod:`traversability.checkpoint_notes`, docs/MODEL_CARD.md) where recorded, else the
    meta-training alpha. A setting the checkpoint lacks (it was trained before the option
    existed) takes :class:`~traversability.train_config.TrainConfig`'s default, the value such a
    run used."""
    train_config = train_config or {}
    tc = train_config.get("config", {})
    return InnerLoop(steps=int(tc.get("inner_steps", TrainConfig.inner_steps)),
                     lr=float(train_config.get("adapt_lr", tc.get("inner_lr", TrainConfig.inner_lr))),
                     grad_clip=float(tc.get("inner_grad_clip", TrainConfig.inner_grad_clip)),
                     window_s=float(tc.get("window_s", TrainConfig.window_s)),
                     scope=str(tc.get("scope", TrainConfig.scope)))


@dataclass(frozen=True)
class OnlineConfig:
    """Deployment-time adaptation (Sec. III-B). ``None`` fields come from the checkpoint's
    meta-training config (the inner loop's alpha, N_A and clip) via :meth:`resolved`; without a
    checkpoint config, :class:`~traversability.train_config.TrainConfig`'s defaults (the paper's)."""

    mode: str = "thread"  # "thread" (background worker) or "sync" (inline, reproducible)
    scope: str = "head"  # "all" (the paper) or "head" (per-cell MLP only: 106 vs 502 ms for 3 steps, cpu preset)
    window_s: float | None = None  # s, M: the self-labelled past used by one update (None: the checkpoint's M)
    frames: int = 4  # frames of that window in one update's batch (evenly spaced)
    frame_period_s: float = 0.5  # s, spacing of the frames kept in the queue
    interval_s: float = 2.0  # s of driving between two updates
    settle_s: float = 2.0  # s, newest cost not yet used (cone of influence; 2 s: 2 % rms error, docs/METAVERSE.md)
    buffer_s: float = 30.0  # s of IMU kept for the wavelet transform (its low scales need context)
    steps: int | None = None  # N_A inner steps (None: the checkpoint's)
    lr: float | None = None  # alpha (None: the checkpoint's)
    grad_clip: float | None = None  # inner-step gradient clip (None: the checkpoint's)
    min_labelled_cells: int = 20  # an update needs at least this many labelled cells in all
    max_update_norm: float = 5.0  # L2 norm of (adapted - meta-learned) parameters beyond which an update is rejected
    max_loss_ratio: float = 2.0  # adapted / unadapted loss on the update's own frames beyond which it is rejected
    # which weights give the map's eq. 3 sigma once an update is in use: "adapted" (the paper: the
    # adapted network gives mu and sigma) or "meta" (mu from the adapted weights, sigma from the
    # meta-learned ones: a few frames' NLL can inflate sigma past the controller's threshold)
    sigma: str = "adapted"
    reset_per_episode: bool = True  # :meth:`OnlineAdapter.reset` returns to the meta-learned weights
    # CPUs the worker thread runs on (Linux; empty: the process's), e.g. the planner's core in a
    # real-time loop whose main thread owns the other
    worker_cpus: tuple[int, ...] = ()
    worker_nice: int = 0  # niceness added to the worker thread (Linux; > 0: it yields to a planner on its CPU)
    geometry: VehicleGeometry = field(default_factory=VehicleGeometry)  # wheel layout for the labels
    labels: LabelConfig = field(default_factory=LabelConfig)  # attribution and cost point, as the training data's

    def __post_init__(self) -> None:
        """Check every field; a ``ValueError`` names the one out of range."""
        if self.mode not in MODES:
            raise ValueError(f"OnlineConfig.mode must be one of {MODES}, got {self.mode!r}")
        if self.sigma not in SIGMA_SOURCES:
            raise ValueError(f"OnlineConfig.sigma must be one of {SIGMA_SOURCES}, got {self.sigma!r}")
        if self.scope not in SCOPES:
            raise ValueError(f"OnlineConfig.scope must be one of {SCOPES}, got {self.scope!r}")
        for name in ("window_s", "frame_period_s", "interval_s", "buffer_s", "max_update_norm", "max_loss_ratio"):
            v = getattr(self, name)
            if name == "window_s" and v is None:
                continue
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"OnlineConfig.{name} must be a finite number > 0, got {v!r}")
        if not (isinstance(self.settle_s, (int, float)) and 0 <= self.settle_s < self.buffer_s):
            raise ValueError(f"OnlineConfig.settle_s must be in [0, buffer_s), got {self.settle_s!r}")
        if not (isinstance(self.worker_nice, int) and 0 <= self.worker_nice <= 19):
            raise ValueError(f"OnlineConfig.worker_nice must be an int in [0, 19], got {self.worker_nice!r}")
        if not all(isinstance(c, int) and c >= 0 for c in self.worker_cpus):
            raise ValueError(f"OnlineConfig.worker_cpus must be CPU indices >= 0, got {self.worker_cpus!r}")
        object.__setattr__(self, "worker_cpus", tuple(self.worker_cpus))
        if self.frames < 1 or self.min_labelled_cells < 1:
            raise ValueError("OnlineConfig.frames and min_labelled_cells must be >= 1")
        if self.steps is not None and self.steps < 0 or self.lr is not None and not self.lr >= 0:
            raise ValueError(f"OnlineConfig.steps and lr must be >= 0, got {self.steps}, {self.lr}")

    def resolved(self, train_config: dict | None) -> "OnlineConfig":
        """Fill ``steps``/``lr``/``grad_clip``/``window_s`` from a checkpoint's meta-training settings
        (:func:`inner_loop_of`)."""
        inner = inner_loop_of(train_config)
        return replace(
            self, steps=self.steps if self.steps is not None else inner.steps,
            lr=self.lr if self.lr is not None else inner.lr,
            grad_clip=self.grad_clip if self.grad_clip is not None else inner.grad_clip,
            window_s=self.window_s if self.window_s is not None else inner.window_s)
